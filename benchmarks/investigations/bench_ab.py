"""Two checkouts of the library timed side by side: ROSAC's training throughput, A against B.

A lever worth a few percent is lost in a shared machine's drift between two runs of
``benchmarks/bench_throughput.py``. Here both checkouts train at the same time, each in its own process and
both pinned to the same CPU (``--cpu``), so both see the same load. Each process times ROSAC (its
defaults, one gradient step per env step) and SB3's SAC doing the same arithmetic (the
configurations of ``bench_throughput.py``), interleaved, ``--repeats`` times ``--steps`` env
steps. SAC runs the same code in both processes: its two rates are the control. The two processes
need not get equal shares of the CPU, so the lever is B's ROSAC-to-SAC ratio over A's.

    python benchmarks/investigations/bench_ab.py --a /tmp/main-checkout --b . --env rooms --cpu 1
    python benchmarks/investigations/bench_ab.py --a ../old --b . --env f110 --steps 50 --repeats 8 --name ab_f110

Each checkout's library is imported from ``<checkout>/src``; this script and
``benchmarks/bench_throughput.py`` (which builds the models) come from this checkout. The results go
to ``investigations/results/ab/NAME.{json,md}`` with both checkouts' commits.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "ab"
ENVS = {"f110": "RobustF110-v0", "rooms": "RobustRooms-v0"}


def worker(env_id: str, steps: int, repeats: int, warmup: int) -> dict[str, Any]:
    """Time ROSAC and SAC, interleaved, in this process (the library on ``sys.path``)."""
    import torch as th

    th.set_num_threads(1)
    sys.path.insert(0, str(HERE.parent))  # benchmarks/, where bench_throughput.py builds the models
    from bench_throughput import make_rosac, make_sac

    import robust_options

    models = {"ROSAC": make_rosac(env_id, warmup), "SAC": make_sac(env_id, warmup)}
    for model in models.values():
        model.learn(warmup + 50)
    rates: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(repeats):
        for name, model in models.items():
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            rates[name].append(steps / (time.perf_counter() - start))
    return {"library": robust_options.__file__, "rates": rates}


def commit(checkout: Path) -> str:
    """``git rev-parse HEAD`` of ``checkout``, with ``+changes`` where its tree differs from it."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=checkout, capture_output=True, text=True, check=True)
        status = ["git", "status", "--porcelain", "--", "src"]
        dirty = subprocess.run(status, cwd=checkout, capture_output=True, text=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + (" +changes" if dirty.stdout.strip() else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--a", type=Path, help="the checkout to compare against (the baseline)")
    parser.add_argument("--b", type=Path, help="the checkout with the change")
    parser.add_argument("--env", choices=sorted(ENVS), default="rooms")
    parser.add_argument("--steps", type=int, default=300, help="env steps per repeat")
    parser.add_argument("--repeats", type=int, default=12)
    parser.add_argument("--warmup", type=int, default=400, help="env steps before the timing (learning_starts)")
    parser.add_argument("--cpu", type=int, default=None, help="pin both processes to this CPU (default: no pinning)")
    parser.add_argument("--name", default=None, help="stem of the results files (default: ab_<env>)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    env_id = ENVS[args.env]
    if args.worker:
        print(json.dumps(worker(env_id, args.steps, args.repeats, args.warmup)))
        return
    if args.a is None or args.b is None:
        parser.error("--a and --b are both required")
    checkouts = {"A": args.a.resolve(), "B": args.b.resolve()}
    for label, checkout in checkouts.items():
        if not (checkout / "src" / "robust_options").is_dir():
            parser.error(f"--{label.lower()}: {checkout} holds no src/robust_options")

    command = [sys.executable, str(Path(__file__).resolve()), "--worker", "--env", args.env]
    command += ["--steps", str(args.steps), "--repeats", str(args.repeats), "--warmup", str(args.warmup)]
    if args.cpu is not None:
        command = ["taskset", "-c", str(args.cpu), *command]
    processes = {
        label: subprocess.Popen(
            command, env={**os.environ, "PYTHONPATH": str(checkout / "src")}, stdout=subprocess.PIPE, text=True
        )
        for label, checkout in checkouts.items()
    }
    outputs = {}
    for label, process in processes.items():
        stdout, _ = process.communicate()
        if process.returncode != 0:
            sys.exit(f"the worker for {label} failed (exit {process.returncode})")
        outputs[label] = json.loads(stdout.strip().splitlines()[-1])

    medians = {
        label: {name: statistics.median(v) for name, v in out["rates"].items()} for label, out in outputs.items()
    }
    result: dict[str, Any] = {
        "benchmark": "ROSAC vs SB3 SAC training throughput, two checkouts at once on one CPU (env steps/s)",
        "command": "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "env": env_id,
        "checkouts": {label: {"path": str(c), "commit": commit(c)} for label, c in checkouts.items()},
        "median_steps_per_second": {label: {k: round(v, 1) for k, v in m.items()} for label, m in medians.items()},
        "rosac_vs_sac": {label: round(m["ROSAC"] / m["SAC"], 3) for label, m in medians.items()},
        "b_over_a": {name: round(medians["B"][name] / medians["A"][name], 3) for name in ("ROSAC", "SAC")},
        # The two processes need not get equal shares of the CPU; within each, SAC measures its share.
        "lever": round(medians["B"]["ROSAC"] / medians["B"]["SAC"] / (medians["A"]["ROSAC"] / medians["A"]["SAC"]), 3),
        "samples": {label: out["rates"] for label, out in outputs.items()},
    }
    rows = [
        f"| {label} (`{result['checkouts'][label]['commit']}`) | {m['ROSAC']:.1f} | {m['SAC']:.1f} "
        f"| {result['rosac_vs_sac'][label]:.2f}x |"
        for label, m in medians.items()
    ]
    markdown = "\n".join(
        [
            "# ROSAC throughput, two checkouts side by side",
            "",
            f"`{result['command']}`: {env_id}, both checkouts training at once"
            + (f" on CPU {args.cpu}" if args.cpu is not None else "")
            + f", {args.repeats} interleaved repeats of {args.steps} env steps each, medians, one torch thread.",
            "",
            "| checkout | ROSAC steps/s | SAC steps/s | ROSAC vs SAC |",
            "|---|---|---|---|",
            *rows,
            "",
            f"B / A: ROSAC {result['b_over_a']['ROSAC']:.3f}, "
            f"SAC (the control, the same code in both) {result['b_over_a']['SAC']:.3f}. The lever, B's ROSAC vs SAC "
            f"over A's (each process's SAC measures the share of the CPU it got): **{result['lever']:.3f}**.",
        ]
    )
    from robust_options._io import write_report

    paths = write_report(RESULTS / (args.name or f"ab_{args.env}"), result, markdown)
    print(markdown)
    print("wrote", *paths)


if __name__ == "__main__":
    main()
