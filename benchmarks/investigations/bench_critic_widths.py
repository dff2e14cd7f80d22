"""The critics' first layer: split into observation and action parts, or one product over ``[s, a]``?

``MultiTaskCritic`` splits its first layer (``s W_s + a W_a + b``) so that wide observations
(F1/10th's 1,081 ranges) are neither copied per critic nor back-propagated through in the actor's
loss; up to ``MultiTaskCritic.narrow_features`` features it multiplies ``[s, a]``,
copied per critic, in one product instead. This script times both forms on the three passes of
a ROSAC update, for observation widths from Rooms' 2 to F1/10th's 1,081 (stacked layout: K
subtasks of ``--batch`` rows, two critics, ``--hidden`` units), interleaved, one torch thread:

* ``critic loss``: forward, and backward into the critics' weights;
* ``actor loss``: the weights frozen, backward into the actions only;
* ``target``: forward without gradients.

    python benchmarks/investigations/bench_critic_widths.py
    python benchmarks/investigations/bench_critic_widths.py --widths 2 64 1081 --repeats 9

The machine may be shared: read the ratios, each measured in one run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th

import robust_options
from robust_options._io import write_report
from robust_options.algos.rosac.policies import MultiTaskCritic

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # benchmarks/, for _machine
from _machine import machine  # noqa: E402

RESULTS = HERE / "results" / "critic_widths"
FORMS = {"split": 0, "one product": 10**9}  # the narrow_features that forces each form
PASSES = ("critic loss", "actor loss", "target")


def passes(critic: MultiTaskCritic, features: th.Tensor, actions: th.Tensor) -> dict[str, Callable[[], None]]:
    """The update's three passes through ``critic`` as functions of no arguments."""
    weights = list(critic.parameters())
    wanted = actions.detach().requires_grad_(True)

    def critic_loss() -> None:
        for weight in weights:
            weight.grad = None
        critic(features, actions).sum().backward()

    def actor_loss() -> None:
        for weight in weights:
            weight.requires_grad_(False)
        try:
            wanted.grad = None
            critic(features, wanted).sum().backward()
        finally:
            for weight in weights:
                weight.requires_grad_(True)

    def target() -> None:
        with th.no_grad():
            critic(features, actions)

    return {"critic loss": critic_loss, "actor loss": actor_loss, "target": target}


def timed(critic: MultiTaskCritic, function: Callable[[], None], form: str, calls: int) -> float:
    """Microseconds per call of ``function`` with ``critic`` in ``form``."""
    critic.narrow_features = FORMS[form]
    start = time.perf_counter()
    for _ in range(calls):
        function()
    return (time.perf_counter() - start) / calls * 1e6


def width_run(width: int, subtasks: int, batch: int, hidden: int, calls: int, repeats: int) -> dict[str, Any]:
    """Median microseconds of each pass in each form at one observation width."""
    th.manual_seed(0)
    critic = MultiTaskCritic(subtasks, width, 2, [hidden, hidden], th.nn.ReLU, n_critics=2)
    features, actions = th.rand(subtasks, batch, width), th.rand(subtasks, batch, 2) * 2 - 1
    functions = passes(critic, features, actions)
    samples: dict[str, dict[str, list[float]]] = {p: {form: [] for form in FORMS} for p in PASSES}
    for function in functions.values():  # warm-up
        for form in FORMS:
            timed(critic, function, form, 10)
    for _ in range(repeats):
        for name, function in functions.items():
            for form in FORMS:
                samples[name][form].append(timed(critic, function, form, calls))
    medians = {p: {form: statistics.median(v) for form, v in samples[p].items()} for p in PASSES}
    return {
        "median_us": {p: {form: round(v, 1) for form, v in medians[p].items()} for p in PASSES},
        "one_product_speedup": {p: round(medians[p]["split"] / medians[p]["one product"], 3) for p in PASSES},
        "all_passes_speedup": round(
            sum(medians[p]["split"] for p in PASSES) / sum(medians[p]["one product"] for p in PASSES), 3
        ),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--widths", type=int, nargs="+", default=[2, 8, 32, 64, 128, 256, 1081])
    parser.add_argument("--subtasks", type=int, default=3, help="K (Rooms: 3)")
    parser.add_argument("--batch", type=int, default=100, help="rows per subtask (Rooms: 100)")
    parser.add_argument("--hidden", type=int, default=64, help="hidden units (Rooms: 64)")
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--name", default="narrow_critics", help="stem of the results files")
    args = parser.parse_args()
    th.set_num_threads(1)
    command = "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
    default = MultiTaskCritic.narrow_features
    runs = {}
    for width in args.widths:
        runs[str(width)] = width_run(width, args.subtasks, args.batch, args.hidden, args.calls, args.repeats)
        print(width, runs[str(width)]["one_product_speedup"], flush=True)
    result = {
        "benchmark": "critics' first layer: split vs one product over [s, a], microseconds per pass",
        "command": command,
        "shapes": {"subtasks": args.subtasks, "batch": args.batch, "hidden": args.hidden, "critics": 2, "actions": 2},
        "narrow_features": default,
        "machine": machine(),
        "torch": th.__version__,
        "robust_options": robust_options.__version__,
        "widths": runs,
    }
    lines = [
        "# The critics' first layer: split, or one product over [s, a]",
        "",
        f"`{command}`: K = {args.subtasks} subtasks of {args.batch} rows, two critics of [{args.hidden}, "
        f"{args.hidden}], 2 actions; {args.repeats} interleaved repeats of {args.calls} calls, one torch thread, "
        f"medians (microseconds per pass). The library multiplies [s, a] at once up to "
        f"`MultiTaskCritic.narrow_features = {default}` features.",
        "",
        "| features | " + " | ".join(f"{p}: split / one product" for p in PASSES) + " | all three: speed-up |",
        "|---|" + "---|" * (len(PASSES) + 1),
    ]
    for width, run in runs.items():
        cells = [
            f"{run['median_us'][p]['split']:.0f} / {run['median_us'][p]['one product']:.0f} "
            f"({run['one_product_speedup'][p]:.2f}x)"
            for p in PASSES
        ]
        lines.append(f"| {width} | " + " | ".join(cells) + f" | {run['all_passes_speedup']:.2f}x |")
    paths = write_report(RESULTS / args.name, result, "\n".join(lines))
    print("\n".join(lines))
    print("wrote", *paths)


if __name__ == "__main__":
    main()
