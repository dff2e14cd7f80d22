"""Online actor against its Polyak average, at the same training (issue 28): how often each fails.

The rooms-stability sweep evaluates every 10k env steps, and a single evaluation of the online
actor can fall from 1.00 to 0.05 and climb back by the next. This trains ROSAC on Rooms with a
Polyak-averaged actor kept (``target_actor=True``; the averaged actor does not act in training, so
the run is the same whichever actor is scored) and, every ``--every`` env steps, scores both
deterministic policies (and those of slower averages, ``--slow-taus``, kept beside it and
scored only) by an exhaustive evaluation: every task of ``--length`` subtasks,
``--episodes`` each (seeded alike for both actors), its worst task and the mean over tasks.

    python benchmarks/investigations/bench_actor_averaging.py --seeds 0 1 --steps 100000 --every 1000

writes ``investigations/results/actor_averaging/NAME.{json,md}`` (per seed and actor: the first probe whose worst task
succeeded in every episode, then the share of later probes with worst task >= 0.75, the number of
probes whose worst task fell to 0, the mean of the per-task means) and prints the Markdown.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.algos import ROSAC
from robust_options.eval.evaluate import evaluate

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # benchmarks/, for _machine
from _machine import machine  # noqa: E402

RESULTS = HERE / "results" / "actor_averaging"
ACTORS = ("online", "averaged")


class Probe(BaseCallback):
    """Every ``every`` env steps from ``start``: both actors' exhaustive worst task and mean over tasks."""

    def __init__(self, every: int, start: int, length: int, episodes: int, taus: list[float]) -> None:
        super().__init__()
        self.every, self.start, self.length, self.episodes = every, start, length, episodes
        self.taus = taus
        self.rows: list[dict[str, Any]] = []

    def _on_training_start(self) -> None:
        # Slower averages than the policy's own (tau): kept here, evaluated only.
        self.slow = {tau: copy.deepcopy(self.model.policy.actor.state_dict()) for tau in self.taus}

    def _average(self) -> None:
        online = self.model.policy.actor.state_dict()
        with th.no_grad():
            for tau, averaged in self.slow.items():
                for key, value in averaged.items():
                    value.lerp_(online[key], tau)

    def _on_step(self) -> bool:
        if self.num_timesteps > self.model.learning_starts:  # one gradient step per env step from here
            self._average()
        if self.num_timesteps % self.every or self.num_timesteps < self.start:
            return True
        row: dict[str, Any] = {"steps": self.num_timesteps}
        policy = copy.deepcopy(self.model.policy)  # scored in turn: online, its own average, the slower ones
        slow = [None, None, *self.slow.values()]
        for name, weights in zip(actor_names(self.taus), slow):
            policy.deterministic_target_actor = name != "online"
            if weights is not None:
                policy.actor_target.load_state_dict(weights)
            result = evaluate(
                policy,
                "RobustRooms-v0",
                "exhaustive",
                length=self.length,
                n_episodes=self.episodes,
                seed=1,
                progress_bar=False,
            )
            rates = list(result.task_success_rates.values())
            row[name] = {"worst": float(min(rates)), "mean": float(np.mean(rates))}
        self.rows.append(row)
        return True


def actor_names(taus: list[float]) -> list[str]:
    """The scored actors: online, the policy's own average (``tau``), then each slower average."""
    return [*ACTORS, *(f"averaged {tau:g}" for tau in taus)]


def summarise(rows: list[dict[str, Any]], actor: str) -> dict[str, Any]:
    """From the first probe with a perfect worst task on: the share >= 0.75, the zeros, the mean."""
    worst = np.array([row[actor]["worst"] for row in rows])
    means = np.array([row[actor]["mean"] for row in rows])
    perfect = np.flatnonzero(worst >= 1.0)
    if not len(perfect):
        return {"first_perfect": None, "share_075_after": None, "zeros_after": None, "mean_after": None}
    after = slice(int(perfect[0]), None)
    return {
        "first_perfect": int(rows[perfect[0]]["steps"]),
        "share_075_after": float(np.mean(worst[after] >= 0.75)),
        "zeros_after": int(np.sum(worst[after] == 0.0)),
        "mean_after": float(np.mean(means[after])),
    }


def run_seed(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    """One training run with both actors probed (``seed`` seeds torch too, through SB3)."""
    model = ROSAC(
        "MultiTaskPolicy",
        gym.make("RobustRooms-v0"),
        seed=seed,
        subtask_timeouts="pessimistic",
        policy_kwargs={"net_arch": [64, 64], "critic_layer_norm": True, "target_actor": True},
    )
    probe = Probe(args.every, args.start, args.length, args.episodes, args.slow_taus)
    started = time.perf_counter()
    model.learn(args.steps, callback=probe)
    return {
        "seed": seed,
        "wall_s": time.perf_counter() - started,
        "summary": {actor: summarise(probe.rows, actor) for actor in actor_names(args.slow_taus)},
        "probes": probe.rows,
    }


def markdown(report: dict[str, Any]) -> str:
    """The per-seed table."""
    lines = [
        "# Online actor against its Polyak average (same training)",
        "",
        f"`{report['command']}`; machine: "
        + ", ".join(f"{key} {value}" for key, value in report["machine"].items())
        + ".",
        "",
        "ROSAC on Rooms, timeouts min(V, 0), LayerNorm in the critics, a Polyak-averaged actor kept "
        "(tau 0.005; `averaged T`: slower averages with tau T kept beside it, scored only); "
        f"every {report['every']} env steps from {report['start']}, each actor's deterministic "
        f"policy on every task of {report['length']} subtasks, {report['episodes']} episodes each. From the "
        "first probe whose worst task succeeded in every episode: the share of probes with worst task "
        ">= 0.75, the probes whose worst task failed every episode, the mean success over tasks.",
        "",
        "| seed | actor | first perfect | share worst >= 0.75 after | worst = 0 after | mean after |",
        "|---|---|---|---|---|---|",
    ]
    for run in report["runs"]:
        for actor, s in run["summary"].items():
            if s["first_perfect"] is None:
                lines.append(f"| {run['seed']} | {actor} | never | - | - | - |")
                continue
            lines.append(
                f"| {run['seed']} | {actor} | {s['first_perfect'] // 1000}k | {s['share_075_after']:.2f} "
                f"| {s['zeros_after']} | {s['mean_after']:.3f} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--every", type=int, default=1_000)
    parser.add_argument("--start", type=int, default=30_000)
    parser.add_argument("--length", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument(
        "--slow-taus",
        type=float,
        nargs="*",
        default=[0.001, 0.0003],
        help="slower Polyak averages of the actor to score as well",
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--name", default="actor_averaging")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    report: dict[str, Any] = {
        "command": " ".join(
            ["python", "benchmarks/investigations/bench_actor_averaging.py", *(sys.argv[1:] if argv is None else argv)]
        ),
        "machine": machine(threads=args.threads),
        **{key: getattr(args, key) for key in ("steps", "every", "start", "length", "episodes", "slow_taus")},
        "runs": [],
    }
    for seed in args.seeds:
        report["runs"].append(run_seed(seed, args))
        text = markdown(report)
        write_report(RESULTS / args.name, report, text)  # after every seed: a long run keeps its partial result
    print(text)
    print(json.dumps({run["seed"]: run["summary"] for run in report["runs"]}, indent=1))
    return report


if __name__ == "__main__":
    main()
