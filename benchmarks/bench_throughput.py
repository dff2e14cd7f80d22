"""ROSAC training throughput, one lever at a time, against SB3's SAC doing the same arithmetic.

For each env, every configuration below trains in the same process, interleaved (ROSAC lever 1,
lever 2, ..., SAC, then again), ``--repeats`` times ``--steps`` env steps with one gradient step
per env step after a warm-up past ``learning_starts``; the table gives median env steps/s and the
ratio to SAC measured in the same run. Configurations:

* ``SAC``: SB3's ``SAC("MultiInputPolicy")``, one network over ``[observation, one-hot subtask]``
  with the paper's hidden sizes, batch ``K x batch_size`` (F1/10th: [128, 128], 640 rows, lr 1e-3,
  entropy 0.06; Rooms: [64, 64], 300 rows, lr 1e-2, entropy 0.05): the same arithmetic as ROSAC.
* ``ROSAC before``: the critics' first layer as one matmul over ``[s, a]`` copied per critic (the
  formulation before this benchmark), float32, with the overheads of the next row.
* ``ROSAC split (fp32), SB3 mode switch and Polyak``: the first layer split into observation and
  action parts (``algos/rosac/policies.py``), float32, with the training-mode switch walking every module
  (``nn.Module.train``) and SB3's ``polyak_update`` (two operations per tensor): the defaults
  before the per-call overhead was cut.
* ``ROSAC split (fp32)``: the mode switch sets the flags from a list, one fused lerp for the
  Polyak average; the split at every width (``MultiTaskCritic.narrow_features = 0``).
* ``ROSAC fp32``: ``precision="fp32"`` with the critics' default form: one product over ``[s, a]``
  up to ``narrow_features`` observation features (Rooms), the split above (F1/10th, where it is
  ``ROSAC split (fp32)``). The defaults on Rooms and on CPUs without fast bf16.
* ``ROSAC split (bf16)``: and bfloat16 first layers while training (``precision="bf16"``; bf16
  always takes the split).
* ``ROSAC auto``: ``ROSAC(env, precision="auto")``, the defaults (bf16 on F1/10th where the CPU
  has fast bf16, else ``ROSAC fp32``).
* ``ROSAC auto + per_subtask``: and ``update_schedule="per_subtask"`` (K times fewer updates:
  different arithmetic, listed for its wall-clock, not as a like-for-like ratio).
* ``ROSAC split (fp32) + torch.compile`` (with ``--compile``): ``ROSAC split (fp32)`` with the actor's
  ``action_log_prob`` and the critics' and target critics' ``forward`` wrapped in
  ``torch.compile(dynamic=True)`` (the batch of completing rows varies); its compile time is
  reported apart (the warm-up).

Every configuration has the cuts of Python calls per update of 2026-12-22 (``StackedMLP`` running its
layers itself, ``clear_gradients``, the policy's ``device``, one host copy of the statistics), and
the later ones (the policy's short ``predict`` path, the mode switch that repeats nothing,
``adam_step``, the one-output last layer; ``docs/rosac.md``, "Acting and the optimiser step"):
they change no number, and ``investigations/bench_ab.py`` measures them against the code before.

Also: the replay-buffer gather of a batch (numpy fancy indexing vs ``torch.index_select``) on
F1/10th rows, and bytes per buffer row beside SB3's ``DictReplayBuffer``.

    python benchmarks/bench_throughput.py                 # F1/10th and Rooms, 3 repeats
    python benchmarks/bench_throughput.py --quick         # smoke run
    python benchmarks/bench_throughput.py --envs f110 --steps 300 --repeats 5

The machine may be shared: only ratios measured in one run mean anything.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from _machine import machine
from stable_baselines3.common.utils import polyak_update
from torch.autograd.graph import increment_version

import robust_options
from robust_options._io import write_report
from robust_options.algos import ROSAC
from robust_options.algos.rosac import PAPER_HYPERPARAMETERS
from robust_options.algos.rosac.buffers import MultiTaskReplayBuffer
from robust_options.algos.rosac.policies import MultiTaskCritic, MultiTaskPolicy

RESULTS = Path(__file__).resolve().parent / "results" / "throughput"
ENVS = {"f110": "RobustF110-v0", "rooms": "RobustRooms-v0"}


class CriticBefore(MultiTaskCritic):
    """The critics' forward before the split: ``[s, a]`` copied per critic, one matmul (the baseline)."""

    def forward(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        x = th.cat([features, actions], dim=-1)
        k, n, d = x.shape
        x = x.unsqueeze(0).expand(self.n_critics, k, n, d).reshape(self.n_critics * k, n, d)
        return self.q_networks(x).view(self.n_critics, k, n)


class PolicyWalkingModes(MultiTaskPolicy):
    """The training-mode switch through ``nn.Module.train`` on every call (before the overhead cuts)."""

    def _switch_flags(self, mode: bool) -> bool:
        return False


class ROSACWithSB3Polyak(ROSAC):
    """SB3's ``polyak_update`` for the target critics (before the overhead cuts)."""

    def _update_target(self, params: Sequence[th.Tensor], target_params: Sequence[th.Tensor]) -> None:
        polyak_update(params, target_params, self.tau)
        increment_version(list(target_params))  # .data writes leave the bf16 casts' version counters alone


def settings(env_id: str) -> dict[str, Any]:
    paper = PAPER_HYPERPARAMETERS[env_id]
    return dict(learning_rate=paper["learning_rate"], ent_coef=paper["ent_coef"], net_arch=paper["net_arch"])


def make_rosac(env_id: str, warmup: int, **kwargs: Any) -> ROSAC:
    s = settings(env_id)
    return ROSAC(
        "MultiTaskPolicy",
        gym.make(env_id),
        seed=0,
        learning_starts=warmup,
        learning_rate=s["learning_rate"],
        ent_coef=s["ent_coef"],
        **kwargs,
    )


def make_sac(env_id: str, warmup: int):
    from stable_baselines3 import SAC

    s = settings(env_id)
    env = gym.make(env_id)
    k = env.observation_space["subtask"].n
    return SAC(
        "MultiInputPolicy",
        env,
        seed=0,
        learning_starts=warmup,
        batch_size=k * PAPER_HYPERPARAMETERS[env_id]["batch_size"],
        learning_rate=s["learning_rate"],
        ent_coef=s["ent_coef"],
        policy_kwargs=dict(net_arch=s["net_arch"]),
    )


def compiled(model: ROSAC) -> ROSAC:
    """``model`` with its networks' forward passes under ``torch.compile`` (the update's arithmetic)."""
    policy = model.policy
    policy.actor.action_log_prob = th.compile(policy.actor.action_log_prob, dynamic=True)
    for critic in (policy.critic, policy.critic_target):
        critic.forward = th.compile(critic.forward, dynamic=True)
    return model


def configurations(env_id: str, warmup: int, compile_: bool = False) -> dict[str, Any]:
    before = make_rosac(env_id, warmup, precision="fp32")
    before.policy.critic.__class__ = CriticBefore
    before.policy.critic_target.__class__ = CriticBefore
    uncut = make_rosac(env_id, warmup, precision="fp32")
    for model in (before, uncut):
        model.__class__ = ROSACWithSB3Polyak
        model.policy.__class__ = PolicyWalkingModes
    split = make_rosac(env_id, warmup, precision="fp32")
    for model in (uncut, split):
        for critic in (model.policy.critic, model.policy.critic_target):
            critic.narrow_features = 0  # the split at every width
    return {
        "ROSAC before": before,
        "ROSAC split (fp32), SB3 mode switch and Polyak": uncut,
        "ROSAC split (fp32)": split,
        "ROSAC fp32": make_rosac(env_id, warmup, precision="fp32"),
        "ROSAC split (bf16)": make_rosac(env_id, warmup, precision="bf16"),
        "ROSAC auto": make_rosac(env_id, warmup, precision="auto"),
        # Its learning_starts counts each subtask's own rows: a share of the warm-up, so that every
        # subtask is past its own by the time the timing starts.
        "ROSAC auto + per_subtask": make_rosac(
            env_id,
            warmup // (4 * gym.make(env_id).observation_space["subtask"].n),
            precision="auto",
            update_schedule="per_subtask",
        ),
        **(
            {"ROSAC split (fp32) + torch.compile": compiled(make_rosac(env_id, warmup, precision="fp32"))}
            if compile_
            else {}
        ),
        "SAC": make_sac(env_id, warmup),
    }


def throughput(env_id: str, steps: int, repeats: int, warmup: int, compile_: bool = False) -> dict[str, Any]:
    models = configurations(env_id, warmup, compile_)
    warmup_s = {}
    for name, model in models.items():  # fill past learning_starts (per_subtask: every subtask's own rows too)
        start = time.perf_counter()
        model.learn(warmup + 50)
        warmup_s[name] = round(time.perf_counter() - start, 1)
    samples: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(repeats):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            samples[name].append(steps / (time.perf_counter() - start))
            print(f"  {env_id} {name}: {samples[name][-1]:.1f} steps/s", flush=True)
    medians = {name: statistics.median(v) for name, v in samples.items()}
    ratios_in_repeat = {
        name: [a / b for a, b in zip(samples[name], samples["SAC"])] for name in models if name != "SAC"
    }
    auto = models["ROSAC auto"]
    return {
        "env": env_id,
        "steps_per_repeat": steps,
        "repeats": repeats,
        "auto_precision": auto.policy.precision,
        "median_steps_per_second": {k: round(v, 1) for k, v in medians.items()},
        "ratio_vs_sac": {k: round(v / medians["SAC"], 2) for k, v in medians.items()},
        "median_ratio_vs_sac_within_repeat": {k: round(statistics.median(v), 2) for k, v in ratios_in_repeat.items()},
        "samples": {k: [round(x, 1) for x in v] for k, v in samples.items()},
        "warmup_s": warmup_s,
    }


def gather(rows: int = 200_000, batch: int = 640, repeats: int = 200) -> dict[str, float]:
    """Milliseconds to gather ``batch`` F1/10th observations (1,081 float32) from ``rows`` stored ones."""
    observations = np.random.default_rng(0).random((rows, 1081), dtype=np.float32)
    tensor = th.from_numpy(observations)
    index = np.random.default_rng(1).integers(0, rows, (repeats, batch))
    times: dict[str, list[float]] = {"numpy fancy index + as_tensor (kept)": [], "torch.index_select": []}
    for i in range(repeats):
        start = time.perf_counter()
        th.as_tensor(observations[index[i]])
        times["numpy fancy index + as_tensor (kept)"].append(time.perf_counter() - start)
        start = time.perf_counter()
        th.index_select(tensor, 0, th.from_numpy(index[i]))
        times["torch.index_select"].append(time.perf_counter() - start)
    return {k: round(1e3 * statistics.median(v), 3) for k, v in times.items()}


def buffer_bytes(env_id: str, steps: int = 3000) -> dict[str, float]:
    """Bytes per row of ROSAC's buffer (filled with random driving) and of SB3's DictReplayBuffer."""
    from stable_baselines3.common.buffers import DictReplayBuffer

    env = gym.make(env_id)
    size = 10_000
    ours = MultiTaskReplayBuffer(size, env.observation_space, env.action_space, device="cpu")
    obs, _ = env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(steps):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        info = {**info, "TimeLimit.truncated": truncated and not terminated}
        batched = {key: np.asarray(value)[None] for key, value in obs.items()}
        next_batched = {key: np.asarray(value)[None] for key, value in next_obs.items()}
        ours.add(batched, next_batched, action[None], np.array([reward]), np.array([done]), [info])
        obs = env.reset()[0] if done else next_obs
    sb3 = DictReplayBuffer(size, env.observation_space, env.action_space, device="cpu")
    sb3_bytes = 2 * sum(v.nbytes for v in sb3.observations.values())
    sb3_bytes += sb3.actions.nbytes + sb3.rewards.nbytes + sb3.dones.nbytes + sb3.timeouts.nbytes
    share = float(ours.completed[: ours.size()].mean())
    return {
        "rosac_bytes_per_row": round(ours.nbytes_per_row(), 1),
        "sb3_dict_replay_buffer_bytes_per_row": round(sb3_bytes / size, 1),
        "completion_share": round(share, 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", choices=sorted(ENVS), default=["f110", "rooms"])
    parser.add_argument("--steps", type=int, default=None, help="env steps per repeat (F1/10th; Rooms x5)")
    parser.add_argument("--warmup", type=int, default=1000, help="env steps before the timing (learning_starts)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the same for every method)")
    parser.add_argument("--quick", action="store_true", help="smoke run")
    parser.add_argument("--compile", action="store_true", help="also time ROSAC split (fp32) under torch.compile")
    parser.add_argument(
        "--name", default="throughput", help="stem of the results files in results/throughput/ (one per machine, say)"
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    steps = args.steps or (30 if args.quick else 200)
    repeats = 1 if args.quick else args.repeats
    result: dict[str, Any] = {
        "benchmark": "ROSAC training throughput per lever vs SB3 SAC (env steps/s, 1 gradient step per env step)",
        "command": "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "machine": machine(
            torch_threads=args.threads,
            note="shared by several jobs while measured: compare ratios within this run only",
        ),
        "envs": {},
    }
    for name in args.envs:
        env_id = ENVS[name]
        env_steps = steps if name == "f110" else 5 * steps
        warmup = 300 if args.quick else args.warmup
        result["envs"][name] = throughput(env_id, env_steps, repeats, warmup, args.compile)
        result["envs"][name]["buffer"] = buffer_bytes(env_id, 500 if args.quick else 3000)
        result["envs"][name]["command"] = result["command"]
    result["gather_ms_f110_batch_640"] = gather(repeats=20 if args.quick else 200)
    result["robust_options"] = robust_options.__version__
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = f"{args.name}_quick" if args.quick else args.name
    previous = RESULTS / f"{stem}.json"
    if previous.exists():  # keep the envs this call did not measure (each with its own command)
        result["envs"] = {**json.loads(previous.read_text()).get("envs", {}), **result["envs"]}

    lines = [
        "# ROSAC training throughput, lever by lever",
        "",
        f"`{result['command']}`: {repeats} interleaved repeats, median env steps/s, one gradient step per env "
        f"step, torch threads = {args.threads}, fast bf16 on this CPU: {result['machine']['fast_bf16']}. "
        "The machine was shared with other jobs: read the ratios (same run), not the absolute figures.",
        "",
    ]
    for r in result["envs"].values():
        lines += [
            f"## {r['env']} (precision='auto' resolves to {r['auto_precision']})",
            "",
            f"`{r.get('command', result['command'])}`, {r['repeats']} repeats of {r['steps_per_repeat']:,} steps.",
            "",
            "| configuration | steps/s | vs SAC (medians) | vs SAC (median of per-repeat ratios) | warm-up (s) |",
            "|---|---|---|---|---|",
        ]
        for config, value in r["median_steps_per_second"].items():
            within = r["median_ratio_vs_sac_within_repeat"].get(config, 1.0)
            warm = r.get("warmup_s", {}).get(config, "")
            lines.append(f"| {config} | {value} | {r['ratio_vs_sac'][config]}x | {within}x | {warm} |")
        b = r["buffer"]
        lines += [
            "",
            f"Replay buffer: {b['rosac_bytes_per_row']} B/row (ROSAC, completion share {b['completion_share']}) "
            f"vs {b['sb3_dict_replay_buffer_bytes_per_row']} B/row (SB3 DictReplayBuffer).",
            "",
        ]
    lines += [
        "Gather of 640 F1/10th rows (ms): "
        + ", ".join(f"{k}: {v}" for k, v in result["gather_ms_f110_batch_640"].items()),
        "",
    ]
    write_report(RESULTS / stem, result, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
