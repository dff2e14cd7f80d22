"""RobustF110Blocked-v0 against the authors' code, step by step: geometry, starts, steps, crashes, rewards,
completions, observations and jumps.

The authors' ``hybrid_gym/envs/f110/obstacle_mode.py``, ``hybrid_gym/envs/f110_blocked/mode.py`` and
``hybrid_gym/envs/f110_blocked/transition.py`` (keyshor/rosac) are imported from a local checkout
(``--reference``, the folder holding ``hybrid_gym/``) with their gym, ``hybrid_gym.model`` and
matplotlib imports stubbed (``_f110_reference.py``): nothing of them is copied here. Their mode is
built as ``make_f110_blocked_model`` builds it (its defaults: wide 4, narrow 1.5, length 15, 1081 rays,
the throttle on, the heading observed, ``observe_previous_lidar=True``) with
``supplement_start_region=True`` as ``test/f110_blocked/cegrl.py`` sets it.

Rules compared (a mismatch is *explained* where the note says why the two codes must differ there):

* ``geometry``: walls, the (absent) obstacle and its box, start and goal poses, start noise and
  speed, goal and unsafe regions, NAIVE's start region, the transition poses, and the observation's
  size (their previous-LiDAR flags), against the attributes of their mode;
* ``start``: their ``end_to_end_reset`` and ``reset`` with ``numpy.random.default_rng(seed)`` against
  ours with the same generator, and the env's ``reset(seed=seed)`` against the former;
* from random states and actions, one step by both: ``crash``, ``end pose``, ``reward``,
  ``completion``, ``observation`` and ``jump`` (their ``F110BlockedTrans.jump``, which runs as
  committed), as ``_f110_reference.py`` describes, with its explanations (``float32``, ``sampling``,
  ``straight``), each checked by rerunning their code with one change.

    python benchmarks/diff_f110_blocked.py --reference /path/to/rosac --moves 20000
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
from robust_options.envs.f110 import BLOCKED_MODES, F110BlockedEnv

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

RESULTS = HERE / "results" / "suite" / "f110_blocked"
RULES = ("geometry", "start", *STEP_RULES)
MODULES = {
    "hybrid_gym.envs.f110.obstacle_mode": "f110/obstacle_mode.py",
    "hybrid_gym.envs.f110_blocked.mode": "f110_blocked/mode.py",
    "hybrid_gym.envs.f110_blocked.transition": "f110_blocked/transition.py",
}


def reference_modes(modules: dict[str, Any]) -> list[Any]:
    """Their one mode as ``make_f110_blocked_model`` builds it (its defaults; ``cegrl.py``'s start region)."""
    make = modules["hybrid_gym.envs.f110_blocked.mode"].make_blocked
    kwargs = dict(
        use_throttle=True, lidar_num_rays=1081, wide_width=4.0, narrow_width=1.5, length=15,
        observe_heading=True, supplement_start_region=True, observe_previous_lidar=True,
    )  # fmt: skip
    return [make(**kwargs)]


def compare_geometry(modules: dict[str, Any]) -> list[tuple[str, bool]]:
    """``(what, equal)`` for every number of the mode's geometry."""
    (mode,) = reference_modes(modules)
    with in_float64(modules["hybrid_gym.envs.f110.obstacle_mode"]):
        (mode64,) = reference_modes(modules)
    ours = BLOCKED_MODES[0]
    segments, segments64 = (
        np.stack([m.static_lines.seg_x1, m.static_lines.seg_y1, m.static_lines.seg_x2, m.static_lines.seg_y2], axis=1)
        for m in (mode, mode64)
    )

    def planes(polyhedron: Any) -> set[tuple[float, ...]]:
        assert not polyhedron.A[:, 2:].any()  # no condition on speed or heading
        return {(*a[:2], b) for a, b in zip(polyhedron.A.astype(float).tolist(), polyhedron.b.tolist())}

    box = (mode.obstacle_x_low, mode.obstacle_x_high, mode.obstacle_y_low, mode.obstacle_y_high)
    unsafe = {frozenset(tuple(p) for p in r.tolist()) for r in ours.unsafe_regions}
    # Their observation of a start state: the flags decide its size (1081 ranges and the turn).
    size = len(
        mode._observation_fn(
            their_state(
                modules["hybrid_gym.envs.f110.obstacle_mode"], mode, ours.sample_start(np.random.default_rng(0))
            )
        )
    )
    return [
        ("walls", bool(np.array_equal(ours.wall_segments.astype(np.float32), segments))),
        ("walls in float64", bool(np.array_equal(ours.wall_segments, segments64))),
        ("no obstacle", ours.obstacle == () and mode.obstacle_polygons == [] and mode.obstacle_paths == []),
        ("obstacle box", ours.obstacle_box == tuple(float(v) for v in box)),
        ("start", ours.start == (mode.start_x, mode.start_y, mode.start_theta)),
        ("start noise", ours.start_noise == (mode.start_x_noise, mode.start_y_noise, mode.start_theta_noise)),
        ("start speed", ours.start_speed == (mode.start_V, mode.start_V_noise)),
        ("goal", ours.goal == (mode.goal_x, mode.goal_y, mode.goal_theta)),
        ("goal region", {tuple(p) for p in ours.goal_region.tolist()} == planes(mode.goal_region)),
        ("unsafe regions", unsafe == {frozenset(planes(r)) for r in mode.additional_unsafe_regions}),
        ("NAIVE start region", ours.naive_start_region == mode.override_start_region),
        (
            "start transition pose",
            ours.start_transition == (mode.start_trans_x, mode.start_trans_y, mode.start_trans_theta),
        ),
        ("goal transition pose", ours.goal_transition == (mode.goal_trans_x, mode.goal_trans_y, mode.goal_trans_theta)),
        ("no previous LiDAR observed", not mode.observe_previous_lidar and not mode.observe_previous_lidar_avg),
        ("heading observed", bool(mode.observe_heading)),
        ("observation size", size == F110BlockedEnv().observation_space["observation"].shape[0] == 1082),
        ("throttle", bool(mode.use_throttle) and mode.num_lidar_rays == 1081),
    ]


def compare_starts(modules: dict[str, Any], n: int) -> list[tuple[str, bool]]:
    """Start states drawn by both from equally seeded generators, and by the env's ``reset(seed=...)``."""
    (mode,) = reference_modes(modules)
    ours = BLOCKED_MODES[0]
    env = F110BlockedEnv(num_beams=3)
    checks: list[tuple[str, bool]] = []

    def vector(st: Any) -> np.ndarray:
        heading = (st.theta + math.pi) % (2.0 * math.pi) - math.pi
        return np.array([st.x, st.y, st.V, heading, st.obstacle_x, st.obstacle_y])

    for seed in range(n):
        mode.rng = np.random.default_rng(seed)
        theirs = vector(mode.end_to_end_reset())
        drawn = ours.sample_start(np.random.default_rng(seed))
        checks.append((f"end_to_end_reset seed {seed}", bool(np.allclose(theirs, drawn[:6], rtol=0, atol=1e-12))))
        env.reset(seed=seed)
        assert env.state is not None
        checks.append((f"env.reset seed {seed}", bool(np.allclose(theirs, env.state[:6], rtol=0, atol=1e-12))))
        mode.rng = np.random.default_rng(seed)
        theirs = vector(mode.reset())
        drawn = ours.sample_naive_start(np.random.default_rng(seed))
        checks.append((f"reset (NAIVE) seed {seed}", bool(np.allclose(theirs, drawn[:6], rtol=0, atol=1e-12))))
    return checks


def random_states(rng: np.random.Generator, n: int) -> list[tuple[int, np.ndarray]]:
    """``n`` valid ``(0, state)`` pairs: a third anywhere, the rest near the blocks and the walls, at the
    goal and unsafe depths, at NAIVE's starts or at the start, so that every rule is exercised."""
    env = F110BlockedEnv(num_beams=3)
    mode = BLOCKED_MODES[0]
    out: list[tuple[int, np.ndarray]] = []
    while len(out) < n:
        obstacle = (rng.uniform(-1.0, 0.0), rng.uniform(-1.0, 0.0))
        heading = rng.uniform(-math.pi, math.pi)
        kind = rng.random()
        if kind < 0.33:  # anywhere in the hall's stretch that a subtask drives
            x, y = rng.uniform(-2.0, 2.0), rng.uniform(-8.0, 16.0)
        elif kind < 0.58:  # near a block's corners and faces, pointing up more or less
            x = rng.choice([0.5, -2.0, 2.0]) + rng.uniform(-0.5, 0.5)
            y = rng.choice([3.0, 4.5]) + rng.uniform(-0.6, 0.6)
            heading = math.pi / 2 + rng.uniform(-1.2, 1.2)
        elif kind < 0.78:  # at the goal depth (up) or the unsafe depth (down)
            if rng.random() < 0.6:
                x, y, heading = (
                    rng.uniform(-1.9, 1.9),
                    15.0 + rng.uniform(-0.6, 0.05),
                    math.pi / 2 + rng.uniform(-0.8, 0.8),
                )
            else:
                x, y, heading = (
                    rng.uniform(-1.9, 1.9),
                    -7.5 + rng.uniform(-0.05, 0.6),
                    -math.pi / 2 + rng.uniform(-0.8, 0.8),
                )
        elif kind < 0.9:  # NAIVE's starts
            out.append((0, mode.sample_naive_start(rng)))
            continue
        else:  # the start distribution
            out.append((0, mode.sample_start(rng)))
            continue
        state = (x, y, rng.uniform(0.0, 5.2), heading, *obstacle, rng.uniform(-math.pi, math.pi))
        try:
            env.reset(options={"initial_state": state})
        except ValueError:
            continue
        assert env.state is not None
        out.append((0, env.state.copy()))
    return out


def compare(reference: Path, moves: int, seed: int, starts: int = 300) -> dict[str, Any]:
    """Counts of agreements and mismatches per rule (see the module docstring)."""
    modules = load_reference(reference, MODULES)
    obstacle_mode = modules["hybrid_gym.envs.f110.obstacle_mode"]
    theirs = reference_modes(modules)
    with in_float64(obstacle_mode):  # their walls, built by the constructor, in float64 too
        theirs64 = reference_modes(modules)
    transition = modules["hybrid_gym.envs.f110_blocked.transition"].F110BlockedTrans(
        source=theirs[0].name, modes=theirs
    )
    tally = Tally(RULES)
    directions = {"ours crash, theirs not": 0, "theirs crash, ours not": 0}
    notes: list[str] = []
    for what, same in compare_geometry(modules):
        tally("geometry", same, {"what": what})
    for what, same in compare_starts(modules, starts):
        tally("start", same, {"what": what})
    # Their jump as committed: does it run? (It builds its State with every field.)
    probe = their_state(obstacle_mode, theirs[0], np.array([1.2, 15.3, 4.0, 1.6, -0.5, -0.5, 1.5]))
    try:
        transition.jump(theirs[0].name, probe)
        notes.append("their jump (F110BlockedTrans.jump) runs as committed")
    except TypeError as error:  # pragma: no cover - a later version of theirs
        notes.append(f"their jump as committed raises TypeError: {error}")

    rng = np.random.default_rng(seed)
    compare_steps(
        tally, directions, obstacle_mode, F110BlockedEnv(), theirs, theirs64,
        jump=lambda source, target, st: transition.jump(theirs[target].name, st),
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
    result["command"] = "python benchmarks/diff_f110_blocked.py " + " ".join(sys.argv[1:] if argv is None else argv)
    notes = [
        "Geometry: the mode's numbers and flags; start: seeded draws; the other rows count steps (jump: one per",
        "completion, into the one subtask).",
        *EXPLANATIONS,
    ]
    text = report("RobustF110Blocked-v0 against keyshor/rosac's f110_blocked", result, notes)
    print(text)
    write_report(args.out, result, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
