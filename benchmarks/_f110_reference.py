"""What the differential checks of the obstacle-mode F1/10th envs share: the authors' modules imported with
their imports stubbed, their step rerun with one change, one step compared rule by rule, and the report
(``diff_f110_blocked.py``, ``diff_f110_turn.py``, ``diff_f110_obstacle_testing.py``).

The authors' code (keyshor/rosac, ``hybrid_gym/envs/``) is imported from a local checkout; nothing of
it is copied here. The rules compared on a step, and the explanations a mismatch may have (each
checked by running their code again with one thing changed), are those of ``diff_f110_rooms.py``:

* ``crash``: their ``is_safe`` after their ``_step_fn``; explained as ``float32`` when their code with
  numpy's float32 replaced by float64 gives our answer, as ``sampling`` when it also needs 20,000
  instants per step instead of their 100 (``TIME_CHECK``). Their modes build their static walls when
  constructed, so the float64 reruns use modes constructed in float64 (``theirs64``): float32 walls
  that are not float32-exact (the sharp turns') would otherwise stay in the rerun;
* ``end pose`` (x, y, speed, heading mod 2 pi), ``reward`` (their ``_reward_fn``; ours without the
  completion bonus), ``completion`` (their ``goal_region.contains``) and ``observation`` (LiDAR to
  1e-4 m, the turn to 1e-6 rad where observed); a pose, reward or observation mismatch is explained
  as ``straight`` when the steering angle is at most 1e-5 rad (their step drives a straight line)
  and our step with the steering zeroed gives their end pose; an observation mismatch as
  ``float32`` when their scan in float64 gives ours to 1e-6 m;
* ``jump``: their transition's ``jump`` from their end pose, the target's generator seeded as ours.
"""

from __future__ import annotations

import contextlib
import math
import sys
import types
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np
from _reference import load_module  # the benchmarks folder is on sys.path for every script importing this

from robust_options.envs.f110 import step_car
from robust_options.envs.f110.dynamics import MAX_STEERING
from robust_options.envs.f110.obstacles import F110ObstacleEnv, ObstacleMode, jump_state

STEP_RULES = ("crash", "end pose", "reward", "completion", "observation", "jump")


def load_reference(reference: Path, modules: dict[str, str]) -> dict[str, types.ModuleType]:
    """The authors' modules ``{dotted name: path under hybrid_gym/envs/}``, loaded in order, imports stubbed.

    ``gym``, ``hybrid_gym.model``, ``hybrid_gym.hybrid_env`` (a ``HybridAutomaton`` that keeps its modes
    and transitions) and matplotlib are stubs, and so is every package above the named modules; a file
    may be loaded under the name its importers use. ``sys.modules`` is restored afterwards.
    """
    root = reference / "hybrid_gym" / "envs"
    paths = {name: root / relative for name, relative in modules.items()}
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

    class HybridAutomaton:  # what their hybrid_env.py builds: the modes by name, the transitions
        def __init__(self, modes: Any, transitions: Any) -> None:
            self.modes = {m.name: m for m in modes}
            self.transitions = list(transitions)

    gym = types.ModuleType("gym")
    gym.spaces = types.SimpleNamespace(Box=Space)  # type: ignore[attr-defined]
    model = types.ModuleType("hybrid_gym.model")
    model.Mode, model.Transition = Mode, Transition  # type: ignore[attr-defined]
    matplotlib = types.ModuleType("matplotlib")
    pyplot = types.ModuleType("matplotlib.pyplot")
    pyplot.gca = lambda: None  # type: ignore[attr-defined]  (f110/mode.py calls it for a default argument)
    matplotlib.pyplot = pyplot  # type: ignore[attr-defined]
    matplotlib.axes = types.SimpleNamespace(Axes=object)  # type: ignore[attr-defined]
    matplotlib.lines = types.SimpleNamespace(Line2D=object)  # type: ignore[attr-defined]
    packages = {".".join(name.split(".")[:i]) for name in modules for i in range(1, name.count(".") + 1)}
    stubs: dict[str, types.ModuleType] = {name: types.ModuleType(name) for name in sorted(packages)}
    automaton = types.ModuleType("hybrid_gym.hybrid_env")
    automaton.HybridAutomaton = HybridAutomaton  # type: ignore[attr-defined]
    stubs.update({"gym": gym, "hybrid_gym.model": model, "matplotlib": matplotlib, "matplotlib.pyplot": pyplot})
    stubs["hybrid_gym.hybrid_env"] = automaton
    saved = {name: sys.modules.get(name) for name in [*stubs, *modules]}
    sys.modules.update(stubs)
    try:
        return {name: load_module(name, path) for name, path in paths.items()}
    finally:
        for name, previous in saved.items():
            if previous is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = previous


@contextlib.contextmanager
def in_float64(module: types.ModuleType) -> Iterator[None]:
    """Run their obstacle_mode with ``np.float32`` meaning float64 (walls, rays and scans in float64)."""
    saved = module.np
    proxy = types.SimpleNamespace(**{name: getattr(np, name) for name in dir(np) if not name.startswith("__")})
    proxy.float32 = np.float64
    module.np = proxy
    try:
        yield
    finally:
        module.np = saved


@contextlib.contextmanager
def instants(module: types.ModuleType, samples: int) -> Iterator[None]:
    """Run their steps with ``samples`` instants per step instead of their 100 (``TIME_CHECK``)."""
    saved = module.TIME_CHECK, module.EKAT
    module.TIME_CHECK = np.linspace(0, module.TIME_STEP, samples)
    module.EKAT = np.array(np.exp(-module.CAR_ACCEL_CONST * module.TIME_CHECK))
    try:
        yield
    finally:
        module.TIME_CHECK, module.EKAT = saved


def angle_gap(a: float, b: float) -> float:
    """``|a - b|`` modulo 2 pi."""
    return abs((a - b + math.pi) % (2.0 * math.pi) - math.pi)


def pose_gap(a: np.ndarray, b: np.ndarray) -> float:
    """The largest difference of two ``(x, y, speed, heading)`` (headings modulo 2 pi)."""
    return max(float(np.max(np.abs(a[:3] - b[:3]))), angle_gap(float(a[3]), float(b[3])))


def their_state(obstacle_mode: types.ModuleType, mode: Any, state: np.ndarray) -> Any:
    """Their ``State`` of our 7-value state (the previous pose as their ``State.make`` puts it at a start;
    the first obstacle modes' ``State``, of ``f110_obstacle_testing``, has neither that nor a start heading)."""
    x, y, speed, heading, obstacle_x, obstacle_y, start_heading = (float(v) for v in state)
    lines = mode.compute_obstacle_lines(obstacle_x, obstacle_y)
    if not hasattr(obstacle_mode.State, "make"):
        return obstacle_mode.State(
            x=x, y=y, V=speed, theta=heading, obstacle_x=obstacle_x, obstacle_y=obstacle_y, lines=lines
        )
    made = obstacle_mode.State.make(
        x=x, y=y, V=speed, theta=heading, obstacle_x=obstacle_x, obstacle_y=obstacle_y, lines=lines,
        num_lidar_rays=mode.num_lidar_rays, prev_st=None,
    )  # fmt: skip
    return made._replace(start_theta=start_heading)


def their_step(obstacle_mode: types.ModuleType, mode: Any, state: np.ndarray, action: np.ndarray):
    """``(state, next state, crashed)`` of one of their steps from our 7-value ``state``."""
    st0 = their_state(obstacle_mode, mode, state)
    st1 = mode._step_fn(st0, action)
    return st0, st1, not mode.is_safe(st1)


def crash_explanation(obstacle_mode: types.ModuleType, mode64: Any, state: np.ndarray, action: np.ndarray, ours: bool):
    """Why their crash answer differs from ours: ``"float32"``, ``"sampling"`` or ``None`` (unexplained).

    ``mode64``: their mode constructed under :func:`in_float64` (its static walls in float64).
    """
    with in_float64(obstacle_mode):
        if their_step(obstacle_mode, mode64, state, action)[2] == ours:
            return "float32"
        with instants(obstacle_mode, 20_000):
            if their_step(obstacle_mode, mode64, state, action)[2] == ours:
                return "sampling"
    return None


class Tally:
    """Per rule: how many were compared, how many mismatched, how many of those are explained (and why)."""

    def __init__(self, rules: Sequence[str]) -> None:
        self.counts = {rule: {"compared": 0, "mismatches": 0, "explained": 0} for rule in rules}
        self.explanations: dict[str, dict[str, int]] = {rule: {} for rule in rules}
        self.examples: dict[str, list[Any]] = {rule: [] for rule in rules}

    def __call__(self, rule: str, same: bool, example: Any, explained: str | None = None) -> None:
        """Count one comparison of ``rule``; a mismatch keeps its example (the first five explained ones of a
        rule, and up to twenty unexplained ones, which are what a reader must see)."""
        self.counts[rule]["compared"] += 1
        if same:
            return
        self.counts[rule]["mismatches"] += 1
        kept = [e for e in self.examples[rule] if (e["explained"] is None) == (explained is None)]
        if explained is not None:
            self.counts[rule]["explained"] += 1
            self.explanations[rule][explained] = self.explanations[rule].get(explained, 0) + 1
        if len(kept) < (5 if explained is not None else 20):
            self.examples[rule].append({**example, "explained": explained})


def their_action(action: np.ndarray, action_mode: str) -> np.ndarray:
    """Our action in their layout: (steering, throttle) for the 2-D action; the steering alone for the 1-D."""
    return np.array([action[1], action[0]]) if action_mode == "throttle_steering" else np.array([action[0]])


def compare_steps(
    tally: Tally,
    directions: dict[str, int],
    obstacle_mode: types.ModuleType,
    env: F110ObstacleEnv,
    theirs: Sequence[Any],
    theirs64: Sequence[Any],
    jump: Callable[[int, int, Any], Any],
    states: Sequence[tuple[int, np.ndarray]],
    rng: np.random.Generator,
    jump_seed: int,
) -> None:
    """One step by both from each ``(subtask, state)`` with a random action, every rule of :data:`STEP_RULES`.

    ``theirs``: their modes in our subtask order; ``theirs64``: the same constructed under
    :func:`in_float64`, for the explanations; ``jump(source, target, their_state)``: their jump (the
    target's generator, the mode's ``rng`` attribute, is seeded here).
    """
    ours: tuple[ObstacleMode, ...] = env.modes
    names = env.subtasks
    width = env.action_space.shape[0]
    heading_observed = env.observe_heading
    for i, (k, state) in enumerate(states):
        mode = theirs[k]
        action = rng.uniform(-1.0, 1.0, width)
        acted = their_action(action, env.action_mode)
        st0, st1, their_crash = their_step(obstacle_mode, mode, state, acted)
        env.reset(seed=i, options={"task": [names[k]], "initial_state": state})
        observation, reward, _, _, info = env.step(action)
        assert env.state is not None
        crashed, completed = bool(info["crashed"]), bool(info["subtask_completed"])
        reward -= env.completion_bonus if completed else 0.0
        where = {"subtask": names[k], "state": np.round(state, 4).tolist(), "action": np.round(action, 4).tolist()}
        explained = None
        if their_crash != crashed:
            explained = crash_explanation(obstacle_mode, theirs64[k], state, acted, crashed)
            directions["theirs crash, ours not" if their_crash else "ours crash, theirs not"] += 1
        tally("crash", their_crash == crashed, {**where, "theirs": their_crash, "ours": crashed}, explained)
        end = env.state.copy()
        their_pose = np.array([st1.x, st1.y, st1.V, st1.theta])
        # Their step drives straight when |steering angle| <= 1e-5 rad; ours follows the arc of any curvature.
        straight = None
        if abs(acted[0]) * MAX_STEERING <= 1e-5:
            _, throttle = env._controls(action)
            walls = ours[k].segments(state[4], state[5])
            line = np.array(step_car(*state[:4], 0.0, throttle, walls)[:4])
            straight = "straight" if pose_gap(line, their_pose) < 1e-9 else None
        if their_crash == crashed:
            # Their first modes return a one-element array where the centre line is charged.
            their_reward = float(np.asarray(mode._reward_fn(st0, acted, st1)).reshape(-1)[0])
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
        lidar = slice(0, env.num_beams)
        sizes = (len(theirs_observed), len(ours_observed))
        lidar_gap = float(np.max(np.abs(theirs_observed[lidar].astype(np.float64) - ours_observed[lidar])))
        turn_gap = angle_gap(float(theirs_observed[-1]), float(ours_observed[-1])) if heading_observed else 0.0
        same = sizes[0] == sizes[1] and lidar_gap < 1e-4 and turn_gap < 1e-6
        explained, exact_gap = None, None
        if not same and sizes[0] == sizes[1]:
            with in_float64(obstacle_mode):
                pose = np.array([st1.x, st1.y, st1.V, st1.theta, *state[4:]])
                exact = theirs64[k]._observation_fn(their_state(obstacle_mode, theirs64[k], pose))
            exact_gap = float(np.max(np.abs(exact[lidar] - ours_observed[lidar])))
            if exact_gap < 1e-6 and turn_gap < 1e-6:  # our ranges are float32 too: rounded to 5e-7 m at most
                explained = "float32"
            elif gap >= 1e-9:
                explained = straight  # seen from another end pose
        gaps = {"sizes": sizes, "lidar_gap": lidar_gap, "turn_gap": turn_gap, "float64_gap": exact_gap}
        tally("observation", same, {**where, **gaps}, explained)
        if their_done and completed:
            for target in range(len(ours)):
                seed = jump_seed + len(ours) * i + target
                theirs[target].rng = np.random.default_rng(seed)
                jumped = jump(k, target, st1)
                # Both from their end pose: the jump's formula alone is compared.
                source = np.array([*their_pose, *end[4:]])
                landed = jump_state(source, ours[k], ours[target], np.random.default_rng(seed))
                gaps_ = [
                    abs(jumped.x - landed[0]),
                    abs(jumped.y - landed[1]),
                    abs(jumped.V - landed[2]),
                    angle_gap(float(jumped.theta), landed[3]),
                    abs(jumped.obstacle_x - landed[4]),
                    abs(jumped.obstacle_y - landed[5]),
                ]
                if hasattr(jumped, "start_theta"):  # not in the first obstacle modes' State
                    gaps_.append(angle_gap(float(jumped.start_theta), landed[6]))
                tally("jump", max(gaps_) < 1e-9, {**where, "target": names[target], "gap": max(gaps_)})


def report(title: str, result: dict[str, Any], notes: Sequence[str]) -> str:
    """The markdown table of a comparison's result (``counts``, ``explanations``, ``examples``, ``notes``)."""
    lines = [f"# {title}", "", f"`{result['command']}`", ""]
    lines += ["| rule | compared | mismatches | explained | unexplained |", "|---|---|---|---|---|"]
    for rule, count in result["counts"].items():
        why = ", ".join(f"{n} {reason}" for reason, n in sorted(result["explanations"][rule].items()))
        explained = f"{count['explained']}" + (f" ({why})" if why else "")
        unexplained = count["mismatches"] - count["explained"]
        lines.append(f"| {rule} | {count['compared']} | {count['mismatches']} | {explained} | {unexplained} |")
    lines += ["", *notes]
    directions = ", ".join(f"{n} {what}" for what, n in result["crash_mismatch_directions"].items())
    lines += ["", f"Crash mismatches: {directions}."]
    for note in result["notes"]:
        lines += ["", f"Note: {note}."]
    for rule, found in result["examples"].items():
        if found:
            lines += ["", f"{rule} mismatches (the first few of each kind):", ""] + [f"- {e}" for e in found]
    return "\n".join(lines) + "\n"


EXPLANATIONS = (
    "Explained: `float32`, their code run again in float64 (their modes constructed in float64 too, for their",
    "constructor builds the walls) gives our answer (their float32 walls and scans put ranges up to ~1e-5 m off,",
    "more at grazing incidence); `sampling`, their code in float64 with 20,000 instants per step",
    "instead of 100 gives our exact answer; `straight`, a steering angle below 1e-5 rad, which their step drives",
    "as a straight line (ours: the arc), and our step with the steering zeroed gives their end pose.",
)
"""The report's lines on what each explanation means."""
