"""MADDPG verified on its own paper's benchmark: MPE (the ``mpe2`` package) against a random policy.

For each env (``simple_spread_v4`` with continuous actions: the ``simple_spread_v3`` of PettingZoo,
renamed in ``mpe2``; ``simple_adversary_v3`` with discrete actions) and each seed, MADDPG trains
for ``--steps`` env steps with the original MADDPG's MPE settings (openai/maddpg,
``experiments/train.py``: lr 1e-2, batch 1024, gamma 0.95, 2 x 64 ReLU, tau 0.01, an update every
100 steps) except ``--learning-starts`` (the original's 25,600 would leave a short budget almost
no updates). Reported per agent: the mean episode return of the final policy over ``--episodes``
evaluation episodes (sampled actions, as MADDPG acts; seeded resets), and the same for a uniformly
random policy on the same reset seeds; also the mean training return over the first and last
``--window`` episodes (the learning curve's ends).

    python benchmarks/bench_maddpg_mpe.py                  # 3 seeds x 60k steps: results/maddpg_mpe/maddpg_mpe.*
    python benchmarks/bench_maddpg_mpe.py --steps 1500000  # the original MADDPG's budget (60,000 episodes)
    python benchmarks/bench_maddpg_mpe.py --quick          # a smoke run: results/maddpg_mpe/maddpg_mpe_quick.*
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from robust_options._io import write_report

RESULTS = Path(__file__).resolve().parent / "results" / "maddpg_mpe"
ENVS = {
    "simple_spread_v4": dict(module="simple_spread_v4", kwargs=dict(continuous_actions=True)),
    "simple_adversary_v3": dict(module="simple_adversary_v3", kwargs=dict()),
}


def make_env(name: str):
    import importlib

    spec = ENVS[name]
    return importlib.import_module(f"mpe2.{spec['module']}").parallel_env(**spec["kwargs"])


def episode_returns(env, act, seeds) -> dict[str, float]:
    """Mean return per agent over episodes reset with ``seeds``; ``act(observations) -> actions``."""
    totals: dict[str, list[float]] = {a: [] for a in env.possible_agents}
    for seed in seeds:
        observations, _ = env.reset(seed=int(seed))
        returns = dict.fromkeys(env.possible_agents, 0.0)
        while env.agents:
            observations, rewards, _, _, _ = env.step(act(observations))
            for agent, reward in rewards.items():
                returns[agent] += reward
        for agent in env.possible_agents:
            totals[agent].append(returns[agent])
    return {agent: float(np.mean(values)) for agent, values in totals.items()}


def run_one(name: str, seed: int, steps: int, learning_starts: int, episodes: int, window: int) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    from robust_options.algos.baselines.maddpg import MADDPG

    env = make_env(name)
    model = MADDPG(env, seed=seed, learning_starts=learning_starts)
    started = time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - started
    eval_env = make_env(name)
    seeds = np.random.SeedSequence([seed, 7]).generate_state(episodes)
    trained = episode_returns(eval_env, lambda o: model.predict(o, deterministic=False)[0], seeds)
    generator = np.random.default_rng(seed)
    for agent in eval_env.possible_agents:
        eval_env.action_space(agent).seed(int(generator.integers(2**31)))
    random_policy = episode_returns(
        eval_env, lambda o: {a: eval_env.action_space(a).sample() for a in eval_env.agents}, seeds
    )
    curve = model.episode_returns
    first = {a: float(np.mean([r[a] for r in curve[:window]])) for a in env.possible_agents}
    last = {a: float(np.mean([r[a] for r in curve[-window:]])) for a in env.possible_agents}
    return dict(
        env=name,
        seed=seed,
        steps=model.num_timesteps,
        wall_time_s=wall,
        episodes=len(curve),
        eval_trained=trained,
        eval_random=random_policy,
        train_first=first,
        train_last=last,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENVS), choices=list(ENVS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--learning-starts", type=int, default=2_500)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--window", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="3,000 steps, one seed, 10 episodes")
    parser.add_argument("--out", type=Path, default=RESULTS / "maddpg_mpe")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.seeds, args.episodes, args.window, args.learning_starts = 3000, [0], 10, 10, 500
        if args.out == RESULTS / "maddpg_mpe":
            args.out = RESULTS / "maddpg_mpe_quick"  # keep the full run's results
    jobs = [(name, seed) for name in args.envs for seed in args.seeds]
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [
            pool.submit(run_one, n, s, args.steps, args.learning_starts, args.episodes, args.window) for n, s in jobs
        ]
        runs = [f.result() for f in futures]
    summary = {}
    for name in args.envs:
        mine = [r for r in runs if r["env"] == name]
        agents = list(mine[0]["eval_trained"])
        summary[name] = {
            agent: {
                key: (float(np.mean([r[key][agent] for r in mine])), float(np.std([r[key][agent] for r in mine])))
                for key in ("eval_trained", "eval_random", "train_first", "train_last")
            }
            for agent in agents
        }
    result = dict(
        command=" ".join(["python", "benchmarks/bench_maddpg_mpe.py", *(argv if argv is not None else sys.argv[1:])]),
        machine=f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs (shared with other jobs)",
        settings=dict(
            steps=args.steps,
            learning_starts=args.learning_starts,
            episodes=args.episodes,
            window=args.window,
            seeds=args.seeds,
        ),
        wall_time_s=time.perf_counter() - started,
        runs=runs,
        summary=summary,
    )
    lines = [
        "# MADDPG on MPE (mpe2): trained vs random policy",
        "",
        f"Command: `{result['command']}`; {result['machine']}; {len(args.seeds)} seeds x {args.steps} env steps "
        f"(learning starts at {args.learning_starts}). Mean (std over seeds) episode return per agent.",
        "",
        "| env | agent | trained (eval) | random (eval) | training, first episodes | training, last episodes |",
        "|---|---|---|---|---|---|",
    ]
    for name, agents in summary.items():
        for agent, row in agents.items():
            cells = " | ".join(
                f"{row[k][0]:.2f} ± {row[k][1]:.2f}"
                for k in ("eval_trained", "eval_random", "train_first", "train_last")
            )
            lines.append(f"| {name} | {agent} | {cells} |")
    write_report(args.out, result, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
