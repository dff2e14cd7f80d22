"""Value iteration and asynchronous VI on a large sparse finite multi-task MDP.

The instance of issue 3: S = 10,000 states, A = 4 actions, K = 5 subtasks, 5 random successors per
state-action (``random_finite_mdp``, 200 final states per subtask, 3 landing states per jump,
gamma = 0.99). Measured, each as the median of repeats in one run:

* time to a Bellman residual of 1e-8 for value iteration (target: under 10 s);
* the same for asynchronous VI with exact subtask solves (``F_async``) and with ``m = 10`` steps
  (``F_m``), sequentially and with 2 worker processes;
* the 2-worker speed-up of the per-subtask solves (their wall time, from the results'
  ``subtask_seconds``) and of the whole call (which includes starting the pool).

BLAS libraries run one thread per process unless ``--blas-threads`` says otherwise, so that the
sequential run uses one core and the 2-worker run two: by default OpenBLAS would already spread a
sequential run's Krylov solves over both cores, hiding what the parallel subtask solves add. The
machine's load average is recorded, since other jobs on a shared machine distort the speed-up.

    python benchmarks/bench_tabular.py            # the full instance, 3 repeats
    python benchmarks/bench_tabular.py --quick    # a smoke run (S = 2,000, 1 repeat)
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__":
    # Must be set before numpy loads its BLAS; worker processes inherit it.
    _threads = sys.argv[sys.argv.index("--blas-threads") + 1] if "--blas-threads" in sys.argv else "1"
    for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_name] = _threads

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from robust_options.algos import tabular
from robust_options.algos.tabular import async_value_iteration, value_iteration
from robust_options.envs.finite import random_finite_mdp

RESULTS = Path(__file__).resolve().parent / "results" / "tabular"


def _spin(count: int) -> float:
    """Pure-Python CPU work (no memory traffic): what two processes can run in parallel here."""
    start = time.perf_counter()
    total = 0
    for i in range(count):
        total += i
    return time.perf_counter() - start


def parallel_capacity(count: int = 10_000_000) -> float:
    """Time of two CPU loops one after the other over their time in 2 processes (2.0 on two idle cores)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_spin, [1, 1]))
        start = time.perf_counter()
        list(pool.map(_spin, [count, count]))
        parallel = time.perf_counter() - start
    start = time.perf_counter()
    _spin(count)
    _spin(count)
    return (time.perf_counter() - start) / parallel


def one_round(mdp, repeats: int = 5) -> dict:
    """Seconds of one round of the 5 exact subtask solves (the first outer iteration's): in this
    process, in a pool of 1 worker (the pool's own overhead) and of 2 workers; medians of repeats."""
    model = tabular._Model(mdp)
    transitions = sp.csr_matrix(model.P)
    rewards = [np.ascontiguousarray(mdp.rewards[k].T) for k in range(mdp.num_subtasks)]
    finals = [np.flatnonzero(mdp.final[k]) for k in range(mdp.num_subtasks)]
    extended, _ = model.extend(np.zeros((mdp.num_states, mdp.num_subtasks)))
    stepped = model.q(extended).max(axis=0)
    jobs = [(k, stepped[:, k].copy(), extended[finals[k], k], None, 10_000) for k in range(mdp.num_subtasks)]

    def timed(run):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            run()
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    seconds = {
        "in_process": timed(
            lambda: [tabular._run_subtask(transitions, rewards, model.gamma, finals, *job) for job in jobs]
        )
    }
    for workers in (1, 2):
        pool = tabular._start_pool(workers, "spawn", (transitions, rewards, model.gamma, finals))
        try:
            seconds[f"pool_{workers}"] = timed(
                lambda pool=pool: [f.result() for f in [pool.submit(tabular._worker_solve, *job) for job in jobs]]
            )
        finally:
            pool.shutdown()
    return seconds


def median_of(runs, key):
    return statistics.median(getattr(run, key) for run in runs)


def measure(args) -> dict:
    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    mdp = random_finite_mdp(
        args.states,
        4,
        5,
        successors_per_action=5,
        final_per_subtask=args.states // 50,
        jump_support=3,
        gamma=args.gamma,
        sparse=True,
        seed=args.seed,
    )
    build_seconds = time.perf_counter() - start
    print(f"instance: {mdp} built in {build_seconds:.2f} s, nnz(P) = {mdp.stacked_transitions.nnz}")

    vi_runs = [value_iteration(mdp, tol=args.tol) for _ in range(args.repeats)]
    reference = vi_runs[0]
    vi = {
        "seconds": median_of(vi_runs, "seconds"),
        "iterations": reference.iterations,
        "residual": reference.residual,
        "objective": reference.objective,
        "seconds_per_iteration": median_of(vi_runs, "seconds") / reference.iterations,
    }
    print(f"value iteration: {vi['seconds']:.2f} s, {vi['iterations']} iterations, residual {vi['residual']:.2e}")

    variants = {}
    for label, inner_steps in (("exact", None), ("m=10", 10)):
        entry = {}
        by_workers = {}
        for workers in (1, 2):
            runs = [
                async_value_iteration(mdp, inner_steps=inner_steps, tol=args.tol, n_workers=workers)
                for _ in range(args.repeats)
            ]
            by_workers[workers] = runs[0]
            entry[f"workers_{workers}"] = {
                "seconds": median_of(runs, "seconds"),
                "subtask_seconds": median_of(runs, "subtask_seconds"),
                "outer_iterations": runs[0].iterations,
                "inner_iterations_per_subtask": runs[0].inner_iterations.sum(axis=0).tolist(),
                "residual": runs[0].residual,
                "max_abs_difference_from_vi": float(np.abs(runs[0].values - reference.values).max()),
            }
        one, two = entry["workers_1"], entry["workers_2"]
        entry["identical_with_2_workers"] = bool(
            np.array_equal(by_workers[1].values, by_workers[2].values)
            and np.array_equal(by_workers[1].policy, by_workers[2].policy)
        )
        entry["subtask_speedup_2_workers"] = one["subtask_seconds"] / two["subtask_seconds"]
        entry["total_speedup_2_workers"] = one["seconds"] / two["seconds"]
        variants[label] = entry
        print(
            f"async VI ({label}): {one['seconds']:.2f} s sequential ({one['outer_iterations']} outer iterations), "
            f"{two['seconds']:.2f} s with 2 workers; per-subtask solves {one['subtask_seconds']:.2f} s -> "
            f"{two['subtask_seconds']:.2f} s (x{entry['subtask_speedup_2_workers']:.2f}); "
            f"identical: {entry['identical_with_2_workers']}; |V - V_VI| = {one['max_abs_difference_from_vi']:.1e}"
        )
    capacity = parallel_capacity()
    print(f"parallel capacity of 2 processes on this machine now: x{capacity:.2f} (2.0 = two idle cores)")
    round_seconds = one_round(mdp)
    print(
        "one round of the exact subtask solves: "
        + ", ".join(f"{name} {value * 1000:.0f} ms" for name, value in round_seconds.items())
    )
    return {
        "parallel_capacity_2_processes": capacity,
        "exact_subtask_round_seconds": round_seconds,
        "instance": {
            "states": mdp.num_states,
            "actions": mdp.num_actions,
            "subtasks": mdp.num_subtasks,
            "successors_per_action": 5,
            "final_per_subtask": args.states // 50,
            "jump_support": 3,
            "gamma": mdp.gamma,
            "seed": args.seed,
            "build_seconds": build_seconds,
        },
        "tol": args.tol,
        "repeats": args.repeats,
        "value_iteration": vi,
        "async_value_iteration": variants,
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "load_average_before": load_before,
            "load_average_after": os.getloadavg()[0],
        },
    }


def write(results: dict, name: str) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(results, indent=2) + "\n")
    inst, vi = results["instance"], results["value_iteration"]
    lines = [
        "# Tabular solvers",
        "",
        f"Command: `{results['command']}`.",
        "",
        f"Instance: S = {inst['states']:,}, A = {inst['actions']}, K = {inst['subtasks']}, "
        f"{inst['successors_per_action']} successors per state-action, {inst['final_per_subtask']} final states "
        f"per subtask, gamma = {inst['gamma']}; tolerance {results['tol']:g} on the Bellman residual; medians of "
        f"{results['repeats']} runs on {results['machine']['cpus']} CPUs (Python {results['machine']['python']}, "
        f"{results['machine']['blas_threads']} BLAS thread(s) per process; 1-minute load average "
        f"{results['machine']['load_average_before']:.1f} before, {results['machine']['load_average_after']:.1f} "
        "after, other jobs included).",
        "",
        "| solver | workers | seconds | outer iterations | per-subtask solves (s) | max abs diff vs VI |",
        "|---|---|---|---|---|---|",
        f"| value iteration | 1 | {vi['seconds']:.2f} | {vi['iterations']} | - | 0 |",
    ]
    for label, entry in results["async_value_iteration"].items():
        for workers in (1, 2):
            run = entry[f"workers_{workers}"]
            lines.append(
                f"| async VI ({label}) | {workers} | {run['seconds']:.2f} | {run['outer_iterations']} | "
                f"{run['subtask_seconds']:.2f} | {run['max_abs_difference_from_vi']:.1e} |"
            )
    lines += [
        "",
        "2-worker speed-up (same run). Two pure-Python CPU loops ran "
        f"x{results['parallel_capacity_2_processes']:.2f} as fast in 2 processes as one after the other (x2.0 on two "
        "idle cores): about the most any 2-process speed-up could reach on this machine at the time.",
        "",
    ]
    for label, entry in results["async_value_iteration"].items():
        lines.append(
            f"- async VI ({label}): per-subtask solves x{entry['subtask_speedup_2_workers']:.2f}, whole call "
            f"x{entry['total_speedup_2_workers']:.2f} (pool start included); results identical to sequential: "
            f"{entry['identical_with_2_workers']}"
        )
    rounds = results["exact_subtask_round_seconds"]
    lines += [
        "",
        f"One round of the 5 exact subtask solves (median of 5): {rounds['in_process'] * 1000:.0f} ms in the "
        f"calling process, {rounds['pool_1'] * 1000:.0f} ms in a 1-worker pool (the pool's overhead), "
        f"{rounds['pool_2'] * 1000:.0f} ms with 2 workers.",
    ]
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=10_000)
    parser.add_argument("--gamma", type=float, default=0.99)
    parser.add_argument("--tol", type=float, default=1e-8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--blas-threads", type=int, default=1, help="BLAS threads per process (read at start)")
    parser.add_argument("--quick", action="store_true", help="S = 2,000 and one repeat; results not written")
    args = parser.parse_args()
    if args.quick:
        args.states, args.repeats = 2_000, 1
    results = measure(args)
    results["command"] = "python benchmarks/bench_tabular.py " + " ".join(sys.argv[1:])
    if not args.quick:
        write(results, "tabular")
        print(f"wrote {RESULTS / 'tabular.json'} and {RESULTS / 'tabular.md'}")


if __name__ == "__main__":
    main()
