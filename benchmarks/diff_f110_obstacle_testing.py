"""RobustF110ObstacleTesting-v0 against the authors' code, step by step: geometry, starts, steps, crashes,
rewards, completions, observations and jumps.

The authors' ``hybrid_gym/envs/f110_obstacle_testing/`` (keyshor/rosac) is imported from a local
checkout (``--reference``, the folder holding ``hybrid_gym/``) with their gym, ``hybrid_gym.model``,
``hybrid_gym.hybrid_env`` and matplotlib imports stubbed (``_f110_reference.py``): nothing of it is
copied here. Its ``hybrid_env.py`` imports ``hybrid_gym.envs.f110_obstacle.mode`` and
``.transition``, which their repository does not have; the folder's own ``mode.py`` and
``transition.py`` are loaded under those names, and their ``make_f110_model()`` (its defaults: one
straight of 10 m, halls 1.5 m, 1081 rays) builds the modes and transitions compared.

Rules compared (a mismatch is *explained* where the note says why the two codes must differ there):

* ``geometry``: per mode, name, walls, the obstacle and its box, start and goal poses, start noise
  and speed, goal region, centre line and centre region, no unsafe region; their motor's throttle
  range and the reward's constants; the observation's size;
* ``start``: their ``reset`` (their mode's only one) with ``numpy.random.default_rng(seed)`` against
  ours with the same generator (nominal and NAIVE's), and the env's ``reset(seed=seed)``;
* from random states and actions, one step by both: ``crash``, ``end pose``, ``reward`` (their
  ``_reward_fn``: +5, -30 below 1.5 m/s, progress, the centre line), ``completion``,
  ``observation`` and ``jump`` (their ``F110ObstacleTrans.jump``, into each of the six), as
  ``_f110_reference.py`` describes, with its explanations, each checked by rerunning their code
  with one change. Their walls and scans are float64 already: the ``float32`` reruns change nothing.

    python benchmarks/diff_f110_obstacle_testing.py --reference /path/to/rosac --moves 20000
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.envs.f110 import TESTING_MODES, F110ObstacleTestingEnv
from robust_options.envs.f110 import obstacle_testing as ours_module

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _f110_reference import (  # noqa: E402
    EXPLANATIONS,
    STEP_RULES,
    Tally,
    compare_steps,
    in_float64,
    load_reference,
    report,
    their_state,
)

RESULTS = HERE / "results" / "suite" / "f110_obstacle_testing"
RULES = ("geometry", "start", *STEP_RULES)
# Loaded under the names their hybrid_env.py imports (hybrid_gym.envs.f110_obstacle does not exist).
MODE, TRANSITION, HYBRID_ENV = (
    "hybrid_gym.envs.f110_obstacle.mode",
    "hybrid_gym.envs.f110_obstacle.transition",
    "hybrid_gym.envs.f110_obstacle_testing.hybrid_env",
)
MODULES = {
    MODE: "f110_obstacle_testing/mode.py",
    TRANSITION: "f110_obstacle_testing/transition.py",
    HYBRID_ENV: "f110_obstacle_testing/hybrid_env.py",
}
THEIR_NAMES = (
    "f110_straight_10.0m", "f110_square_right", "f110_square_left", "f110_sharp_right", "f110_sharp_left",
    "f110_obstacle",
)  # fmt: skip


def reference_model(modules: dict[str, Any]) -> tuple[list[Any], list[Any]]:
    """Their modes and transitions as their ``make_f110_model()`` builds them, in our subtask order."""
    automaton = modules[HYBRID_ENV].make_f110_model()
    modes = list(automaton.modes.values())
    by_source = {t.source: t for t in automaton.transitions}
    return modes, [by_source[m.name] for m in modes]


def compare_geometry(modules: dict[str, Any]) -> list[tuple[str, bool]]:
    """``(what, equal)`` for every number of the modes' geometry and of the rules' constants."""
    mode_module = modules[MODE]
    env = F110ObstacleTestingEnv()
    theirs, _ = reference_model(modules)

    def planes(polyhedron: Any) -> set[tuple[float, ...]]:
        assert not polyhedron.A[:, 2:].any()  # no condition on speed or heading
        return {(*a[:2], b) for a, b in zip(polyhedron.A.astype(float).tolist(), polyhedron.b.tolist())}

    def same_planes(ours: np.ndarray, polyhedron: Any) -> bool:
        return {tuple(p) for p in ours.tolist()} == planes(polyhedron)

    checks: list[tuple[str, bool]] = [
        ("subtask names", [m.name for m in theirs] == list(THEIR_NAMES)),
        ("throttle range", mode_module.MAX_THROTTLE == ours_module.TESTING_MAX_THROTTLE),
        ("step reward", mode_module.STEP_REWARD_GAIN == ours_module.STEP_BONUS and mode_module.SPEED_GAIN == 0.0),
        (
            "slow-speed penalty",
            (mode_module.MINIMUM_ACCEPTABLE_SPEED, mode_module.LOW_SPEED_REWARD)
            == (ours_module.SLOW_SPEED, ours_module.SLOW_PENALTY),
        ),
        ("centre-line gain", mode_module.MIDDLE_GAIN == ours_module.CENTRE_GAIN),
        ("crash reward, progress gain", (mode_module.CRASH_REWARD, mode_module.PROGRESS_GAIN) == (-100, 10)),
    ]
    for ours, mode in zip(TESTING_MODES, theirs):
        lines = mode.static_lines
        segments = np.stack([lines.seg_x1, lines.seg_y1, lines.seg_x2, lines.seg_y2], axis=1)
        box = (mode.obstacle_x_low, mode.obstacle_x_high, mode.obstacle_y_low, mode.obstacle_y_high)
        centre = mode.center_reward_lines
        centre_line = (centre.seg_x1[0], centre.seg_y1[0], centre.seg_x2[0], centre.seg_y2[0])
        obstacle = [np.array(p, dtype=float) for p in mode.obstacle_polygons]
        size = len(mode._observation_fn(their_state(modules[MODE], mode, ours.sample_start(np.random.default_rng(0)))))
        checks += [
            (f"{ours.name} walls", bool(segments.dtype == np.float64 and np.array_equal(ours.wall_segments, segments))),
            (
                f"{ours.name} obstacle",
                len(obstacle) == len(ours.obstacle) and all(map(np.array_equal, obstacle, ours.obstacle)),
            ),
            (f"{ours.name} obstacle box", ours.obstacle_box == tuple(float(v) for v in box)),
            (f"{ours.name} start", ours.start == (mode.start_x, mode.start_y, mode.start_theta)),
            (
                f"{ours.name} start noise",
                ours.start_noise == (mode.start_x_noise, mode.start_y_noise, mode.start_theta_noise),
            ),
            (f"{ours.name} start speed", ours.start_speed == (mode.start_V, mode.start_V_noise)),
            (f"{ours.name} goal", ours.goal == (mode.goal_x, mode.goal_y, mode.goal_theta)),
            (f"{ours.name} goal region", same_planes(ours.goal_region, mode.goal_region)),
            (f"{ours.name} centre line", ours.centre_line == tuple(float(v) for v in centre_line)),
            (f"{ours.name} centre region", same_planes(ours.centre_region, mode.center_reward_region)),
            (
                f"{ours.name} nothing unsafe",
                ours.unsafe_regions == () and not hasattr(mode, "additional_unsafe_regions"),
            ),
            (f"{ours.name} observation size", size == env.observation_space["observation"].shape[0] == 1081),
        ]
    return checks


def compare_starts(modules: dict[str, Any], n: int) -> list[tuple[str, bool]]:
    """Start states drawn by both from equally seeded generators, and by the env's ``reset(seed=...)``."""
    theirs, _ = reference_model(modules)
    env = F110ObstacleTestingEnv(num_beams=3)
    checks: list[tuple[str, bool]] = []

    def vector(st: Any) -> np.ndarray:
        heading = (st.theta + math.pi) % (2.0 * math.pi) - math.pi
        return np.array([st.x, st.y, st.V, heading, st.obstacle_x, st.obstacle_y])

    for seed in range(n):
        k = seed % len(theirs)
        theirs[k].rng = np.random.default_rng(seed)
        drawn = vector(theirs[k].reset())
        ours = TESTING_MODES[k].sample_start(np.random.default_rng(seed))
        checks.append((f"reset seed {seed}", bool(np.allclose(drawn, ours[:6], rtol=0, atol=1e-12))))
        env.reset(seed=seed, options={"initial_subtask": k})
        assert env.state is not None
        checks.append((f"env.reset seed {seed}", bool(np.allclose(drawn, env.state[:6], rtol=0, atol=1e-12))))
        naive = TESTING_MODES[k].sample_naive_start(np.random.default_rng(seed))
        checks.append((f"reset (NAIVE) seed {seed}", bool(np.allclose(drawn, naive[:6], rtol=0, atol=1e-12))))
    return checks


def random_states(rng: np.random.Generator, n: int) -> list[tuple[int, np.ndarray]]:
    """``n`` valid ``(subtask, state)`` pairs: a quarter anywhere, the rest near the goal, the centre
    region's start, the walls' corners and the obstacle, or at the start, so that every rule is exercised."""
    env = F110ObstacleTestingEnv(num_beams=3)
    out: list[tuple[int, np.ndarray]] = []
    while len(out) < n:
        k = int(rng.integers(len(TESTING_MODES)))
        mode = TESTING_MODES[k]
        x_low, x_high, y_low, y_high = mode.obstacle_box
        obstacle = (rng.uniform(x_low, x_high), rng.uniform(y_low, y_high))
        heading = rng.uniform(-math.pi, math.pi)
        kind = rng.random()
        if kind < 0.25:  # anywhere in the hall's bounding box
            (bx_low, by_low), (bx_high, by_high) = mode.interior.min(axis=0), mode.interior.max(axis=0)
            x, y = rng.uniform(bx_low, bx_high), rng.uniform(by_low, by_high)
        elif kind < 0.5:  # just short of the goal, roughly towards it
            gx, gy, gh = mode.goal
            back, aside = rng.uniform(-0.1, 0.9), rng.uniform(-0.7, 0.7)
            x, y = gx - back * math.cos(gh) - aside * math.sin(gh), gy - back * math.sin(gh) + aside * math.cos(gh)
            heading = gh + rng.uniform(-0.8, 0.8)
        elif kind < 0.65:  # where the centre line starts to count
            x0, y0, x1, y1 = mode.centre_line
            f = rng.uniform(0.0, 0.4)
            x, y = x0 + f * (x1 - x0) + rng.uniform(-0.7, 0.7), y0 + f * (y1 - y0) + rng.uniform(-0.7, 0.7)
        elif kind < 0.8:  # near a wall's corner
            corners = np.concatenate([wall[1:-1] for wall in mode.walls if len(wall) > 2] or [mode.walls[0]])
            cx, cy = corners[int(rng.integers(len(corners)))]
            x, y = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5)
        elif kind < 0.9 and mode.obstacle:  # near the obstacle, pointing at it more or less
            x, y = obstacle[0] + rng.uniform(-1.2, 1.2), obstacle[1] + rng.uniform(-1.2, 1.2)
            heading = math.atan2(obstacle[1] - y, obstacle[0] - x) + rng.uniform(-1.0, 1.0)
        else:  # the start distribution
            out.append((k, mode.sample_start(rng)))
            continue
        state = (x, y, rng.uniform(0.0, 9.2), heading, *obstacle, rng.uniform(-math.pi, math.pi))
        try:
            env.reset(options={"initial_subtask": k, "initial_state": state})
        except ValueError:
            continue
        assert env.state is not None
        out.append((k, env.state.copy()))
    return out


def compare(reference: Path, moves: int, seed: int, starts: int = 300) -> dict[str, Any]:
    """Counts of agreements and mismatches per rule (see the module docstring)."""
    modules = load_reference(reference, MODULES)
    mode_module = modules[MODE]
    theirs, transitions = reference_model(modules)
    with in_float64(mode_module):  # their walls are float64 already; kept for the shared explanations
        theirs64, _ = reference_model(modules)
    tally = Tally(RULES)
    directions = {"ours crash, theirs not": 0, "theirs crash, ours not": 0}
    notes = [
        "their hybrid_env.py imports hybrid_gym.envs.f110_obstacle.mode and .transition, which their repository "
        "does not have: the folder's own mode.py and transition.py were loaded under those names"
    ]
    for what, same in compare_geometry(modules):
        tally("geometry", same, {"what": what})
    for what, same in compare_starts(modules, starts):
        tally("start", same, {"what": what})
    probe = their_state(mode_module, theirs[1], np.array([7.2, 0.1, 2.4, 0.1, 0.0, 0.0, 1.5]))
    try:
        transitions[1].jump(theirs[5].name, probe)
        notes.append("their jump (f110_obstacle_testing/transition.py's F110ObstacleTrans.jump) runs as committed")
    except TypeError as error:  # pragma: no cover - a later version of theirs
        notes.append(f"their jump as committed raises TypeError: {error}")
    st0 = their_state(mode_module, theirs[0], np.array([0.3, 2.0, 1.0, 1.6, 0.0, 0.0, 1.6]))
    shape = np.shape(theirs[0]._reward_fn(st0, np.zeros(2), st0))
    notes.append(f"their reward inside a centre region has numpy shape {shape} (a float outside)")

    rng = np.random.default_rng(seed)
    compare_steps(
        tally, directions, mode_module, F110ObstacleTestingEnv(), theirs, theirs64,
        jump=lambda source, target, st: transitions[source].jump(theirs[target].name, st),
        states=random_states(rng, moves), rng=rng, jump_seed=1_000_000 * seed,
    )  # fmt: skip
    return {
        "moves": moves,
        "seed": seed,
        "starts": starts,
        "counts": tally.counts,
        "explanations": tally.explanations,
        "crash_mismatch_directions": directions,
        "examples": tally.examples,
        "notes": notes,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference", type=Path, required=True, help="a checkout of keyshor/rosac")
    parser.add_argument("--moves", type=int, default=20_000)
    parser.add_argument("--starts", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "differential")
    args = parser.parse_args(argv)
    result = compare(args.reference, args.moves, args.seed, args.starts)
    command = "python benchmarks/diff_f110_obstacle_testing.py " + " ".join(sys.argv[1:] if argv is None else argv)
    result["command"] = command
    notes = [
        "Geometry: the modes' numbers and the rules' constants; start: seeded draws; the other rows count steps",
        "(jump: one per completion and target).",
        *EXPLANATIONS,
    ]
    text = report("RobustF110ObstacleTesting-v0 against keyshor/rosac's f110_obstacle_testing", result, notes)
    print(text)
    write_report(args.out, result, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
