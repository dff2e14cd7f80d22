"""Learn F1/10th: ROSAC on RobustF110-v0 until it is robust, with checkpoints and resume.

For each seed, one run folder (``--runs``, default ``runs/f110_rosac/s<seed>``) trained by
:func:`robust_options.runs.train_run` (what ``robust-options train`` runs): evaluations every
``--eval-every`` env steps against the random and the MCTS adversary (``--mcts-simulations``,
1,000 as in the paper) on tasks of ``--length`` segments (25), checkpoints at every evaluation.
A run stops at ``--steps`` (1M, the paper's budget) or once its success against MCTS reaches
``--target`` (0.8) at two evaluations in a row. Calling the script again resumes every
interrupted run from its latest checkpoint (model, replay buffer, RNG states; exact on CPU) and
skips finished ones, so an interrupted session loses at most ``--eval-every`` steps.

Then it writes ``benchmarks/results/f110_learning/f110_rosac.{json,md}`` (per seed: each evaluation with its
wall-clock time, the steps and time to the target) and ``f110_rosac.png`` (the paper's three
panels, mean +- std over seeds).

    python benchmarks/bench_f110_learning.py                       # the real run (hours on 2 cores)
    python benchmarks/bench_f110_learning.py --seeds 0 --steps 3000 --eval-every 1000 \\
        --length 3 --episodes 4 --mcts-simulations 20 --runs /tmp/f110_tiny --results /tmp/f110_tiny
    python benchmarks/bench_f110_learning.py --report-only         # rewrite the results from the folders

``--set KEY=VALUE`` passes ROSAC hyperparameters (e.g. ``--set update_schedule=per_subtask``).
"""

from __future__ import annotations

import argparse
import ast
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

import robust_options
from robust_options._io import write_report
from robust_options.algos.common.device import default_threads
from robust_options.eval.plots import load_eval_csv, plot_learning_curves
from robust_options.runs import RunConfig, latest_checkpoint, run_status, train_run

ROOT = Path(__file__).resolve().parent


class StopWhenRobust(BaseCallback):
    """Stop training once ``mcts_success_rate >= target`` at ``times`` evaluations in a row (read from eval.csv)."""

    def __init__(self, csv_path: Path, target: float, times: int = 2) -> None:
        super().__init__()
        self.csv_path, self.target, self.times = csv_path, target, times
        self._seen: float | None = None

    def reached(self) -> bool:
        """Whether the CSV's last ``times`` rows meet the target."""
        if not self.csv_path.exists():
            return False
        rates = list(load_eval_csv(self.csv_path).get("mcts_success_rate", []))
        return len(rates) >= self.times and all(rate >= self.target for rate in rates[-self.times :])

    def _on_step(self) -> bool:
        try:
            mtime = self.csv_path.stat().st_mtime
        except FileNotFoundError:
            return True
        if mtime == self._seen:  # nothing new since the last look
            return True
        self._seen = mtime
        return not self.reached()


def parse_set(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs, values read as Python literals where they parse, else strings."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def train_seed(seed: int, args: argparse.Namespace) -> str:
    """Train (or resume, or skip) one seed's run; return what was done."""
    out = Path(args.runs) / f"s{seed}"
    config = RunConfig(
        env="f110",
        algo="rosac",
        steps=args.steps,
        seed=seed,
        hyperparameters=parse_set(args.set),
        eval_freq=args.eval_every,
        eval_episodes=args.episodes,
        eval_length=args.length,
        eval_adversaries=["random", "mcts"],
        mcts_simulations=args.mcts_simulations,
        mcts_parallel=args.mcts_parallel,
        checkpoint_freq=args.eval_every,
        threads=args.threads or default_threads(),
        progress=False,
        out=out,
        command=[Path(sys.argv[0]).name, *sys.argv[1:]],
    )
    status = run_status(out)
    stopper = StopWhenRobust(out / "eval.csv", args.target)
    if status == "finished" or (status != "absent" and stopper.reached()):
        return f"seed {seed}: {status}, skipped"
    if status == "running":
        raise SystemExit(f"{out}: another process is training this run")
    resume = status == "interrupted" and latest_checkpoint(out) is not None
    if status == "interrupted" and not resume:
        print(f"seed {seed}: the interrupted run in {out} saved no checkpoint; starting it again", flush=True)
    train_run(config, resume=resume, overwrite=status == "interrupted" and not resume, callbacks=[stopper])
    return f"seed {seed}: trained ({'resumed' if resume else 'new'})"


def _value(value: Any) -> Any:
    """A CSV cell as a JSON value: numbers as float, text (the worst task) as it is."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def report(args: argparse.Namespace) -> dict[str, Any]:
    """Write f110_rosac.{json,md,png} from the run folders."""
    results = Path(args.results)
    runs: dict[int, dict[str, Any]] = {}
    for seed in args.seeds:
        out = Path(args.runs) / f"s{seed}"
        if not (out / "eval.csv").exists():
            continue
        table = load_eval_csv(out / "eval.csv")
        rows = [{key: _value(values[i]) for key, values in table.items()} for i in range(len(table["timesteps"]))]
        # eval.csv's wall_time_s counts from the start of each session: make it cumulative over
        # resumes (a session's time after its last evaluation is not counted).
        offset, previous = 0.0, 0.0
        for row in rows:
            if row["wall_time_s"] + offset < previous:
                offset = previous
            row["wall_time_s"] += offset
            previous = row["wall_time_s"]
        reached = None
        for i in range(1, len(rows)):
            if rows[i]["mcts_success_rate"] >= args.target and rows[i - 1]["mcts_success_rate"] >= args.target:
                reached = {"steps": int(rows[i]["timesteps"]), "wall_time_h": round(rows[i]["wall_time_s"] / 3600, 2)}
                break
        run_json = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
        runs[seed] = {
            "status": run_status(out),
            "evaluations": rows,
            "target_reached": reached,
            "hyperparameters": run_json.get("hyperparameters"),
            # The training command (the report may come from a --report-only call).
            "command": " ".join(["python", *run_json["command"]]) if run_json.get("command") else None,
            "resumed": run_json.get("resumed", []),
        }
    result = {
        "benchmark": f"ROSAC on RobustF110-v0: success vs random and MCTS ({args.mcts_simulations} simulations), "
        f"tasks of {args.length} segments, every {args.eval_every:,} steps, until {args.steps:,} steps or "
        f"MCTS success >= {args.target} twice in a row",
        "command": "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "episodes_per_evaluation": args.episodes,
        "runs": runs,
        "robust_options": robust_options.__version__,
    }
    lines = [
        "# ROSAC learning F1/10th (RobustF110-v0)",
        "",
        f"`{result['command']}`. {result['benchmark']}; {args.episodes} episodes per adversary per evaluation. "
        "Wall-clock is training plus evaluation time, on the machine that ran it.",
        "",
        "| seed | steps | wall-clock (h) | success vs random | success vs MCTS | subtasks vs MCTS |",
        "|---|---|---|---|---|---|",
    ]
    for seed, run in runs.items():
        for row in run["evaluations"]:
            lines.append(
                f"| {seed} | {int(row['timesteps']):,} | {row['wall_time_s'] / 3600:.2f} | "
                f"{row['random_success_rate']:.2f} | {row['mcts_success_rate']:.2f} | "
                f"{row['mcts_mean_subtasks_completed']:.1f} |"
            )
    lines.append("")
    for seed, run in runs.items():
        if run["command"]:
            resumed = f", resumed {len(run['resumed'])} time(s)" if run["resumed"] else ""
            lines.append(f"- seed {seed} trained by `{run['command']}`{resumed}.")
    for seed, run in runs.items():
        reached = run["target_reached"]
        text = f"at {reached['steps']:,} steps, {reached['wall_time_h']} h" if reached else "not reached"
        lines.append(f"- seed {seed} ({run['status']}): target {text}.")
    times = [r["target_reached"]["wall_time_h"] for r in runs.values() if r["target_reached"]]
    if times:
        lines.append(f"- median time to the target over seeds that reached it: {statistics.median(times):.2f} h")
    results.mkdir(parents=True, exist_ok=True)
    if runs:
        plot_learning_curves(
            {"ROSAC": [Path(args.runs) / f"s{seed}" / "eval.csv" for seed in runs]},
            results / "f110_rosac.png",
            title=f"ROSAC on RobustF110-v0 (tasks of {args.length}, seeds {sorted(runs)})",
        )
    write_report(results / "f110_rosac", result, "\n".join(lines))
    print("\n".join(lines))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--eval-every", type=int, default=50_000)
    parser.add_argument("--length", type=int, default=25, help="segments per evaluation task")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per adversary per evaluation")
    parser.add_argument("--mcts-simulations", type=int, default=1000)
    parser.add_argument("--mcts-parallel", type=int, default=1)
    parser.add_argument("--target", type=float, default=0.8, help="success vs MCTS to stop at (twice in a row)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: every core)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="ROSAC hyperparameters")
    parser.add_argument("--runs", default="runs/f110_rosac", help="folder of the run folders")
    parser.add_argument(
        "--results", default=str(ROOT / "results" / "f110_learning"), help="where f110_rosac.{json,md,png} go"
    )
    parser.add_argument("--report-only", action="store_true", help="only rewrite the results from the run folders")
    args = parser.parse_args()
    if not args.report_only:
        try:
            for seed in args.seeds:
                print(train_seed(seed, args), flush=True)
        except KeyboardInterrupt:  # train_run saved the run and said how to continue
            print("interrupted: run this command again to resume", flush=True)
            raise SystemExit(130) from None
    report(args)


if __name__ == "__main__":
    main()
