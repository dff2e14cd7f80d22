"""AROSAC on Rooms: wall-time speed-up of parallel subtask training, and robustness of AROSAC, DAGGER, NAIVE.

Two parts (``speedup``, ``quality``; ``all`` runs both; ``report --merge FILE`` takes the sections of
another results file in and rewrites the report):

* **speedup**: one AROSAC per worker count (1, 2 and 3 local processes), the paper's SAC settings,
  ``--speedup-steps`` SAC steps per subtask per iteration. After a warm-up iteration (worker
  start-up, SAC's random-action phase), the models take turns, one iteration each, for
  ``--speedup-repeats`` rounds, so drifts in the machine's load hit every model alike; the
  figures are medians. The models must end with identical weights (same seed, same result
  whatever the worker count), which the script checks. With K = 3 equal subtask trainings, 2
  workers cannot beat 1.5x (one worker trains two subtasks); 3 processes on 2 cores can.
* **quality**: each method (AROSAC, DAGGER, NAIVE; ROSAC beside them with ``--rosac-steps``) for
  each seed, ``--iterations`` iterations of ``--steps-per-iteration`` SAC steps per subtask,
  evaluated against the strongest adversary (exhaustive search over all 3^5 tasks of length 5,
  ``--eval-episodes`` episodes per task: the worst task's success rate) and against a random
  adversary (100 episodes), both with deterministic actions.

The paper's budget is ``--iterations 50 --steps-per-iteration 10000 --seeds 0 1 2`` (and ROSAC
for 500k steps); on two cores that is about 11 hours, so the defaults are a reduced budget
(15 x 5000 steps, seeds 0-2: about 75 min on 2 cores, enough for AROSAC's options to form).

    python benchmarks/bench_arosac.py all                      # reduced budget, results/arosac/arosac.{json,md}
    python benchmarks/bench_arosac.py quality --iterations 50 --steps-per-iteration 10000 --rosac-steps 500000
    python benchmarks/bench_arosac.py all --quick              # a smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import robust_options
from robust_options._io import write_report
from robust_options.algos import AROSAC, DAGGER, NAIVE, ROSAC
from robust_options.algos.arosac.parallel import assign_subtasks
from robust_options.eval import evaluate

RESULTS = Path(__file__).resolve().parent / "results" / "arosac"
ENV_ID = "RobustRooms-v0"
METHODS = {"arosac": AROSAC, "dagger": DAGGER, "naive": NAIVE}


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def _cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# ----------------------------------------------------------------------------- speed-up
def speedup(steps: int, repeats: int, worker_counts: list[int], n_rollouts: int) -> dict[str, Any]:
    """Median wall time of one AROSAC iteration per worker count (interleaved rounds)."""
    load_before = _load()
    models = {
        n: AROSAC(
            "MultiTaskPolicy", gym.make(ENV_ID), steps_per_iteration=steps, n_workers=n, n_rollouts=n_rollouts, seed=0
        )
        for n in worker_counts
    }
    for n, model in models.items():  # warm-up: start the workers, pass SAC's random-action phase
        started = time.perf_counter()
        model.learn(10**12, max_iterations=1)
        print(f"warm-up, {n} worker(s): {time.perf_counter() - started:.1f} s", flush=True)
    times: dict[int, list[float]] = {n: [] for n in models}
    train: dict[int, list[float]] = {n: [] for n in models}
    # CPU seconds of each subtask's training: with them, the training phase's critical path on
    # idle cores (the busiest worker's sum), which other jobs on the machine do not distort.
    cpu_total: dict[int, list[float]] = {n: [] for n in models}
    cpu_path: dict[int, list[float]] = {n: [] for n in models}
    for round_ in range(repeats):
        for n, model in models.items():
            started = time.perf_counter()
            model.learn(10**12, max_iterations=1, reset_num_timesteps=False)
            times[n].append(time.perf_counter() - started)
            train[n].append(model.iteration_log[-1]["train_time_s"])
            cpu = [entry["worker_cpu_s"] for entry in model.iteration_log[-1]["subtasks"].values()]
            cpu_total[n].append(sum(cpu))
            cpu_path[n].append(max(sum(cpu[k] for k in group) for group in assign_subtasks(len(cpu), n)))
            print(f"round {round_ + 1}, {n} worker(s): {times[n][-1]:.2f} s", flush=True)
    states = {n: model.policy.state_dict() for n, model in models.items()}
    reference = states[worker_counts[0]]
    identical = all(all(torch.equal(reference[k], s[k]) for k in reference) for s in states.values())
    for model in models.values():
        model.close()
    base = statistics.median(times[worker_counts[0]])
    rows = []
    for n in worker_counts:
        median = statistics.median(times[n])
        rows.append(
            {
                "n_workers": n,
                "iteration_s_median": median,
                "iteration_s": times[n],
                "train_s_median": statistics.median(train[n]),
                "speedup": base / median,
                "training_cpu_s_median": statistics.median(cpu_total[n]),
                "training_cpu_critical_path_s_median": statistics.median(cpu_path[n]),
                # On idle cores: the busiest worker's CPU time, or the total spread over the cores.
                "ideal_training_speedup": statistics.median(
                    [total / max(path, total / _cpus()) for total, path in zip(cpu_total[n], cpu_path[n])]
                ),
            }
        )
    return {
        "steps_per_iteration": steps,
        "n_rollouts": n_rollouts,
        "repeats": repeats,
        "rows": rows,
        "identical_weights": identical,
        "load_before": load_before,
        "load_after": _load(),
    }


# ----------------------------------------------------------------------------- quality
def _evaluate(model: Any, episodes: int) -> dict[str, Any]:
    worst = evaluate(model, ENV_ID, "exhaustive", length=5, n_episodes=episodes, seed=0)
    random = evaluate(model, ENV_ID, "random", length=5, n_episodes=100, seed=0)
    return {
        "exhaustive_success_rate": worst.success_rate,
        "exhaustive_mean_subtasks_completed": worst.mean_subtasks_completed,
        "worst_task": "-".join(worst.worst_task or ()),
        "mean_task_success_rate": float(np.mean(list(worst.task_success_rates.values()))),
        "random_success_rate": random.success_rate,
        "random_mean_subtasks_completed": random.mean_subtasks_completed,
    }


def quality(
    methods: list[str],
    seeds: list[int],
    iterations: int,
    steps: int,
    rosac_steps: int,
    episodes: int,
    previous: dict[str, Any] | None = None,
    checkpoint: Any = None,
    n_workers: int | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    """Train every method for every seed, then evaluate against the exhaustive and random adversaries.

    Runs of ``previous`` (an earlier result with the same budget) for other methods or seeds are kept,
    so the parts of a long comparison can be run one after another; with ``resume`` the runs it
    already holds are kept and not run again. ``checkpoint(result)`` is called
    after every run with the result so far.
    """
    budget = {"iterations": iterations, "steps_per_iteration": steps, "eval_episodes_per_task": episodes}
    runs = []
    if previous and all(previous.get(key) == value for key, value in budget.items()):
        rerun = {(m, s) for m in methods for s in seeds} if not resume else set()
        runs = [r for r in previous["runs"] if (r["method"], r["seed"]) not in rerun]
        if "rosac" not in methods:
            rosac_steps = previous.get("rosac_steps", 0)
    done = {(r["method"], r["seed"]) for r in runs}
    # Seed-major, so a comparison cut short still has every method for the seeds it finished.
    for seed in seeds:
        for method in methods:
            if (method, seed) in done:
                continue
            started = time.perf_counter()
            if method == "rosac":
                model = ROSAC("MultiTaskPolicy", ENV_ID, seed=seed)
                model.learn(rosac_steps)
            else:
                model = METHODS[method](gym.make(ENV_ID), steps_per_iteration=steps, n_workers=n_workers, seed=seed)
                model.learn(10**12, max_iterations=iterations)
            wall = time.perf_counter() - started
            run = {"method": method, "seed": seed, "env_steps": int(model.num_timesteps), "train_time_s": wall}
            run.update(_evaluate(model, episodes))
            if method != "rosac":
                run["iterations"] = model.iteration
                run["initial_states"] = [len(d) for d in model.initial_states]
                # Per iteration, each subtask's completion rate in its own subtask MDP episodes.
                run["training_success"] = [
                    {name: round(entry["success_rate"], 3) for name, entry in log["subtasks"].items()}
                    for log in model.iteration_log
                ]
                print(f"{method} seed {seed}, training success per iteration: {run['training_success']}", flush=True)
                model.close()
            runs.append(run)
            if checkpoint is not None:
                checkpoint(_quality_result(budget, rosac_steps, runs))
            print(
                f"{method} seed {seed}: {run['env_steps']} env steps in {wall:.0f} s; worst-task success "
                f"{run['exhaustive_success_rate']:.2f}, random {run['random_success_rate']:.2f}",
                flush=True,
            )
    return _quality_result(budget, rosac_steps, runs)


def _quality_result(budget: dict[str, Any], rosac_steps: int, runs: list[dict[str, Any]]) -> dict[str, Any]:
    summary = {}
    for method in dict.fromkeys(r["method"] for r in runs):
        mine = [r for r in runs if r["method"] == method]
        summary[method] = {
            key: {"mean": float(np.mean([r[key] for r in mine])), "std": float(np.std([r[key] for r in mine]))}
            for key in (
                "exhaustive_success_rate",
                "exhaustive_mean_subtasks_completed",
                "mean_task_success_rate",
                "random_success_rate",
                "random_mean_subtasks_completed",
                "env_steps",
            )
        }
    return {
        **budget,
        "rosac_steps": rosac_steps,
        "seeds": sorted({r["seed"] for r in runs}),
        "runs": runs,
        "summary": summary,
    }


# ----------------------------------------------------------------------------- report
def markdown(results: dict[str, Any]) -> str:
    """The results as a Markdown report."""
    lines = ["# AROSAC on RobustRooms-v0", ""]
    machine = results.get("machine", {})
    lines.append(f"Machine: {machine.get('cpus')} CPUs, torch {machine.get('torch')}, Python {machine.get('python')}.")
    lines.append("")
    if "speedup" in results:
        s = results["speedup"]
        lines += [
            "## Parallel subtask training: wall time of one iteration",
            "",
            f"Command: `{s.get('command', 'not recorded')}`.",
            "",
            f"{s['steps_per_iteration']} SAC steps per subtask (3 subtasks) + {s['n_rollouts']} rollouts per "
            f"iteration, the paper's SAC settings (hidden 64, batch 100), local processes; medians of "
            f"{s['repeats']} interleaved rounds after a warm-up iteration; load average {s['load_before']:.2f} "
            f"before, {s['load_after']:.2f} after.",
            "",
            "| workers | iteration (s) | of which subtask training (s) | wall-time speed-up over 1 worker "
            "| training CPU (s) | busiest worker's CPU (s) | speed-up on idle cores (CPU bound) |",
            "|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for row in s["rows"]:
            lines.append(
                f"| {row['n_workers']} | {row['iteration_s_median']:.2f} | {row['train_s_median']:.2f} | "
                f"{row['speedup']:.2f}x | {row['training_cpu_s_median']:.2f} | "
                f"{row['training_cpu_critical_path_s_median']:.2f} | {row['ideal_training_speedup']:.2f}x |"
            )
        lines += [
            "",
            f"Identical weights across worker counts: {'yes' if s['identical_weights'] else 'NO'}.",
            "The last column is the training phase's speed-up on cores nobody else uses, from CPU seconds (which "
            "other jobs on the machine do not inflate): the subtask trainings' total divided by the larger of the "
            "busiest worker's share and the total spread over the machine's cores. With 3 equal subtask trainings, "
            "2 workers run 2 of them one after the other, so 1.5x is their ceiling; 3 processes on 2 cores can "
            "reach 2x. AROSAC's default for local processes is one per subtask (the 3-worker row).",
            "",
        ]
    if "quality" in results:
        q = results["quality"]
        lines += [
            "## Robustness: AROSAC, DAGGER, NAIVE" + (" and ROSAC" if "rosac" in q["summary"] else ""),
            "",
            f"Command: `{q.get('command', 'not recorded')}`.",
            "",
            f"{q['iterations']} iterations x {q['steps_per_iteration']} SAC steps per subtask"
            + (f"; ROSAC {q['rosac_steps']} env steps" if "rosac" in q["summary"] else "")
            + f"; seeds {q['seeds']}. Evaluation with deterministic actions: the exhaustive adversary (all 243 "
            f"tasks of length 5, {q['eval_episodes_per_task']} episodes each; the worst task's success rate) and "
            "the random adversary (100 episodes of length 5). Mean +- std over seeds.",
            "",
            "| method | env steps | worst task P(success) | worst task subtasks | mean over tasks P(success) "
            "| random P(success) | random subtasks |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for method, m in q["summary"].items():

            def cell(key: str, digits: int = 2) -> str:
                return f"{m[key]['mean']:.{digits}f} +- {m[key]['std']:.{digits}f}"  # noqa: B023

            lines.append(
                f"| {method.upper()} | {m['env_steps']['mean']:,.0f} | {cell('exhaustive_success_rate')} | "
                f"{cell('exhaustive_mean_subtasks_completed')} | {cell('mean_task_success_rate')} | "
                f"{cell('random_success_rate')} | {cell('random_mean_subtasks_completed')} |"
            )
        lines += [
            "",
            "Per run (last column: each subtask's completion rate in its own subtask MDP during the last iteration):",
            "",
            "| method | seed | env steps | train (s) | worst task | worst P | random P | training completion rate |",
            "|---|---:|---:|---:|---|---:|---:|---|",
        ]
        for r in q["runs"]:
            last = r.get("training_success", [{}])[-1]
            training = ", ".join(f"{name} {rate:.2f}" for name, rate in last.items())
            lines.append(
                f"| {r['method'].upper()} | {r['seed']} | {r['env_steps']:,} | {r['train_time_s']:.0f} | "
                f"{r['worst_task']} | {r['exhaustive_success_rate']:.2f} | {r['random_success_rate']:.2f} | "
                f"{training} |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=("speedup", "quality", "all", "report"), nargs="?", default="all")
    parser.add_argument(
        "--merge", type=Path, nargs="*", default=[], help="result JSON files whose sections to take in (report)"
    )
    parser.add_argument("--quick", action="store_true", help="a smoke run with tiny budgets")
    parser.add_argument("--speedup-steps", type=int, default=2000, help="SAC steps per subtask per timed iteration")
    parser.add_argument("--speedup-repeats", type=int, default=3, help="interleaved timed rounds")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 3], help="worker counts to time")
    parser.add_argument("--iterations", type=int, default=15, help="AROSAC/DAGGER/NAIVE iterations (paper: 50)")
    parser.add_argument("--steps-per-iteration", type=int, default=5000, help="SAC steps per subtask (paper: 10000)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--methods", nargs="+", default=["arosac", "dagger", "naive"], choices=[*METHODS, "rosac"])
    parser.add_argument("--rosac-steps", type=int, default=0, help="also train ROSAC for this many env steps")
    parser.add_argument(
        "--n-workers",
        type=int,
        default=None,
        help="workers of the quality runs (default: AROSAC's, one process per subtask)",
    )
    parser.add_argument("--resume", action="store_true", help="keep finished quality runs of the same budget")
    parser.add_argument("--eval-episodes", type=int, default=20, help="episodes per task for the exhaustive adversary")
    parser.add_argument("--out", type=Path, default=RESULTS / "arosac", help="results path, without suffix")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.quick:
        args.speedup_steps, args.speedup_repeats, args.workers = 300, 1, [1, 2]
        args.iterations, args.steps_per_iteration, args.seeds, args.eval_episodes = 1, 300, [0], 2
        args.out = Path(str(args.out) + "_quick")
    methods = list(args.methods)
    if args.rosac_steps and "rosac" not in methods:
        methods.append("rosac")

    json_path = args.out.parent / f"{args.out.name}.json"

    def write(data: dict[str, Any]) -> str:
        report = markdown(data)
        write_report(args.out, data, report)
        return report

    results: dict[str, Any] = json.loads(json_path.read_text()) if json_path.exists() else {}
    results["machine"] = {
        "cpus": _cpus(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "robust_options": robust_options.__version__,
    }
    for path in args.merge:  # e.g. a speedup measured by another invocation, beside a long quality run
        merged = json.loads(path.read_text())
        results.update({key: merged[key] for key in ("speedup", "quality") if key in merged})
    command = "python benchmarks/bench_arosac.py " + " ".join(sys.argv[1:])
    if args.part in ("speedup", "all"):
        results["speedup"] = speedup(args.speedup_steps, args.speedup_repeats, args.workers, n_rollouts=100)
        results["speedup"]["command"] = command
    if args.part in ("quality", "all"):
        results["quality"] = quality(
            methods,
            args.seeds,
            args.iterations,
            args.steps_per_iteration,
            args.rosac_steps,
            args.eval_episodes,
            previous=results.get("quality"),
            checkpoint=lambda partial: write({**results, "quality": {**partial, "command": command}}),
            n_workers=args.n_workers,
            resume=args.resume,
        )
        results["quality"]["command"] = command
    print(write(results))


if __name__ == "__main__":
    main()
