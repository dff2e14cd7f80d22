"""RobustTwoDoorRooms-v0 against the authors' code, move by move: crashes, rewards, completions, jumps.

The authors' ``hybrid_gym/envs/rooms_two_doors/mode.py`` (keyshor/rosac) is imported from a local
checkout (``--reference``, the folder holding ``hybrid_gym/``) with its gym and ``hybrid_gym``
imports stubbed: nothing of it is copied here. Moves start at random free points (and at the two
top doors), with random actions; each is stepped by both, and the rules compared:

* crash: ``not is_safe((p, p'))`` against our exact segment test;
* reward (moves both call safe): ``_reward_fn`` against ours, without the completion bonus, which
  their code adds elsewhere;
* completion (safe moves): ``completed_task(p') == subtask``;
* jump (completing moves): ``mode_transition(p', subtask)`` against ours.

    python benchmarks/diff_two_doors.py --reference /path/to/rosac --moves 20000
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.envs.rooms_two_doors import TWO_DOORS_LAYOUT as LAYOUT

SUBTASKS = ("left", "right", "up")
RESULTS = Path(__file__).resolve().parent / "results" / "suite" / "two_doors"


def load_reference_mode(reference: Path) -> Any:
    """The authors' ``rooms_two_doors.mode`` module, its gym / hybrid_gym imports stubbed."""
    state = TypeVar("state")

    class Mode(Generic[state]):
        def __init__(self, name: str, action_space: Any, observation_space: Any) -> None:
            self.name, self.action_space, self.observation_space = name, action_space, observation_space

    class Space:
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            self.args, self.kwargs = args, kwargs

    gym = types.ModuleType("gym")
    gym.spaces = types.SimpleNamespace(Box=Space)  # type: ignore[attr-defined]
    model = types.ModuleType("hybrid_gym.model")
    model.Mode = Mode  # type: ignore[attr-defined]
    abstractions = types.ModuleType("hybrid_gym.synthesis.abstractions")
    abstractions.Box = abstractions.StateWrapper = Space  # type: ignore[attr-defined]
    stubs = {
        "gym": gym,
        "hybrid_gym": types.ModuleType("hybrid_gym"),
        "hybrid_gym.model": model,
        "hybrid_gym.synthesis": types.ModuleType("hybrid_gym.synthesis"),
        "hybrid_gym.synthesis.abstractions": abstractions,
    }
    path = reference / "hybrid_gym" / "envs" / "rooms_two_doors" / "mode.py"
    if not path.is_file():
        raise FileNotFoundError(f"--reference: {path} does not exist (give the folder holding hybrid_gym/)")
    saved = {name: sys.modules.get(name) for name in stubs}
    sys.modules.update(stubs)
    try:
        spec = importlib.util.spec_from_file_location("reference_rooms_two_doors_mode", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        for name, previous in saved.items():
            if previous is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = previous
    return module


def reference_modes(module: Any) -> dict[str, Any]:
    """The authors' three modes on their default grid (``hybrid_env.DEFAULT_GRID_PARAMS``'s values)."""
    params = module.GridParams((8, 8), (2, 2), [(1, 3), (5, 7)], (3, 5))
    return {name: module.RoomsMode(params, name) for name in SUBTASKS}


def start_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` free points that complete no subtask: a third near the doors and the exits, the rest anywhere."""
    points = []
    while len(points) < n:
        if rng.random() < 0.33:
            # The doors, and just inside the exits (so that moves complete, and jumps get compared).
            centres = [
                (-2.0, 4.0),
                (2.0, 4.0),
                (-4.0, 0.0),
                (4.0, 0.0),
                (0.0, -4.0),
                (-4.6, 0.0),
                (4.6, 0.0),
                (-2.0, 4.6),
                (2.0, 4.6),
            ]
            centre = centres[rng.integers(len(centres))]
            x, y = np.asarray(centre) + rng.uniform(-1.2, 1.2, 2)
        else:
            x, y = rng.uniform(-6.0, 6.0, 2)
        if LAYOUT.point_is_free(x, y) and not any(LAYOUT.completes(x, y, s) for s in range(3)):
            points.append((x, y))
    return np.array(points)


def compare(reference: Path, moves: int, seed: int) -> dict[str, Any]:
    """Counts of agreements and mismatches per rule over ``moves`` random moves (see the module docstring)."""
    modes = reference_modes(load_reference_mode(reference))
    rng = np.random.default_rng(seed)
    starts = start_points(rng, moves)
    counts = {key: {"compared": 0, "mismatches": 0} for key in ("crash", "reward", "completion", "jump")}
    examples: dict[str, list[Any]] = {key: [] for key in counts}

    def tally(key: str, same: bool, example: Any) -> None:
        counts[key]["compared"] += 1
        if not same:
            counts[key]["mismatches"] += 1
            if len(examples[key]) < 5:
                examples[key].append(example)

    for (x, y), subtask in zip(starts, rng.integers(0, 3, moves)):
        action = rng.uniform(-1.0, 1.0, 2)
        mode = modes[SUBTASKS[subtask]]
        state = ((x, y), (x, y))
        theirs = mode._step_fn(state, action)
        their_crash = not mode.is_safe(theirs)
        nx, ny, reward, crashed = LAYOUT.move(x, y, float(action[0]), float(action[1]), int(subtask))
        where = dict(start=(round(x, 4), round(y, 4)), action=np.round(action, 4).tolist(), subtask=SUBTASKS[subtask])
        tally("crash", their_crash == crashed, {**where, "theirs": their_crash, "ours": crashed})
        if their_crash or crashed:
            continue
        their_reward = float(mode._reward_fn(state, action, theirs))
        tally("reward", abs(their_reward - reward) < 1e-9, {**where, "theirs": their_reward, "ours": reward})
        their_done = mode.completed_task(np.array(theirs[1])) == SUBTASKS[subtask]
        ours_done = LAYOUT.completes(nx, ny, int(subtask))
        tally("completion", their_done == ours_done, {**where, "theirs": their_done, "ours": ours_done})
        if their_done and ours_done:
            their_jump = np.asarray(mode.mode_transition(np.array(theirs[1]), SUBTASKS[subtask]), dtype=float)
            ours = np.asarray(LAYOUT.jump_point(nx, ny, int(subtask)))
            tally(
                "jump",
                bool(np.allclose(their_jump, ours)),
                {**where, "theirs": their_jump.tolist(), "ours": ours.tolist()},
            )
    return {"moves": moves, "seed": seed, "counts": counts, "examples": examples}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference", type=Path, required=True, help="a checkout of keyshor/rosac")
    parser.add_argument("--moves", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "differential")
    args = parser.parse_args(argv)
    result = compare(args.reference, args.moves, args.seed)
    result["command"] = "python benchmarks/diff_two_doors.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = ["# RobustTwoDoorRooms-v0 against keyshor/rosac's rooms_two_doors", "", f"`{result['command']}`", ""]
    lines += ["| rule | moves compared | mismatches |", "|---|---|---|"]
    for key, count in result["counts"].items():
        lines.append(f"| {key} | {count['compared']} | {count['mismatches']} |")
    for key, found in result["examples"].items():
        if found:
            lines += ["", f"{key} mismatches (first {len(found)}):", ""] + [f"- {example}" for example in found]
    report = "\n".join(lines) + "\n"
    print(report)
    write_report(args.out, result, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
