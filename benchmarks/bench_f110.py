"""Throughput of RobustF110-v0: env steps per second (raw and through ``gym.make``) and LiDAR scans per second.

A single env on one CPU core drives with uniformly random actions (drawn up front from a seeded
generator, so the figures time the env and not the action sampling); resets after crashes and time
limits are part of the timed loop. Random steering crashes within a few metres, so a second workload
replays (open loop, same seeds) the actions a LiDAR gap-following controller took on 14-segment
tracks: a segment is completed every ~27 steps, as in trained driving. Every figure is the median of
``--repeats`` runs. A step that completes a segment scans six times (the completion observation and
one scan per candidate next segment); the per-step timings show that cost separately.

Usage::

    python benchmarks/bench_f110.py            # full run, writes benchmarks/results/f110/f110.{json,md}
    python benchmarks/bench_f110.py --quick    # smoke run, writes benchmarks/results/f110/f110_quick.{json,md}
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import robust_options
from robust_options.envs.f110 import F110_SUBTASKS, SEGMENTS, F110Env
from robust_options.envs.f110.lidar import LIDAR_RANGE, beam_angles, scan_into

TARGETS = {"raw_steps_per_s": 20_000.0, "gym_make_steps_per_s": 10_000.0}


def _drive(env: gym.Env, actions: np.ndarray, seed: int) -> dict[str, float]:
    """Step ``env`` through ``actions``; return steps/s and the episode mix."""
    env.reset(seed=seed)
    episodes = completions = crashes = 0
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, info = env.step(action)
        completions += info["subtask_completed"]
        crashes += info["crashed"]
        if terminated or truncated:
            env.reset()
            episodes += 1
    elapsed = time.perf_counter() - start
    return {
        "steps_per_s": len(actions) / elapsed,
        "episodes": episodes,
        "completions": completions,
        "crashes": crashes,
    }


TRACK = (
    "straight", "right", "left", "sharp_right", "sharp_left", "sharp_right", "right",
    "straight", "sharp_left", "left", "sharp_left", "right", "sharp_right", "left",
)  # fmt: skip


def _follow_the_gap(ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Steer towards the widest gap and away from the nearer side wall (a hand-written LiDAR controller)."""
    smoothed = np.convolve(ranges.astype(np.float64), np.ones(31) / 31, mode="same")
    n = len(ranges)
    right, left = float(ranges[int(n * 25 / 230)]), float(ranges[int(n * 205 / 230)])
    return np.array([np.clip(2.0 * angles[np.argmax(smoothed)] + 0.5 * (left - right), -1.0, 1.0)], dtype=np.float32)


def _record_driving(num_beams: int, episodes: int, seed: int) -> list[tuple[int, np.ndarray]]:
    """The controller's actions on ``episodes`` track episodes, to be replayed open loop."""
    env = F110Env(num_beams=num_beams, max_episode_steps=None)
    recorded = []
    for episode in range(episodes):
        observation, _ = env.reset(seed=seed + episode, options={"task": TRACK})
        actions = []
        while True:
            actions.append(_follow_the_gap(observation["observation"], env.beam_angles))
            observation, _, terminated, truncated, _ = env.step(actions[-1])
            if terminated or truncated:
                break
        recorded.append((seed + episode, np.array(actions)))
    return recorded


def _replay(env: gym.Env, recorded: list[tuple[int, np.ndarray]]) -> dict[str, float]:
    """Replay recorded episodes (same seeds, so the same trajectories); return steps/s and the mix."""
    steps = completions = crashes = 0
    start = time.perf_counter()
    for seed, actions in recorded:
        env.reset(seed=seed, options={"task": TRACK})
        for action in actions:
            info = env.step(action)[4]
            completions += info["subtask_completed"]
            crashes += info["crashed"]
        steps += len(actions)
    elapsed = time.perf_counter() - start
    return {"steps_per_s": steps / elapsed, "episodes": len(recorded), "completions": completions, "crashes": crashes}


def _step_costs(num_beams: int, recorded: list[tuple[int, np.ndarray]]) -> dict[str, float]:
    """Median microseconds of an ordinary step and of a completing step (timed one by one, track driving)."""
    env = F110Env(num_beams=num_beams, max_episode_steps=None)
    ordinary, completing = [], []
    clock = time.perf_counter
    for seed, actions in recorded:
        env.reset(seed=seed, options={"task": TRACK})
        for action in actions:
            start = clock()
            _, _, _, _, info = env.step(action)
            elapsed = clock() - start
            (completing if info["subtask_completed"] else ordinary).append(elapsed)
    return {
        "ordinary_step_us": 1e6 * statistics.median(ordinary),
        "completing_step_us": 1e6 * statistics.median(completing) if completing else math.nan,
        "completing_steps_timed": len(completing),
    }


def _lidar(num_beams: int, scans: int, seed: int) -> dict[str, float]:
    """Scans per second of the compiled kernel at random on-track poses, per segment."""
    angles = beam_angles(num_beams)
    cos_angles, sin_angles = np.cos(angles), np.sin(angles)
    out = np.empty(num_beams, dtype=np.float32)
    rng = np.random.default_rng(seed)
    result = {}
    for segment in SEGMENTS:
        walls = np.ascontiguousarray(segment.wall_segments)
        poses = []
        while len(poses) < 256:
            x, y = rng.uniform(-1.5, 1.5), rng.uniform(-6.0, 0.7)
            if segment.contains_interior(x, y):
                poses.append((x, y, rng.uniform(-math.pi, math.pi)))
        start = time.perf_counter()
        for i in range(scans):
            x, y, heading = poses[i % len(poses)]
            scan_into(x, y, heading, cos_angles, sin_angles, walls, LIDAR_RANGE, out)
        result[segment.name] = scans / (time.perf_counter() - start)
    return result


def _median_run(runs: list[dict[str, float]]) -> dict:
    rates = [r["steps_per_s"] for r in runs]
    return {"median": statistics.median(rates), "runs": rates, "mix": runs[0]}


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark, print its figures and write the JSON and Markdown results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a fast smoke run (fewer steps and repeats)")
    parser.add_argument("--steps", type=int, default=100_000, help="env steps per run")
    parser.add_argument("--repeats", type=int, default=5, help="runs per figure (the median is reported)")
    parser.add_argument("--num-beams", type=int, default=1081, help="LiDAR beams")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--core", type=int, default=None, help="CPU core to pin to (default: the lowest allowed)")
    parser.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU core")
    parser.add_argument("--output-dir", type=Path, default=Path(__file__).resolve().parent / "results" / "f110")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.repeats = 5_000, 2
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be positive")

    core = None
    if not args.no_pin and hasattr(os, "sched_setaffinity"):
        allowed = os.sched_getaffinity(0)
        core = min(allowed) if args.core is None else args.core
        if core not in allowed:
            parser.error(f"--core {core} is not among the allowed cores {sorted(allowed)}")
        os.sched_setaffinity(0, {core})

    rng = np.random.default_rng(args.seed)
    actions = rng.uniform(-1.0, 1.0, size=(args.steps, 1)).astype(np.float32)

    # Warm up: compile (or load the cached) kernels outside the timed runs.
    _drive(F110Env(num_beams=args.num_beams), actions[:200], args.seed)
    raw = [_drive(F110Env(num_beams=args.num_beams), actions, args.seed + r) for r in range(args.repeats)]
    made = [
        _drive(gym.make("RobustF110-v0", num_beams=args.num_beams), actions, args.seed + r) for r in range(args.repeats)
    ]
    recorded = _record_driving(args.num_beams, max(1, args.steps // 500), args.seed)
    driving_raw = [
        _replay(F110Env(num_beams=args.num_beams, max_episode_steps=None), recorded) for _ in range(args.repeats)
    ]
    driving_made = [
        _replay(gym.make("RobustF110-v0", num_beams=args.num_beams, max_episode_steps=None), recorded)
        for _ in range(args.repeats)
    ]
    costs = _step_costs(args.num_beams, recorded)
    lidar_runs = [_lidar(args.num_beams, max(args.steps // 5, 1000), args.seed + r) for r in range(args.repeats)]
    lidar = {name: statistics.median(run[name] for run in lidar_runs) for name in F110_SUBTASKS}

    results = {
        "benchmark": "RobustF110-v0 env steps per second",
        "command": "python benchmarks/bench_f110.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "robust_options_version": robust_options.__version__,
        "machine": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "pinned_core": core,
        },
        "settings": {"num_beams": args.num_beams, "steps": args.steps, "repeats": args.repeats, "seed": args.seed},
        "raw_steps_per_s": _median_run(raw),
        "gym_make_steps_per_s": _median_run(made),
        "driving_raw_steps_per_s": _median_run(driving_raw),
        "driving_gym_make_steps_per_s": _median_run(driving_made),
        "step_cost": costs,
        "lidar_scans_per_s": lidar,
        "targets": TARGETS,
    }
    results["meets_targets"] = all(results[key]["median"] >= target for key, target in TARGETS.items())
    # A smoke run must not overwrite the recorded full results.
    _report(results, args.output_dir, "f110_quick" if args.quick else "f110")
    return results


def _report(results: dict, output_dir: Path, stem: str) -> None:
    raw, made = results["raw_steps_per_s"], results["gym_make_steps_per_s"]
    drive, drive_made = results["driving_raw_steps_per_s"], results["driving_gym_make_steps_per_s"]
    mix = raw["mix"]
    settings = results["settings"]
    lines = [
        "# RobustF110-v0 throughput",
        "",
        f"Command: `{results['command']}`.",
        "",
        f"Single env, {settings['num_beams']} beams, uniformly random steering, {settings['steps']:,} steps per run, "
        f"median of {settings['repeats']} runs (resets included), one CPU core "
        f"(pinned: {results['machine']['pinned_core']}).",
        "",
        "| measure | median | target | runs |",
        "|---|---:|---:|---|",
        f"| raw env steps/s | {raw['median']:,.0f} | {TARGETS['raw_steps_per_s']:,.0f} | "
        + ", ".join(f"{r:,.0f}" for r in raw["runs"])
        + " |",
        f"| `gym.make` steps/s | {made['median']:,.0f} | {TARGETS['gym_make_steps_per_s']:,.0f} | "
        + ", ".join(f"{r:,.0f}" for r in made["runs"])
        + " |",
        f"| raw env steps/s, track driving | {drive['median']:,.0f} | | "
        + ", ".join(f"{r:,.0f}" for r in drive["runs"])
        + " |",
        f"| `gym.make` steps/s, track driving | {drive_made['median']:,.0f} | | "
        + ", ".join(f"{r:,.0f}" for r in drive_made["runs"])
        + " |",
        "",
        f"Random steering, one run: {mix['episodes']:,} episodes, {mix['crashes']:,} crashes, "
        f"{mix['completions']:,} completed segments. Track driving (replayed gap-following controller, "
        f"{len(TRACK)}-segment tracks): {drive['mix']['episodes']:,} episodes, "
        f"{drive['mix']['completions']:,} completed segments, {drive['mix']['crashes']:,} crashes.",
        "",
        f"Per step (median): ordinary {results['step_cost']['ordinary_step_us']:.1f} us, completing "
        f"{results['step_cost']['completing_step_us']:.1f} us (six scans; "
        f"{results['step_cost']['completing_steps_timed']} timed).",
        "",
        "| segment | LiDAR scans/s | us per scan |",
        "|---|---:|---:|",
    ]
    lines += [f"| {name} | {rate:,.0f} | {1e6 / rate:.2f} |" for name, rate in results["lidar_scans_per_s"].items()]
    lines += ["", f"Targets met: {'yes' if results['meets_targets'] else 'no'}.", ""]
    text = "\n".join(lines)
    print(text)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / f"{stem}.json").write_text(json.dumps(results, indent=2) + "\n")
    (output_dir / f"{stem}.md").write_text(text)


if __name__ == "__main__":
    main()
