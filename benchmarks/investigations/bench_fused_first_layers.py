"""Would fusing the first layers that read the same input pay? Actor and critics on F1/10th's LiDAR.

In one ROSAC update the actor's first layer and the critics' observation part read the same
features twice: on ``s`` (the actor's actions and the critics' ``Q(s, a)``, both before any
optimiser step) and on ``s'`` (the target: the actor and the target critics). Fused, each input
would be multiplied once by the concatenated weights ``[W_actor | W_q1 | W_q2]``. This script times
the products on the update's shapes (``MultiTaskPolicy``'s stacked layout: ``K`` subtasks,
``batch`` rows each plus ``extra`` candidate rows, ``features`` inputs, ``hidden`` units, two
critics), interleaved, one torch thread:

* ``separate``: what the policy does, one batched product for the actor, one for the critics;
* ``fused, weights kept fused``: one product, with the weights already stored concatenated (a
  layout the optimisers and the bf16 casts would have to be rebuilt around);
* ``fused, weights concatenated``: one product after concatenating the weights, which every
  update changes, so the concatenation is paid once per update.

Each in float32 and, with ``--bf16``, bfloat16 (emulated where the CPU has no AVX512-BF16/AMX, as
the results say).

    python benchmarks/investigations/bench_fused_first_layers.py
    python benchmarks/investigations/bench_fused_first_layers.py --repeats 15 --bf16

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

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # benchmarks/, for _machine
from _machine import machine  # noqa: E402

RESULTS = HERE / "results" / "fused_first_layers"


def products(
    subtasks: int, rows: int, features: int, hidden: int, critics: int, dtype: th.dtype
) -> dict[str, Callable[[], th.Tensor]]:
    """The three ways of computing the first layers' products, as functions of no arguments."""
    generator = th.Generator().manual_seed(0)

    def tensor(*shape: int) -> th.Tensor:
        return th.randn(*shape, generator=generator).to(dtype)

    x = tensor(subtasks, rows, features)
    actor, actor_bias = tensor(subtasks, features, hidden), tensor(subtasks, 1, hidden)
    critic, critic_bias = tensor(subtasks, features, critics * hidden), tensor(subtasks, 1, critics * hidden)
    weight, bias = th.cat([actor, critic], dim=2), th.cat([actor_bias, critic_bias], dim=2)

    def separate() -> th.Tensor:
        th.baddbmm(actor_bias, x, actor)
        return th.baddbmm(critic_bias, x, critic)

    def kept_fused() -> th.Tensor:
        return th.baddbmm(bias, x, weight)

    def concatenated() -> th.Tensor:
        return th.baddbmm(th.cat([actor_bias, critic_bias], dim=2), x, th.cat([actor, critic], dim=2))

    return {"separate": separate, "fused, weights kept fused": kept_fused, "fused, weights concatenated": concatenated}


def timing(functions: dict[str, Callable[[], th.Tensor]], calls: int, repeats: int) -> dict[str, list[float]]:
    """Milliseconds per call of each function, ``repeats`` interleaved rounds of ``calls`` calls."""
    samples: dict[str, list[float]] = {name: [] for name in functions}
    for function in functions.values():  # warm-up: oneDNN picks and caches its kernels
        for _ in range(5):
            function()
    for _ in range(repeats):
        for name, function in functions.items():
            start = time.perf_counter()
            for _ in range(calls):
                function()
            samples[name].append((time.perf_counter() - start) / calls * 1e3)
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--subtasks", type=int, default=5, help="K (F1/10th: 5)")
    parser.add_argument("--batch", type=int, default=128, help="rows per subtask (the paper's 128)")
    parser.add_argument("--extra", type=int, default=4, help="candidate rows per subtask in the target")
    parser.add_argument("--features", type=int, default=1081, help="inputs (F1/10th's LiDAR ranges)")
    parser.add_argument("--hidden", type=int, default=128)
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--bf16", action="store_true", help="also in bfloat16")
    parser.add_argument("--name", default="fused_first_layers", help="stem of the results files")
    args = parser.parse_args()
    th.set_num_threads(1)
    command = "python " + " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])
    rows = args.batch + args.extra
    dtypes = {"fp32": th.float32, **({"bf16": th.bfloat16} if args.bf16 else {})}
    runs: dict[str, Any] = {}
    for label, dtype in dtypes.items():
        functions = products(args.subtasks, rows, args.features, args.hidden, 2, dtype)
        samples = timing(functions, args.calls, args.repeats)
        medians = {name: statistics.median(values) for name, values in samples.items()}
        per_repeat = {
            name: statistics.median(s / f for s, f in zip(samples["separate"], values))
            for name, values in samples.items()
        }
        runs[label] = {
            "median_ms": {name: round(value, 3) for name, value in medians.items()},
            "speedup_vs_separate": {name: round(medians["separate"] / value, 3) for name, value in medians.items()},
            "median_speedup_within_repeat": {name: round(value, 3) for name, value in per_repeat.items()},
            "samples_ms": {name: [round(x, 3) for x in values] for name, values in samples.items()},
        }
        print(label, runs[label]["median_ms"], flush=True)
    result = {
        "benchmark": "first layers of actor and critics on one input: separate vs fused products, ms",
        "command": command,
        "shapes": {
            "subtasks": args.subtasks,
            "rows_per_subtask": rows,
            "features": args.features,
            "hidden": args.hidden,
            "critics": 2,
        },
        "machine": machine(),
        "torch": th.__version__,
        "robust_options": robust_options.__version__,
        "precisions": runs,
    }
    lines = [
        "# Fusing the first layers that read the same input",
        "",
        f"`{command}`: `(K={args.subtasks}, {rows}, {args.features}) x (K, {args.features}, h)` products of the "
        f"actor (h = {args.hidden}) and the two critics (h = {2 * args.hidden}), {args.repeats} interleaved repeats "
        f"of {args.calls} calls, one torch thread; medians. bf16 on this CPU: "
        + ("native." if result["machine"]["fast_bf16"] else "emulated (no AVX512-BF16/AMX)."),
        "",
        "| precision | products | ms | speed-up vs separate (medians) | (median per repeat) |",
        "|---|---|---|---|---|",
    ]
    for label, run in runs.items():
        for name, value in run["median_ms"].items():
            lines.append(
                f"| {label} | {name} | {value:.2f} | {run['speedup_vs_separate'][name]:.2f}x "
                f"| {run['median_speedup_within_repeat'][name]:.2f}x |"
            )
    paths = write_report(RESULTS / args.name, result, "\n".join(lines))
    print("\n".join(lines))
    print("wrote", *paths)


if __name__ == "__main__":
    main()
