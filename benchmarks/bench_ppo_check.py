"""PAIRED's PPO against SB3's ``PPO`` on one Rooms subtask (issue 13: why ``left`` is not learnt).

Both learners see the same problem: ``RobustRooms-v0`` pinned to the task ``[s] * 5`` (as PAIRED's
``fixed`` check), the authors' reward shaping (keyshor/rosac ``hybrid_gym/rl/ppo/multi_agent.py``:
``+2B`` per completion in place of the env's bonus, ``-B`` at a time-out, B = 50) and time-outs
treated as failures (no bootstrap). SB3 sees the position only (one subtask, one network).

* ``sb3``: SB3 ``PPO`` with the issue's hyperparameters (n_steps 512, batch 128, 4 epochs, clip 0.1,
  value clip 0.1, GAE 0.99/0.95, normalised advantages, vf 0.5, ent 0.005, max_grad_norm 0.5,
  2 x 64 tanh, ``--lr``); its log-std is state-independent (SB3's), ``--log-std-init`` sets it.
* ``ours``: PAIRED's protagonist alone (``PAIRED.collect`` + ``PPOAgent.update``, no antagonist),
  so ``--steps`` counts the same env steps for both; ``--state-dependent-std yes`` gives it the
  authors' log-std head, ``--policy-coef`` and ``--small-head`` the probes of docs/baselines.md.

Each run prints the training completion rate per 10% of the budget and, at the end, the
deterministic policy's completion rate of ``[s]`` over ``--eval-episodes`` episodes from the env's
start distribution.

    python benchmarks/bench_ppo_check.py sb3 --subtask left --steps 75000 --seed 0
    python benchmarks/bench_ppo_check.py ours --subtask left --steps 40000 --seed 0 --state-dependent-std yes
    python benchmarks/bench_ppo_check.py ours --subtask left --steps 40000 --seed 0 --state-dependent-std no
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym

ENV_ID = "RobustRooms-v0"
BONUS = 50.0


class ShapedSubtask(gym.Wrapper):
    """``[subtask] * 5`` with PAIRED's shaping; position observations; a time-out terminates."""

    def __init__(self, env: gym.Env, subtask: str, length: int = 5) -> None:
        super().__init__(env)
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
            reward += 2.0 * BONUS - self.env_bonus
            self.completions += 1
        if truncated and not terminated:
            reward -= BONUS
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

    model = PPO(
        "MlpPolicy",
        env,
        learning_rate=args.lr,
        n_steps=512,
        batch_size=128,
        n_epochs=4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.1,
        clip_range_vf=0.1,
        normalize_advantage=True,
        ent_coef=0.005,
        vf_coef=0.5,
        max_grad_norm=0.5,
        policy_kwargs=dict(net_arch=[64, 64], activation_fn=torch.nn.Tanh, log_std_init=args.log_std_init),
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
    parser.add_argument("--lr", type=float, default=1e-2)
    parser.add_argument("--log-std-init", type=float, default=0.0, help="sb3: the initial log-std")
    parser.add_argument("--policy-coef", type=float, default=10.0, help="ours: weight of the clipped surrogate")
    parser.add_argument("--small-head", action="store_true", help="ours: near-zero action-head start (SB3's)")
    parser.add_argument(
        "--state-dependent-std",
        type=lambda text: {"yes": True, "no": False}[text],
        help="ours: yes (the authors' log-std head) or no (one learnt log-std per subtask); default: PAIRED's",
    )
    parser.add_argument("--eval-episodes", type=int, default=100)
    args = parser.parse_args()
    started = time.perf_counter()
    rate = run_sb3(args) if args.learner == "sb3" else run_ours(args)
    print(
        f"{args.learner} {args.subtask} seed {args.seed} lr {args.lr}: P(complete [s]) = {rate:.2f} "
        f"after {args.steps} steps ({time.perf_counter() - started:.0f} s)"
    )


if __name__ == "__main__":
    main()
