"""RobustF110Turn-v0 against the authors' code, step by step: geometry, starts, steps, crashes, rewards,
completions, observations and jumps.

The authors' ``hybrid_gym/envs/f110/obstacle_mode.py``, ``hybrid_gym/envs/f110_turn/mode.py`` and
``hybrid_gym/envs/f110/transition.py`` (keyshor/rosac; the last imports ``f110/mode.py``, loaded too)
are imported from a local checkout (``--reference``, the folder holding ``hybrid_gym/``) with their gym,
``hybrid_gym.model`` and matplotlib imports stubbed (``_f110_reference.py``): nothing of them is copied
here. Their modes are built as ``make_f110_model`` builds them (its defaults: one straight of 10 m,
halls 1.5 m, 1081 rays, no throttle, no goal guide), the transition as it does
(``F110ObstacleTrans(source, plain_modes={}, obstacle_modes=every mode)``).

Rules compared (a mismatch is *explained* where the note says why the two codes must differ there):

* ``geometry``: per mode, walls, the (absent) obstacle and its box, start and goal poses, start noise
  and speed, goal region, no unsafe region and no start region override, no transition override; the
  observation's size and the action's, against the attributes of their modes;
* ``start``: their ``end_to_end_reset`` and ``reset`` with ``numpy.random.default_rng(seed)`` against
  ours with the same generator, and the env's ``reset(seed=seed)`` against the former;
* from random states and actions, one step by both: ``crash``, ``end pose``, ``reward``,
  ``completion``, ``observation`` and ``jump`` (their ``F110ObstacleTrans.jump``, into each of the
  five), as ``_f110_reference.py`` describes, with its explanations (``float32``, ``sampling``,
  ``straight``), each checked by rerunning their code with one change.

    python benchmarks/diff_f110_turn.py --reference /path/to/rosac --moves 20000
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
from robust_options.envs.f110 import TURN_MODES, F110TurnEnv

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

RESULTS = HERE / "results" / "suite" / "f110_turn"
RULES = ("geometry", "start", *STEP_RULES)
MODULES = {
    "hybrid_gym.envs.f110.obstacle_mode": "f110/obstacle_mode.py",
    "hybrid_gym.envs.f110.mode": "f110/mode.py",
    "hybrid_gym.envs.f110.transition": "f110/transition.py",
    "hybrid_gym.envs.f110_turn.mode": "f110_turn/mode.py",
}
THEIR_NAMES = ("f110_straight", "f110_square_right", "f110_square_left", "f110_sharp_right", "f110_sharp_left")


def reference_modes(modules: dict[str, Any]) -> list[Any]:
    """Their five modes as ``make_f110_model`` builds them (its defaults), in our subtask order."""
    mode = modules["hybrid_gym.envs.f110_turn.mode"]
    kwargs = dict(use_throttle=False, num_lidar_rays=1081, width=1.5, goal_guide=False)
    return [
        mode.make_straight(length=10.0, **kwargs),
        mode.make_square_right(**kwargs),
        mode.make_square_left(**kwargs),
        mode.make_sharp_right(**kwargs),
        mode.make_sharp_left(**kwargs),
    ]


def compare_geometry(modules: dict[str, Any]) -> list[tuple[str, bool]]:
    """``(what, equal)`` for every number of the modes' geometry."""
    obstacle_mode = modules["hybrid_gym.envs.f110.obstacle_mode"]
    env = F110TurnEnv()
    checks: list[tuple[str, bool]] = []

    def planes(polyhedron: Any) -> set[tuple[float, ...]]:
        assert not polyhedron.A[:, 2:].any()  # no condition on speed or heading
        return {(*a[:2], b) for a, b in zip(polyhedron.A.astype(float).tolist(), polyhedron.b.tolist())}

    with in_float64(obstacle_mode):
        modes64 = reference_modes(modules)
    for ours, mode, mode64, name in zip(TURN_MODES, reference_modes(modules), modes64, THEIR_NAMES):
        segments, segments64 = (
            np.stack([m.static_lines.seg_x1, m.static_lines.seg_y1, m.static_lines.seg_x2, m.static_lines.seg_y2], 1)
            for m in (mode, mode64)
        )
        box = (mode.obstacle_x_low, mode.obstacle_x_high, mode.obstacle_y_low, mode.obstacle_y_high)
        start = ours.sample_start(np.random.default_rng(0))
        size = len(mode._observation_fn(their_state(obstacle_mode, mode, start)))
        checks += [
            (f"{ours.name} name", mode.name == name),
            (f"{ours.name} walls", bool(np.array_equal(ours.wall_segments.astype(np.float32), segments))),
            (f"{ours.name} walls in float64", bool(np.array_equal(ours.wall_segments, segments64))),
            (f"{ours.name} no obstacle", ours.obstacle == () and mode.obstacle_polygons == mode.obstacle_paths == []),
            (f"{ours.name} obstacle box", ours.obstacle_box == tuple(float(v) for v in box)),
            (f"{ours.name} start", ours.start == (mode.start_x, mode.start_y, mode.start_theta)),
            (
                f"{ours.name} start noise",
                ours.start_noise == (mode.start_x_noise, mode.start_y_noise, mode.start_theta_noise),
            ),
            (f"{ours.name} start speed", ours.start_speed == (mode.start_V, mode.start_V_noise)),
            (f"{ours.name} goal", ours.goal == (mode.goal_x, mode.goal_y, mode.goal_theta)),
            (f"{ours.name} goal region", {tuple(p) for p in ours.goal_region.tolist()} == planes(mode.goal_region)),
            (f"{ours.name} nothing unsafe", ours.unsafe_regions == () and mode.additional_unsafe_regions == []),
            (f"{ours.name} no start region", ours.naive_start_region is None and mode.override_start_region is None),
            (
                f"{ours.name} transition poses",
                ours.start_transition == (mode.start_trans_x, mode.start_trans_y, mode.start_trans_theta)
                and ours.goal_transition == (mode.goal_trans_x, mode.goal_trans_y, mode.goal_trans_theta),
            ),
            (f"{ours.name} observation size", size == env.observation_space["observation"].shape[0] == 1081),
            (f"{ours.name} steering only", not mode.use_throttle and env.action_space.shape == (1,)),
        ]
    return checks


def compare_starts(modules: dict[str, Any], n: int) -> list[tuple[str, bool]]:
    """Start states drawn by both from equally seeded generators, and by the env's ``reset(seed=...)``."""
    theirs = reference_modes(modules)
    env = F110TurnEnv(num_beams=3)
    checks: list[tuple[str, bool]] = []

    def vector(st: Any) -> np.ndarray:
        heading = (st.theta + math.pi) % (2.0 * math.pi) - math.pi
        return np.array([st.x, st.y, st.V, heading, st.obstacle_x, st.obstacle_y])

    for seed in range(n):
        k = seed % 5
        theirs[k].rng = np.random.default_rng(seed)
        drawn = vector(theirs[k].end_to_end_reset())
        ours = TURN_MODES[k].sample_start(np.random.default_rng(seed))
        checks.append((f"end_to_end_reset seed {seed}", bool(np.allclose(drawn, ours[:6], rtol=0, atol=1e-12))))
        env.reset(seed=seed, options={"initial_subtask": k})
        assert env.state is not None
        checks.append((f"env.reset seed {seed}", bool(np.allclose(drawn, env.state[:6], rtol=0, atol=1e-12))))
        theirs[k].rng = np.random.default_rng(seed)
        drawn = vector(theirs[k].reset())
        ours = TURN_MODES[k].sample_naive_start(np.random.default_rng(seed))
        checks.append((f"reset (NAIVE) seed {seed}", bool(np.allclose(drawn, ours[:6], rtol=0, atol=1e-12))))
    return checks


def random_states(rng: np.random.Generator, n: int) -> list[tuple[int, np.ndarray]]:
    """``n`` valid ``(subtask, state)`` pairs: a third anywhere, the rest near the goal regions and the walls'
    corners, or at the start, so that every rule is exercised."""
    env = F110TurnEnv(num_beams=3)
    out: list[tuple[int, np.ndarray]] = []
    while len(out) < n:
        k = int(rng.integers(5))
        mode = TURN_MODES[k]
        obstacle = (rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0))
        heading = rng.uniform(-math.pi, math.pi)
        kind = rng.random()
        if kind < 0.33:  # anywhere in the corridor's bounding box
            (x_low, y_low), (x_high, y_high) = mode.interior.min(axis=0), mode.interior.max(axis=0)
            x, y = rng.uniform(x_low, x_high), rng.uniform(y_low, y_high)
        elif kind < 0.63:  # just short of the goal (or past it), roughly towards it
            gx, gy, gh = mode.goal
            back, aside = rng.uniform(-0.1, 0.6), rng.uniform(-0.7, 0.7)
            x, y = gx - back * math.cos(gh) - aside * math.sin(gh), gy - back * math.sin(gh) + aside * math.cos(gh)
            heading = gh + rng.uniform(-0.8, 0.8)
        elif kind < 0.9:  # near a wall's corner
            corners = np.concatenate([wall[1:-1] for wall in mode.walls if len(wall) > 2] or [mode.walls[0]])
            cx, cy = corners[int(rng.integers(len(corners)))]
            x, y = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5)
        else:  # the start distribution
            out.append((k, mode.sample_start(rng)))
            continue
        state = (x, y, rng.uniform(0.0, 5.2), heading, *obstacle, rng.uniform(-math.pi, math.pi))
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
    obstacle_mode = modules["hybrid_gym.envs.f110.obstacle_mode"]
    theirs = reference_modes(modules)
    with in_float64(obstacle_mode):  # their walls, built by the constructor, in float64 too
        theirs64 = reference_modes(modules)
    by_name = {m.name: m for m in theirs}
    trans = modules["hybrid_gym.envs.f110.transition"].F110ObstacleTrans
    transitions = [trans(source=m.name, plain_modes={}, obstacle_modes=by_name) for m in theirs]
    tally = Tally(RULES)
    directions = {"ours crash, theirs not": 0, "theirs crash, ours not": 0}
    notes: list[str] = []
    for what, same in compare_geometry(modules):
        tally("geometry", same, {"what": what})
    for what, same in compare_starts(modules, starts):
        tally("start", same, {"what": what})
    probe = their_state(obstacle_mode, theirs[1], np.array([0.9, 0.1, 2.4, 0.1, 0.0, 0.0, 1.5]))
    try:
        transitions[1].jump(theirs[0].name, probe)
        notes.append("their jump (f110/transition.py's F110ObstacleTrans.jump) runs as committed")
    except TypeError as error:  # pragma: no cover - a later version of theirs
        notes.append(f"their jump as committed raises TypeError: {error}")

    rng = np.random.default_rng(seed)
    compare_steps(
        tally, directions, obstacle_mode, F110TurnEnv(), theirs, theirs64,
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
    result["command"] = "python benchmarks/diff_f110_turn.py " + " ".join(sys.argv[1:] if argv is None else argv)
    notes = [
        "Geometry: the modes' numbers and flags; start: seeded draws; the other rows count steps (jump: one per",
        "completion and target).",
        *EXPLANATIONS,
    ]
    text = report("RobustF110Turn-v0 against keyshor/rosac's f110_turn", result, notes)
    print(text)
    write_report(args.out, result, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
