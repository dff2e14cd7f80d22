"""PAIRED's PPO against SB3's ``PPO`` on one Rooms subtask (issue 13: why ``left`` is not learnt).

Both learners see the same problem: ``RobustRooms-v0`` pinned to the task ``[s] * 5`` (as PAIRED's
``fixed`` check), the authors' reward shaping (keyshor/rosac ``hybrid_gym/rl/ppo/multi_agent.py``:
``+2B`` per completion in place of the env's bonus, ``-B`` at a time-out, B = 50, PAIRED's
``shaping_bonus`` and ``timeout_penalty``) and time-outs
treated as failures (no bootstrap). SB3 sees the position only (one subtask, one network).

* ``sb3``: SB3 ``PPO`` with PAIRED's own settings for Rooms, as a ``PAIRED`` model resolves them
  (``settings``: n_steps, batch, epochs, clip (also on the value, as PAIRED's loss),
  GAE, normalised advantages, vf and entropy weights, gradient clip, tanh ``net_arch``), so the two
  cannot drift apart; ``--lr`` overrides the learning rate. SB3 has no ``policy_coef`` (its
  surrogate weighs 1). Its log-std is state-independent (SB3's), ``--log-std-init`` sets it.
* ``ours``: PAIRED's protagonist alone (``PAIRED.collect`` + ``PPOAgent.update``, no antagonist),
  so ``--steps`` counts the same env steps for both; ``--state-dependent-std yes`` gives it the
  authors' log-std head, ``--policy-coef`` and ``--small-head`` the probes of docs/baselines.md.

Each run prints the training completion rate per 10% of the budget and, at the end, the
deterministic policy's completion rate of ``[s]`` over ``--eval-episodes`` episodes from the env's
start distribution.

    python benchmarks/investigations/bench_ppo_check.py sb3 --subtask left --steps 75000 --seed 0
    python benchmarks/investigations/bench_ppo_check.py ours --subtask left --steps 40000 --seed 0 \\
        --state-dependent-std yes
    python benchmarks/investigations/bench_ppo_check.py ours --subtask left --steps 40000 --seed 0 \\
        --state-dependent-std no
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym

ENV_ID = "RobustRooms-v0"


def paired_settings() -> dict[str, Any]:
    """PAIRED's hyperparameters on Rooms, as PAIRED itself resolves them (its per-env table over the
    shared defaults, the shaping bonus and time-out penalty filled in)."""
    from robust_options.algos.baselines.paired import PAIRED

    return dict(PAIRED(ENV_ID, seed=0).settings)


class ShapedSubtask(gym.Wrapper):
    """``[subtask] * 5`` with PAIRED's shaping; position observations; a time-out terminates."""

    def __init__(self, env: gym.Env, subtask: str, length: int = 5) -> None:
        super().__init__(env)
        settings = paired_settings()
        self.bonus, self.timeout_penalty = float(settings["shaping_bonus"]), float(settings["timeout_penalty"])
        self.task = [subtask] * length
        self.observation_space = env.observation_space["observation"]  # type: ignore[index]
        self.env_bonus = float(env.unwrapped.completion_bonus)  # type: ignore[attr-defined]
        self.completions = 0
        self.episodes = 0

    def reset(self, **kwargs: Any):
        """Reset on the pinned task."""
        options = dict(kwargs.pop("options", None) or {}, task=self.task)
        observation, info = self.env.reset(options=options, **kwargs)
        return observation["observation"], info

    def step(self, action):
        """One step with the shaping; truncation becomes termination (the authors' done)."""
        observation, reward, terminated, truncated, info = self.env.step(action)
        if info.get("subtask_completed"):
            reward += 2.0 * self.bonus - self.env_bonus
            self.completions += 1
        if truncated and not terminated:
            reward -= self.timeout_penalty
        if terminated or truncated:
            self.episodes += 1
        return observation["observation"], float(reward), bool(terminated or truncated), False, info


def completion_rate(act, subtask: str, episodes: int, seed: int) -> float:
    """Share of episodes of the one-subtask task ``[subtask]`` the deterministic policy completes."""
    import robust_options  # noqa: F401

    env = gym.make(ENV_ID, initial_subtask=subtask)
    done_ok = 0
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode, options={"task": [subtask]})
        while True:
            observation, _, terminated, truncated, info = env.step(act(observation))
            if terminated or truncated:
                done_ok += bool(info.get("is_success"))
                break
    return done_ok / episodes


# PAIRED settings SB3's PPO takes under the same name and meaning.
SB3_SHARED = (
    "n_steps",
    "batch_size",
    "n_epochs",
    "gamma",
    "gae_lambda",
    "clip_range",
    "normalize_advantage",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
)


def run_sb3(args: argparse.Namespace) -> float:
    """SB3 PPO on the shaped subtask; returns the deterministic completion rate."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    import robust_options  # noqa: F401

    env = ShapedSubtask(gym.make(ENV_ID), args.subtask)

    class Report(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next = args.steps // 10
            self.last = (0, 0)

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                c, e = env.completions - self.last[0], env.episodes - self.last[1]
                print(f"  {self.num_timesteps:7d} steps: {c} completions in {e} episodes", flush=True)
                self.last = (env.completions, env.episodes)
                self.next += args.steps // 10
            return True

    s = paired_settings()
    model = PPO(
        "MlpPolicy",
        env,
        learning_rate=args.lr,
        **{key: s[key] for key in SB3_SHARED},
        clip_range_vf=s["clip_range"],
        policy_kwargs=dict(net_arch=list(s["net_arch"]), activation_fn=torch.nn.Tanh, log_std_init=args.log_std_init),
        seed=args.seed,
        device="cpu",
    )
    model.learn(args.steps, callback=Report())

    def act(observation):
        return model.predict(observation["observation"], deterministic=True)[0]

    return completion_rate(act, args.subtask, args.eval_episodes, 10_000 + args.seed)


def run_ours(args: argparse.Namespace) -> float:
    """The PAIRED protagonist's PPO alone on the same problem; returns the deterministic completion rate."""
    from robust_options.algos.baselines.paired import PAIRED

    model = PAIRED(
        ENV_ID,
        seed=args.seed,
        fixed_task=[args.subtask] * 5,
        learning_rate=args.lr,
        policy_coef=args.policy_coef,
        state_dependent_std=args.state_dependent_std,
    )
    if args.small_head:  # SB3's initialisation of the action head (orthogonal, gain 0.01): a uniform start
        import torch

        network = model.protagonist.network
        with torch.no_grad():
            for layer in (network.mean, network.log_std):
                if layer is not None:
                    layer.weight.mul_(0.01)
                    layer.bias.zero_()
    done = 0
    next_report = args.steps // 10
    while done < args.steps:
        rollout, returns, completions = model.collect(model.protagonist, model.fixed_task)
        model.protagonist.update(rollout, model.np_random)
        done += model.settings["n_steps"]
        if done >= next_report:
            print(f"  {done:7d} steps: {completions} completions in {len(returns)} episodes (last batch)", flush=True)
            next_report += args.steps // 10

    def act(observation):
        return model.predict(observation, deterministic=True)[0]

    return completion_rate(act, args.subtask, args.eval_episodes, 10_000 + args.seed)


def main() -> None:
    """Parse arguments, run one learner, print its completion rate."""
    import torch

    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("learner", choices=("sb3", "ours"))
    parser.add_argument("--subtask", default="left", choices=("left", "right", "up"))
    parser.add_argument("--steps", type=int, default=75_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lr", type=float, help="learning rate (default: PAIRED's for Rooms)")
    parser.add_argument("--log-std-init", type=float, default=0.0, help="sb3: the initial log-std")
    parser.add_argument("--policy-coef", type=float, help="ours: weight of the clipped surrogate (default: PAIRED's)")
    parser.add_argument("--small-head", action="store_true", help="ours: near-zero action-head start (SB3's)")
    parser.add_argument(
        "--state-dependent-std",
        type=lambda text: {"yes": True, "no": False}[text],
        help="ours: yes (the authors' log-std head) or no (one learnt log-std per subtask); default: PAIRED's",
    )
    parser.add_argument("--eval-episodes", type=int, default=100)
    args = parser.parse_args()
    if args.lr is None:
        args.lr = paired_settings()["learning_rate"]
    started = time.perf_counter()
    rate = run_sb3(args) if args.learner == "sb3" else run_ours(args)
    print(
        f"{args.learner} {args.subtask} seed {args.seed} lr {args.lr}: P(complete [s]) = {rate:.2f} "
        f"after {args.steps} steps ({time.perf_counter() - started:.0f} s)"
    )


if __name__ == "__main__":
    main()
