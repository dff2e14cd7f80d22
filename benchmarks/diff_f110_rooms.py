"""RobustF110Rooms-v0 against the authors' code, step by step: geometry, starts, steps, crashes, rewards,
completions, observations and jumps.

The authors' ``hybrid_gym/envs/f110/obstacle_mode.py``, ``hybrid_gym/envs/f110_rooms/mode.py`` and
``hybrid_gym/envs/f110_rooms/transition.py`` (keyshor/rosac) are imported from a local checkout
(``--reference``, the folder holding ``hybrid_gym/``) with their gym, ``hybrid_gym.model`` and
matplotlib imports stubbed: nothing of them is copied here. Their modes are built as
``make_f110_rooms_model`` builds them (the defaults: room 5, halls 1.5 by 5, 1081 rays, the heading
observed; ``bad_start_region`` as ``test/f110_rooms/cegrl.py`` sets it, for NAIVE's starts).

Rules compared (a mismatch is *explained* where the note says why the two codes must differ there):

* ``geometry``: walls, the bar, its box, start and goal poses, start noise, goal and unsafe regions,
  NAIVE's start region, against the attributes of their modes;
* ``start``: their ``end_to_end_reset`` and ``reset`` with ``numpy.random.default_rng(seed)`` against
  ours with the same generator, and the env's ``reset(seed=seed)`` against the former;
* from random states and actions, one step by both: ``crash`` (their ``is_safe`` after their
  ``_step_fn``, against ours); where neither crashes, ``end pose`` (x, y, speed, heading mod 2 pi),
  ``completion`` (their ``goal_region.contains``) and ``observation`` (LiDAR to 1e-4 m: their rays and
  walls are float32; the turn to 1e-6 rad, theirs wrapped into [-pi, pi)); where both agree on the
  crash, ``reward`` (their ``_reward_fn``; ours without the completion bonus, which their env adds
  elsewhere);
* ``jump`` (steps both complete, into each of the three subtasks): their ``F110ObstacleTrans.jump``
  with the target's generator seeded as ours. Their ``jump`` builds ``State`` without 5 of its 13
  fields and raises ``TypeError``; the script runs it with a ``State`` that records the fields it
  is given, so their formula is what is compared.

Explained mismatches, each checked by running their code again with one thing changed:

* ``float32``: their geometry and LiDAR are float32 (``LineSegments`` stores its segments so, and the
  scan's arithmetic stays float32). Their distance to a segment keeps the foot of the perpendicular
  only if it lies within 1e-10 of the segment's extent, but float32 line coefficients put it ~1e-7
  off the line of an axis-parallel edge at an arbitrary position (the bar's), and the distance falls
  back to the edge's end points: the car passes through the middle of the bar's edge. Their LiDAR's
  float32 ranges differ from exact ones by up to ~1e-5 m, more at grazing incidence. The mismatch is
  explained when their code run with numpy's float32 replaced by float64 gives our answer (ranges to
  1e-6 m, our own float32 rounding).
* ``sampling``: their crash test looks at 100 instants of the step (``TIME_CHECK``); explained when
  their code with float64 and 20,000 instants gives our exact answer.
* ``straight``: their step drives a straight line when the steering angle is at most 1e-5 rad (ours
  follows the arc of any curvature, 2 um off the line over a step there); explained when our step
  with the steering zeroed gives their end pose (the reward and the observation follow the pose).

The jump is compared from their end pose in both, so that its formula alone is compared.

    python benchmarks/diff_f110_rooms.py --reference /path/to/rosac --moves 20000
"""

from __future__ import annotations

import argparse
import math
import sys
import types
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.envs.f110 import ROOM_MODES, F110RoomsEnv, step_car
from robust_options.envs.f110.dynamics import MAX_STEERING, MAX_THROTTLE
from robust_options.envs.f110.obstacles import jump_state

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _f110_reference import (
    angle_gap,
    crash_explanation,
    in_float64,
    pose_gap,
    their_state,
    their_step,
)
from _reference import load_module

SUBTASKS = ("left", "right", "up")
THEIR_NAMES = ("f110_room_left", "f110_room_right", "f110_room_up")
RESULTS = Path(__file__).resolve().parent / "results" / "suite" / "f110_rooms"
RULES = ("geometry", "start", "crash", "end pose", "reward", "completion", "observation", "jump")


def load_reference(reference: Path) -> types.SimpleNamespace:
    """The authors' obstacle_mode, f110_rooms mode and transition modules, their imports stubbed.

    ``transition`` gets an ``obstacle_mode`` whose ``State`` records its keyword arguments (their own
    raises ``TypeError`` there); ``transition_as_committed`` is the module with their ``State``.
    """
    root = reference / "hybrid_gym" / "envs"
    paths = {
        "obstacle_mode": root / "f110" / "obstacle_mode.py",
        "mode": root / "f110_rooms" / "mode.py",
        "transition": root / "f110_rooms" / "transition.py",
    }
    for path in paths.values():
        if not path.is_file():
            raise FileNotFoundError(f"--reference: {path} does not exist (give the folder holding hybrid_gym/)")
    state = TypeVar("state")

    class Mode(Generic[state]):
        def __init__(self, name: str, action_space: Any, observation_space: Any) -> None:
            self.name, self.action_space, self.observation_space = name, action_space, observation_space

    class Transition:
        def __init__(self, source: str, targets: Any) -> None:
            self.source, self.targets = source, list(targets)

    class Space:
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            self.args, self.kwargs = args, kwargs

    gym = types.ModuleType("gym")
    gym.spaces = types.SimpleNamespace(Box=Space)  # type: ignore[attr-defined]
    model = types.ModuleType("hybrid_gym.model")
    model.Mode, model.Transition = Mode, Transition  # type: ignore[attr-defined]
    matplotlib = types.ModuleType("matplotlib")
    pyplot = types.ModuleType("matplotlib.pyplot")
    matplotlib.pyplot = pyplot  # type: ignore[attr-defined]
    matplotlib.axes = types.SimpleNamespace(Axes=object)  # type: ignore[attr-defined]
    matplotlib.lines = types.SimpleNamespace(Line2D=object)  # type: ignore[attr-defined]
    packages = ["hybrid_gym", "hybrid_gym.envs", "hybrid_gym.envs.f110", "hybrid_gym.envs.f110_rooms"]
    stubs: dict[str, types.ModuleType] = {name: types.ModuleType(name) for name in packages}
    stubs.update({"gym": gym, "hybrid_gym.model": model, "matplotlib": matplotlib, "matplotlib.pyplot": pyplot})
    names = [*stubs, "hybrid_gym.envs.f110.obstacle_mode", "hybrid_gym.envs.f110_rooms.mode"]
    names.append("hybrid_gym.envs.f110_rooms.transition")
    saved = {name: sys.modules.get(name) for name in names}
    sys.modules.update(stubs)
    try:
        obstacle_mode = load_module("hybrid_gym.envs.f110.obstacle_mode", paths["obstacle_mode"])
        mode = load_module("hybrid_gym.envs.f110_rooms.mode", paths["mode"])
        committed = load_module("hybrid_gym.envs.f110_rooms.transition", paths["transition"])
        recording = types.ModuleType("hybrid_gym.envs.f110.obstacle_mode")
        recording.__dict__.update(obstacle_mode.__dict__)
        recording.State = types.SimpleNamespace  # type: ignore[attr-defined]
        sys.modules["hybrid_gym.envs.f110.obstacle_mode"] = recording
        transition = load_module("hybrid_gym.envs.f110_rooms.transition", paths["transition"])
    finally:
        for name, previous in saved.items():
            if previous is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = previous
    return types.SimpleNamespace(
        obstacle_mode=obstacle_mode, mode=mode, transition=transition, transition_as_committed=committed
    )


def reference_modes(ref: types.SimpleNamespace, bad_start_region: bool = False) -> list[Any]:
    """Their three modes as ``make_f110_rooms_model`` builds them (its defaults)."""
    kwargs = dict(
        use_throttle=True, lidar_num_rays=1081, hall_width=1.5, hall_length=5, room_width=5,
        observe_heading=True, mode_onehot_indices=None, bad_start_region=bad_start_region,
    )  # fmt: skip
    return [ref.mode.make_room_left(**kwargs), ref.mode.make_room_right(**kwargs), ref.mode.make_room_up(**kwargs)]


# ----------------------------------------------------------------------------- geometry and starts


def compare_geometry(ref: types.SimpleNamespace) -> list[tuple[str, bool]]:
    """``(what, equal)`` for every number of the modes' geometry."""
    theirs = reference_modes(ref, bad_start_region=True)
    checks: list[tuple[str, bool]] = []
    for ours, mode in zip(ROOM_MODES, theirs):
        lines = mode.static_lines
        segments = np.stack([lines.seg_x1, lines.seg_y1, lines.seg_x2, lines.seg_y2], axis=1)
        checks.append((f"{ours.name} walls", np.array_equal(ours.wall_segments.astype(np.float32), segments)))
        bar = np.concatenate(ours.obstacle)
        checks.append((f"{ours.name} bar", np.array_equal(bar, np.array(mode.obstacle_polygons[0]))))
        box = (mode.obstacle_x_low, mode.obstacle_x_high, mode.obstacle_y_low, mode.obstacle_y_high)
        checks.append((f"{ours.name} bar box", ours.obstacle_box == tuple(float(v) for v in box)))
        checks.append((f"{ours.name} start", ours.start == (mode.start_x, mode.start_y, mode.start_theta)))
        noise = (mode.start_x_noise, mode.start_y_noise, mode.start_theta_noise)
        checks.append((f"{ours.name} start noise", ours.start_noise == noise))
        checks.append((f"{ours.name} start speed", ours.start_speed == (mode.start_V, mode.start_V_noise)))
        checks.append((f"{ours.name} goal", ours.goal == (mode.goal_x, mode.goal_y, mode.goal_theta)))

        def planes(polyhedron: Any) -> set[tuple[float, ...]]:
            assert not polyhedron.A[:, 2:].any()  # no condition on speed or heading
            return {(*a[:2], b) for a, b in zip(polyhedron.A.astype(float).tolist(), polyhedron.b.tolist())}

        checks.append(
            (f"{ours.name} goal region", {tuple(p) for p in ours.goal_region.tolist()} == planes(mode.goal_region))
        )
        unsafe = {frozenset(tuple(p) for p in r.tolist()) for r in ours.unsafe_regions}
        their_unsafe = {frozenset(planes(r)) for r in mode.additional_unsafe_regions}
        checks.append((f"{ours.name} unsafe regions", unsafe == their_unsafe))
        checks.append((f"{ours.name} NAIVE start region", ours.naive_start_region == mode.override_start_region))
    return checks


def compare_starts(ref: types.SimpleNamespace, n: int) -> list[tuple[str, bool]]:
    """Start states drawn by both from equally seeded generators, and by the env's ``reset(seed=...)``."""
    nominal = reference_modes(ref, bad_start_region=False)
    naive = reference_modes(ref, bad_start_region=True)
    env = F110RoomsEnv(num_beams=3)
    checks: list[tuple[str, bool]] = []

    def vector(st: Any) -> np.ndarray:
        heading = (st.theta + math.pi) % (2.0 * math.pi) - math.pi
        return np.array([st.x, st.y, st.V, heading, st.obstacle_x, st.obstacle_y])

    for seed in range(n):
        k = seed % 3
        nominal[k].rng = np.random.default_rng(seed)
        theirs = vector(nominal[k].end_to_end_reset())
        ours = ROOM_MODES[k].sample_start(np.random.default_rng(seed))
        checks.append((f"end_to_end_reset seed {seed}", bool(np.allclose(theirs, ours[:6], rtol=0, atol=1e-12))))
        env.reset(seed=seed, options={"initial_subtask": k})
        assert env.state is not None
        checks.append((f"env.reset seed {seed}", bool(np.allclose(theirs, env.state[:6], rtol=0, atol=1e-12))))
        naive[k].rng = np.random.default_rng(seed)
        theirs = vector(naive[k].reset())
        ours = ROOM_MODES[k].sample_naive_start(np.random.default_rng(seed))
        checks.append((f"reset (NAIVE) seed {seed}", bool(np.allclose(theirs, ours[:6], rtol=0, atol=1e-12))))
    return checks


# ----------------------------------------------------------------------------- random states


def random_states(rng: np.random.Generator, n: int) -> list[tuple[int, np.ndarray]]:
    """``n`` valid ``(subtask, state)`` pairs: a third anywhere, the rest near the bar, the walls, the goal
    regions and the unsafe regions, or at the start, so that every rule is exercised."""
    env = F110RoomsEnv(num_beams=3)
    out: list[tuple[int, np.ndarray]] = []
    hall_axes = {"left": (-1.0, 0.0), "right": (1.0, 0.0), "up": (0.0, 1.0), "down": (0.0, -1.0)}
    while len(out) < n:
        k = int(rng.integers(3))
        mode = ROOM_MODES[k]
        x_low, x_high, y_low, y_high = mode.obstacle_box
        obstacle = (rng.uniform(x_low, x_high), rng.uniform(y_low, y_high))
        heading = rng.uniform(-math.pi, math.pi)
        kind = rng.random()
        if kind < 0.33:  # anywhere in the drivable area's bounding box
            x, y = rng.uniform(-7.5, 7.5, 2)
        elif kind < 0.53:  # near the bar, pointing at it more or less
            x = obstacle[0] + rng.uniform(-0.9, 0.9)
            y = obstacle[1] + rng.uniform(-0.6, 0.6)
            heading = math.atan2(obstacle[1] - y, obstacle[0] - x) + rng.uniform(-1.0, 1.0)
        elif kind < 0.78:  # in a hall near the goal or unsafe depth, roughly along it
            name = ("left", "right", "up", "down")[int(rng.integers(4))]
            ux, uy = hall_axes[name]
            depth = 2.5 + rng.choice([2.5, 3.5]) + rng.uniform(-0.6, 0.1)
            across = rng.uniform(-0.6, 0.6)
            x, y = ux * depth - uy * across, uy * depth + ux * across
            heading = math.atan2(uy, ux) + rng.uniform(-0.6, 0.6)
        elif kind < 0.92:  # close to a wall corner of the room
            cx, cy = rng.choice([-2.5, -0.75, 0.75, 2.5], 2)
            x, y = cx + rng.uniform(-0.4, 0.4), cy + rng.uniform(-0.4, 0.4)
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


# ----------------------------------------------------------------------------- the comparison


def compare(reference: Path, moves: int, seed: int, starts: int = 300) -> dict[str, Any]:
    """Counts of agreements and mismatches per rule (see the module docstring)."""
    ref = load_reference(reference)
    modes = reference_modes(ref)
    by_name = {m.name: m for m in modes}
    transitions = [ref.transition.F110ObstacleTrans(source=m.name, modes=by_name) for m in modes]
    counts = {rule: {"compared": 0, "mismatches": 0, "explained": 0} for rule in RULES}
    explanations: dict[str, dict[str, int]] = {rule: {} for rule in RULES}
    examples: dict[str, list[Any]] = {rule: [] for rule in RULES}
    notes: list[str] = []
    directions = {"ours crash, theirs not": 0, "theirs crash, ours not": 0}

    def tally(rule: str, same: bool, example: Any, explained: str | None = None) -> None:
        counts[rule]["compared"] += 1
        if not same:
            counts[rule]["mismatches"] += 1
            if explained is not None:
                counts[rule]["explained"] += 1
                explanations[rule][explained] = explanations[rule].get(explained, 0) + 1
            if len(examples[rule]) < 5:
                examples[rule].append({**example, "explained": explained})

    for what, same in compare_geometry(ref):
        tally("geometry", same, {"what": what})
    for what, same in compare_starts(ref, starts):
        tally("start", same, {"what": what})

    # Their jump as committed: does it run?
    committed = ref.transition_as_committed.F110ObstacleTrans(source=modes[0].name, modes=by_name)
    probe = their_state(ref.obstacle_mode, modes[0], np.array([-5.2, 0.1, 2.0, math.pi, 0.0, -1.3, 1.5]))
    try:
        committed.jump(modes[2].name, probe)
        notes.append("their jump as committed runs")
    except TypeError as error:
        notes.append(f"their jump as committed raises TypeError: {error}")

    rng = np.random.default_rng(seed)
    env = F110RoomsEnv()
    for i, (k, state) in enumerate(random_states(rng, moves)):
        mode = modes[k]
        action = rng.uniform(-1.0, 1.0, 2)  # ours: (throttle, steering)
        their_action = np.array([action[1], action[0]])  # theirs: (steering, throttle)
        st0, st1, their_crash = their_step(ref.obstacle_mode, mode, state, their_action)
        env.reset(seed=i, options={"task": [SUBTASKS[k]], "initial_state": state})
        observation, reward, _, _, info = env.step(action)
        assert env.state is not None
        crashed, completed = bool(info["crashed"]), bool(info["subtask_completed"])
        reward -= env.completion_bonus if completed else 0.0
        where = {
            "subtask": SUBTASKS[k],
            "state": np.round(state, 4).tolist(),
            "action": np.round(action, 4).tolist(),
        }
        explained = (
            None if their_crash == crashed else crash_explanation(ref.obstacle_mode, mode, state, their_action, crashed)
        )
        if their_crash != crashed:
            directions["theirs crash, ours not" if their_crash else "ours crash, theirs not"] += 1
        tally("crash", their_crash == crashed, {**where, "theirs": their_crash, "ours": crashed}, explained)
        end = env.state.copy()
        their_pose = np.array([st1.x, st1.y, st1.V, st1.theta])
        # Their step drives straight when |steering angle| <= 1e-5 rad; ours follows the arc of any curvature.
        straight = None
        if abs(their_action[0]) * MAX_STEERING <= 1e-5:
            walls = ROOM_MODES[k].segments(state[4], state[5])
            line = np.array(step_car(*state[:4], 0.0, 0.5 * (action[0] + 1.0) * MAX_THROTTLE, walls)[:4])
            straight = "straight" if pose_gap(line, their_pose) < 1e-9 else None
        if their_crash == crashed:
            their_reward = float(mode._reward_fn(st0, their_action, st1))
            same = abs(their_reward - reward) < 1e-9
            tally("reward", same, {**where, "theirs": their_reward, "ours": reward}, None if same else straight)
        if their_crash or crashed:
            continue
        gap = pose_gap(end[:4], their_pose)
        tally("end pose", gap < 1e-9, {**where, "gap": gap}, None if gap < 1e-9 else straight)
        their_done = bool(mode.goal_region.contains(st1))
        tally("completion", their_done == completed, {**where, "theirs": their_done, "ours": completed})
        theirs_observed = mode._observation_fn(st1)
        ours_observed = info["completion_observation"] if completed else observation["observation"]
        lidar_gap = float(np.max(np.abs(theirs_observed[:-1].astype(np.float64) - ours_observed[:-1])))
        turn_gap = angle_gap(float(theirs_observed[-1]), float(ours_observed[-1]))
        same = lidar_gap < 1e-4 and turn_gap < 1e-6
        explained = None
        if not same:
            with in_float64(ref.obstacle_mode):
                pose = np.array([st1.x, st1.y, st1.V, st1.theta, *state[4:]])
                exact = mode._observation_fn(their_state(ref.obstacle_mode, mode, pose))
            exact_gap = float(np.max(np.abs(exact[:-1] - ours_observed[:-1])))
            if exact_gap < 1e-6:  # our ranges are float32 too: rounded to 5e-7 m at most
                explained = "float32"
            elif gap >= 1e-9:
                explained = straight  # seen from another end pose
        else:
            exact_gap = None
        gaps = {"lidar_gap": lidar_gap, "turn_gap": turn_gap, "float64_gap": exact_gap}
        tally("observation", same, {**where, **gaps}, explained)
        if their_done and completed:
            for target in range(3):
                jump_seed = 1_000_000 * seed + 3 * i + target
                modes[target].rng = np.random.default_rng(jump_seed)
                theirs = transitions[k].jump(modes[target].name, st1)
                # Both from their end pose: the jump's formula alone is compared.
                source = np.array([*their_pose, *end[4:]])
                ours = jump_state(source, ROOM_MODES[k], ROOM_MODES[target], np.random.default_rng(jump_seed))
                gaps = [
                    abs(theirs.x - ours[0]),
                    abs(theirs.y - ours[1]),
                    abs(theirs.V - ours[2]),
                    angle_gap(float(theirs.theta), ours[3]),
                    abs(theirs.obstacle_x - ours[4]),
                    abs(theirs.obstacle_y - ours[5]),
                    angle_gap(float(theirs.start_theta), ours[6]),
                ]
                tally("jump", max(gaps) < 1e-9, {**where, "target": SUBTASKS[target], "gap": max(gaps)})
    return {
        "moves": moves,
        "seed": seed,
        "starts": starts,
        "counts": counts,
        "explanations": explanations,
        "crash_mismatch_directions": directions,
        "examples": examples,
        "notes": notes,
    }


def report(result: dict[str, Any]) -> str:
    """The markdown table of a :func:`compare` result."""
    lines = ["# RobustF110Rooms-v0 against keyshor/rosac's f110_rooms", "", f"`{result['command']}`", ""]
    lines += ["| rule | compared | mismatches | explained | unexplained |", "|---|---|---|---|---|"]
    for rule, count in result["counts"].items():
        why = ", ".join(f"{n} {reason}" for reason, n in sorted(result["explanations"][rule].items()))
        explained = f"{count['explained']}" + (f" ({why})" if why else "")
        unexplained = count["mismatches"] - count["explained"]
        lines.append(f"| {rule} | {count['compared']} | {count['mismatches']} | {explained} | {unexplained} |")
    lines += [
        "",
        "Geometry: the modes' numbers; start: seeded draws; the other rows count steps (jump: one per target).",
        "Explained: `float32`, their code run again in float64 gives our answer (their float32 segments put the",
        "foot of the perpendicular ~1e-7 off an axis-parallel bar edge, beyond their 1e-10 tolerance, so their",
        "distance falls back to the edge's end points; their float32 scans are off by up to ~1e-5 m);",
        "`sampling`, their code in float64 with 20,000 instants per step instead of 100 gives our exact answer;",
        "`straight`, a steering angle below 1e-5 rad, which their step drives as a straight line (ours: the arc),",
        "and our step with the steering zeroed gives their end pose.",
    ]
    directions = ", ".join(f"{n} {what}" for what, n in result["crash_mismatch_directions"].items())
    lines += ["", f"Crash mismatches: {directions}."]
    for note in result["notes"]:
        lines += ["", f"Note: {note}."]
    for rule, found in result["examples"].items():
        if found:
            lines += ["", f"{rule} mismatches (first {len(found)}):", ""] + [f"- {example}" for example in found]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference", type=Path, required=True, help="a checkout of keyshor/rosac")
    parser.add_argument("--moves", type=int, default=20_000)
    parser.add_argument("--starts", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "differential")
    args = parser.parse_args(argv)
    result = compare(args.reference, args.moves, args.seed, args.starts)
    result["command"] = "python benchmarks/diff_f110_rooms.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = report(result)
    print(text)
    write_report(args.out, result, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
