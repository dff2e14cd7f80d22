"""The game-solving baselines MADDPG and PAIRED on Rooms, and PAIRED's per-subtask check.

Two parts (``all`` runs both):

* **fixed**: PAIRED with the adversary pinned to one subtask (``fixed_task = [s] * 5``), one run
  per subtask and seed for ``--fixed-steps`` env steps (both agents' steps counted); the
  protagonist's options are then scored on the one-subtask task ``[s]`` (``--eval-episodes``
  episodes from the env's start distribution, deterministic actions) and on ``[s] * 5``. The target
  (issue 13): every subtask completed with probability >= 0.9.
* **rooms**: MADDPG and PAIRED with the paper's settings (``robust_options.algos.registry``) for each
  seed and ``--steps`` env steps, a learning curve from periodic evaluation against a random
  adversary (``RobustEvalCallback``, ``--curve-points`` points), then the final options against the
  random (100 episodes), MCTS (``--mcts-simulations``) and exhaustive (all 3^5 tasks,
  ``--exhaustive-episodes`` each) adversaries on tasks of length 5.

The issue's budget is ``rooms --steps 300000 --seeds 0 1 2`` (MADDPG about 20 min and PAIRED about
13 min per seed on one free core); the default here is a reduced one for a shared 2-core machine.

    python benchmarks/bench_baselines.py fixed                          # results/baselines/paired_fixed.{json,md}
    python benchmarks/bench_baselines.py rooms --steps 300000 --seeds 0 1 2   # results/baselines/baselines.{json,md}
    python benchmarks/bench_baselines.py all --quick                    # a smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from robust_options._io import write_report

RESULTS = Path(__file__).resolve().parent / "results" / "baselines"
ENV_ID = "RobustRooms-v0"


def _write(out: Path, result: dict[str, Any], lines: list[str]) -> None:
    write_report(out, result, "\n".join(lines))


def _machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs (shared with other jobs)"


def fixed_run(
    subtask: str,
    seed: int,
    steps: int,
    episodes: int,
    learning_rate: float | None = None,
    timeout_penalty: float | None = None,
) -> dict[str, Any]:
    """One PAIRED run pinned to ``[subtask] * 5``, scored on ``[subtask]`` and ``[subtask] * 5``.

    ``learning_rate`` and ``timeout_penalty`` ``None``: PAIRED's settings for Rooms.
    """
    import torch

    torch.set_num_threads(1)
    import robust_options  # noqa: F401
    from robust_options.algos.baselines.paired import PAIRED
    from robust_options.envs.core import FixedTaskAdversary
    from robust_options.eval.evaluate import evaluate

    model = PAIRED(
        ENV_ID, seed=seed, fixed_task=[subtask] * 5, learning_rate=learning_rate, timeout_penalty=timeout_penalty
    )
    started = time.perf_counter()
    model.learn(steps)
    wall = time.perf_counter() - started
    scores = {}
    for length in (1, 5):
        # The first subtask pinned by the env, every next one by the task.
        result = evaluate(
            model,
            ENV_ID,
            adversary=FixedTaskAdversary([model.subtasks.index(subtask)] * length),
            length=length,
            n_episodes=episodes,
            seed=seed,
            progress_bar=False,
            env_kwargs=dict(initial_subtask=subtask),
        )
        scores[f"length_{length}"] = dict(
            success_rate=result.success_rate, mean_subtasks_completed=result.mean_subtasks_completed
        )
    return dict(
        subtask=subtask,
        seed=seed,
        steps=model.num_timesteps,
        wall_time_s=wall,
        **scores,
        curve=[
            dict(
                num_timesteps=r["num_timesteps"],
                completions=r["protagonist_completions"],
                episodes=r["protagonist_episodes"],
            )
            for r in model.iteration_log
        ],
    )


def run_fixed(args: argparse.Namespace, argv: list[str]) -> None:
    jobs = [(s, seed) for s in args.subtasks for seed in args.seeds]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        runs = [
            f.result()
            for f in [
                pool.submit(
                    fixed_run, s, seed, args.fixed_steps, args.eval_episodes, args.learning_rate, args.timeout_penalty
                )
                for s, seed in jobs
            ]
        ]
    result = dict(
        command=_command(argv),
        machine=_machine(),
        steps=args.fixed_steps,
        seeds=args.seeds,
        learning_rate=args.learning_rate,
        timeout_penalty=args.timeout_penalty,
        runs=runs,
    )
    lines = [
        "# PAIRED with the adversary fixed to one subtask (Rooms)",
        "",
        f"Command: `{result['command']}`; {result['machine']}. {args.fixed_steps} env steps per run (both agents).",
        "Protagonist, deterministic actions, episodes from the env's start distribution.",
        "",
        "| subtask | seed | P(complete [s]) | P(complete [s]*5) | mean subtasks of [s]*5 | >= 0.9 |",
        "|---|---|---|---|---|---|",
    ]
    for run in runs:
        one, five = run["length_1"], run["length_5"]
        lines.append(
            f"| {run['subtask']} | {run['seed']} | {one['success_rate']:.2f} | {five['success_rate']:.2f} | "
            f"{five['mean_subtasks_completed']:.2f} | {'yes' if one['success_rate'] >= 0.9 else 'no'} |"
        )
    _write(args.out_dir / (args.name or _default_name("paired_fixed", args)), result, lines)
    print("\n".join(lines))


def rooms_run(
    algo: str, seed: int, steps: int, curve_points: int, mcts_simulations: int, exhaustive_episodes: int
) -> dict[str, Any]:
    """One method and seed on Rooms: train with a learning curve, then the three adversaries."""
    import torch

    torch.set_num_threads(1)
    import gymnasium as gym

    import robust_options  # noqa: F401
    from robust_options.algos.registry import get_algorithm
    from robust_options.eval.callbacks import RobustEvalCallback
    from robust_options.eval.evaluate import evaluate

    spec = get_algorithm(algo)
    model = spec.make(gym.make(ENV_ID), seed=seed, **spec.hyperparameters(ENV_ID))
    curve = RobustEvalCallback(
        ENV_ID,
        eval_freq=max(steps // curve_points, 1),
        adversaries=("random",),
        n_episodes=100,
        seed=0,
        evaluate_at_start=True,
    )
    started = time.perf_counter()
    model.learn(steps, callback=curve)
    wall = time.perf_counter() - started
    final = {}
    for name, kwargs in (("random", {}), ("mcts", dict(n_simulations=mcts_simulations)), ("exhaustive", {})):
        n = exhaustive_episodes if name == "exhaustive" else 100
        result = evaluate(
            model,
            ENV_ID,
            adversary=name,
            length=5,
            n_episodes=n,
            seed=seed,
            progress_bar=False,
            adversary_kwargs=kwargs or None,
        )
        final[name] = dict(
            success_rate=result.success_rate,
            mean_subtasks_completed=result.mean_subtasks_completed,
            worst_task=result.worst_task,
        )
    return dict(algo=algo, seed=seed, steps=model.num_timesteps, wall_time_s=wall, final=final, curve=curve.rows)


def _merge_runs(previous: Path, runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``runs`` after the runs of ``previous`` (a results JSON) that they do not replace (same method and seed)."""
    if not previous.is_file():
        return runs
    new = {(run["algo"], run["seed"]) for run in runs}
    kept = [run for run in json.loads(previous.read_text())["runs"] if (run["algo"], run["seed"]) not in new]
    return sorted(kept + runs, key=lambda run: (run["algo"], run["seed"]))


def run_rooms(args: argparse.Namespace, argv: list[str]) -> None:
    jobs = [(algo, seed) for algo in args.algos for seed in args.seeds]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [
            pool.submit(rooms_run, a, s, args.steps, args.curve_points, args.mcts_simulations, args.exhaustive_episodes)
            for a, s in jobs
        ]
        runs = [f.result() | {"command": _command(argv), "machine": _machine()} for f in futures]
    out = args.out_dir / (args.name or _default_name("baselines", args))
    if args.merge:
        runs = _merge_runs(out.parent / f"{out.name}.json", runs)
    write_rooms_report(out, runs)


def write_rooms_report(out: Path, runs: list[dict[str, Any]]) -> None:
    """``out.{json,md}``: the table, the learning curves and each run's command."""
    lines = [
        "# MADDPG and PAIRED on Rooms (tasks of length 5)",
        "",
        "P(complete task) / mean subtasks completed, deterministic options. Each run's command is listed "
        "below the table (`--merge` adds runs to an earlier results file).",
        "",
        "| method | seed | env steps | random | MCTS | exhaustive (worst task) | wall (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        cells = " | ".join(
            f"{run['final'][n]['success_rate']:.2f} / {run['final'][n]['mean_subtasks_completed']:.2f}"
            for n in ("random", "mcts", "exhaustive")
        )
        lines.append(f"| {run['algo']} | {run['seed']} | {run['steps']:,} | {cells} | {run['wall_time_s']:.0f} |")
    lines += ["", "Learning curves (random adversary, P(complete task) at each evaluation):", ""]
    for run in runs:
        points = ", ".join(f"{row['timesteps']}: {row['random_success_rate']:.2f}" for row in run["curve"])
        lines.append(f"- {run['algo']} seed {run['seed']}: {points}")
    lines += ["", "Commands (machine):", ""]
    for command in dict.fromkeys((run["command"], run["machine"]) for run in runs):
        lines.append(f"- `{command[0]}` ({command[1]})")
    _write(out, dict(runs=runs), lines)
    print("\n".join(lines))


def _default_name(name: str, args: argparse.Namespace) -> str:
    return f"{name}_quick" if args.quick else name  # a smoke run keeps the full run's results


def _command(argv: list[str]) -> str:
    return " ".join(["python", "benchmarks/bench_baselines.py", *argv])


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=("fixed", "rooms", "all"))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--fixed-steps", type=int, default=60_000)
    parser.add_argument("--subtasks", nargs="+", default=["left", "right", "up"], choices=("left", "right", "up"))
    parser.add_argument("--name", help="stem of the results files (default: paired_fixed / baselines)")
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument("--learning-rate", type=float, help="fixed: PPO's learning rate (default: PAIRED's for Rooms)")
    parser.add_argument(
        "--timeout-penalty",
        type=float,
        help="fixed: subtracted at a time-out (default: PAIRED's, the authors' -B)",
    )
    parser.add_argument("--algos", nargs="+", default=["maddpg", "paired"], choices=("maddpg", "paired"))
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--curve-points", type=int, default=5)
    parser.add_argument("--mcts-simulations", type=int, default=1000)
    parser.add_argument("--exhaustive-episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="tiny budgets, for a smoke run")
    parser.add_argument(
        "--merge", action="store_true", help="rooms: keep the results file's other runs (other methods or seeds)"
    )
    parser.add_argument("--out-dir", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.quick:
        args.fixed_steps, args.steps, args.eval_episodes = 2048, 3000, 10
        args.mcts_simulations, args.exhaustive_episodes, args.curve_points = 20, 2, 2
    if args.part in ("fixed", "all"):
        run_fixed(args, argv)
    if args.part in ("rooms", "all"):
        run_rooms(args, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
