"""RobustPickPlace-v0 against the authors' code, rule by rule, on sampled configurations.

The authors' ``hybrid_gym/envs/pick_place/mode.py`` and ``transition.py`` (keyshor/rosac) are imported
from a local checkout (``--reference`` or ``ROSAC_REFERENCE``: the folder holding ``hybrid_gym/``) with
``gym``, ``gym.envs.robotics``, ``mujoco_py`` and ``hybrid_gym.model`` stubbed; nothing of them is
copied here. Their physics cannot run, so no trajectory is compared: their ``MultiObjectEnv`` reads the
positions of a configuration from a stub simulator, ours from a :class:`PickPlaceState` holding the
same numbers, and the rules are compared on it (physics versions differ: rules, not trajectories).

Each sample draws a subtask (mode and cube), a tower (a random set of cubes, sometimes with the
subtask's own cube), cubes on the table and stacked, an arm and fingers, enters the subtask there
(its goal), then moves everything by a random amount of noise (none, 3 mm, 1 cm or 3 cm, so that
completions, failures, safe and unsafe towers all occur), and compares:

* ``goal``: their ``make_goal_dict`` (arm, fingers, every cube) against the goal ours gives on entry;
* ``observation``: their flattened ``achieved_goal`` and ``desired_goal`` against our observation;
* ``success``: their ``_is_success`` against ours (distance below 0.01);
* ``safety``: their ``is_safe`` against ours;
* ``completion``: their transitions' ``guard`` against our final set;
* ``reward``: their dense ``compute_reward`` against our step's reward (completion bonus included);
* ``jump``: their ``jump`` into every successor (the goal it samples) against ours.

A mismatch is *explained* when it is one of the module docstring's differences of
:mod:`robust_options.envs.pick_place`, checked by recomputing theirs with that one thing changed:
``tower cube`` (the subtask's cube is in the tower: ours keeps everything where it is),
``tower grows`` (leaving ``PLACE_OBJ_PT2``: their jump with the cube added to the tower gives ours),
``crash bonus`` (an unsafe step that also succeeds: theirs adds +10) and ``skip bonus`` (a completion
because the cube is in the tower: ours adds B).

    ROSAC_REFERENCE=/tmp/rosac_ref python benchmarks/diff_pick_place.py --samples 20000
"""

from __future__ import annotations

import argparse
import os
import sys
import types
from collections import Counter
from pathlib import Path
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np

from robust_options._io import write_report
from robust_options.envs.pick_place import (
    COMPLETION_BONUS,
    OBJECT_LENGTH,
    TABLE_HEIGHT,
    PickPlaceEnv,
    PickPlaceState,
    dense_reward,
    mode_of,
    tower_is_safe,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _reference import load_module

RULES = ("goal", "observation", "success", "safety", "completion", "reward", "jump")
RESULTS = Path(__file__).resolve().parent / "results" / "suite" / "pick_place"
NOISE = (0.0, 0.003, 0.01, 0.03)


def load_reference(reference: Path) -> tuple[Any, Any]:
    """The authors' ``pick_place.mode`` and ``pick_place.transition`` modules, their imports stubbed."""
    state = TypeVar("state")

    class Mode(Generic[state]):
        def __init__(self, name: str, action_space: Any, observation_space: Any) -> None:
            self.name, self.action_space, self.observation_space = name, action_space, observation_space

    class Transition:
        def __init__(self, source: str, targets: Any) -> None:
            self.source, self.targets = source, list(targets)

    class RobotEnv:  # their MultiObjectEnv's base; never constructed here
        pass

    gym = types.ModuleType("gym")
    gym.spaces = types.SimpleNamespace()  # type: ignore[attr-defined]
    robotics = types.ModuleType("gym.envs.robotics")
    robotics.rotations = types.SimpleNamespace(mat2euler=lambda matrix: np.zeros(3))  # type: ignore[attr-defined]
    robotics.robot_env = types.SimpleNamespace(RobotEnv=RobotEnv)  # type: ignore[attr-defined]
    robotics.utils = types.SimpleNamespace(robot_get_obs=lambda sim: (sim.robot_qpos(), np.zeros(2)))  # type: ignore[attr-defined]
    mujoco_py = types.ModuleType("mujoco_py")
    mujoco_py.MjSimState = object  # type: ignore[attr-defined]
    model = types.ModuleType("hybrid_gym.model")
    model.Mode, model.Transition = Mode, Transition  # type: ignore[attr-defined]
    stubs = {
        "gym": gym,
        "gym.envs": types.ModuleType("gym.envs"),
        "gym.envs.robotics": robotics,
        "mujoco_py": mujoco_py,
        "hybrid_gym": types.ModuleType("hybrid_gym"),
        "hybrid_gym.model": model,
        "hybrid_gym.envs": types.ModuleType("hybrid_gym.envs"),
        "hybrid_gym.envs.pick_place": types.ModuleType("hybrid_gym.envs.pick_place"),
    }
    folder = reference / "hybrid_gym" / "envs" / "pick_place"
    for name in ("mode.py", "transition.py"):
        if not (folder / name).is_file():
            raise FileNotFoundError(
                f"--reference: {folder / name} does not exist (give the folder holding hybrid_gym/)"
            )
    saved = {name: sys.modules.get(name) for name in [*stubs, "hybrid_gym.envs.pick_place.mode"]}
    sys.modules.update(stubs)
    try:
        modules = []
        for name in ("mode", "transition"):
            modules.append(load_module(f"hybrid_gym.envs.pick_place.{name}", folder / f"{name}.py"))
    finally:
        for name, previous in saved.items():
            if previous is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = previous
    return modules[0], modules[1]


class StubSimulator:
    """What their ``MultiObjectEnv`` reads from ``self.sim``, answered from one configuration."""

    nsubsteps = 20
    model = types.SimpleNamespace(opt=types.SimpleNamespace(timestep=0.002))

    def __init__(self, arm: np.ndarray, fingers: np.ndarray, objects: np.ndarray) -> None:
        self.arm, self.fingers, self.objects = arm, fingers, objects
        self.data = self

    def robot_qpos(self) -> np.ndarray:
        return np.array(self.fingers)

    def get_site_xpos(self, name: str) -> np.ndarray:
        return self.arm.copy() if name == "robot0:grip" else self.objects[int(name.removeprefix("object"))].copy()

    def get_site_xmat(self, name: str) -> np.ndarray:
        return np.eye(3)

    def get_site_xvelp(self, name: str) -> np.ndarray:
        return np.zeros(3)

    get_site_xvelr = get_site_xvelp

    def get_joint_qpos(self, name: str) -> Any:
        if name == "robot0:l_gripper_finger_joint":
            return float(self.fingers[0])
        if name == "robot0:r_gripper_finger_joint":
            return float(self.fingers[1])
        cube = int(name.removeprefix("object").removesuffix(":joint"))
        return np.concatenate([self.objects[cube], [1.0, 0.0, 0.0, 0.0]])


class Theirs(NamedTuple):
    """Their ``MultiObjectEnv`` for one mode, filled with a configuration."""

    env: Any

    @classmethod
    def make(cls, mode_module: Any, mode: str, cube: int, num_objects: int, threshold: float) -> Theirs:
        env = mode_module.MultiObjectEnv.__new__(mode_module.MultiObjectEnv)
        env.num_objects, env.mode_type, env.next_obj_index = num_objects, mode_module.ModeType[mode], cube
        env.distance_threshold, env.reward_type = threshold, "dense"
        env.height_offset = mode_module.height_offset
        return cls(env)

    def load(self, state: PickPlaceState, tower: frozenset[int] | None = None) -> None:
        env = self.env
        env.sim = StubSimulator(state.arm, state.fingers, state.objects)
        env.tower_set = frozenset(state.tower if tower is None else tower)
        env.tower_pos = np.array(state.tower_position)

    def enter(self) -> None:
        """Their ``_sample_goal``: the goal of the loaded configuration."""
        self.env.goal = self.env._sample_goal()

    def set_goal(self, state: PickPlaceState) -> None:
        """Their goal set to ours (the goal fixed on entry)."""
        env = self.env
        env.goal_dict = dict(
            [("arm", state.goal_arm.copy()), ("finger", state.goal_fingers.copy())]
            + [(f"obj{i}", state.goal_objects[i].copy()) for i in range(env.num_objects)]
        )
        env.goal = env.goal_vector(env.goal_dict)


def sample(env: PickPlaceEnv, rng: np.random.Generator, base: np.ndarray) -> tuple[int, PickPlaceState, float]:
    """A subtask, the configuration it was entered in (our state, with our goal) and a noise scale."""
    n = env.num_objects
    subtask = int(rng.integers(env.num_subtasks))
    _, cube = mode_of(subtask)
    others = [i for i in range(n) if i != cube]
    tower = {i for i in others if rng.random() < 0.5}
    if rng.random() < 0.15:
        tower.add(cube)
    start = env.initial_gripper_position
    tower_position = start[:2] + rng.uniform(-0.15, 0.15, size=2)
    objects = np.empty((n, 3))
    for level, i in enumerate(sorted(tower)):
        objects[i] = (*tower_position + rng.uniform(-0.005, 0.005, size=2), TABLE_HEIGHT + level * OBJECT_LENGTH)
    for i in set(range(n)) - tower:
        objects[i] = (*start[:2] + rng.uniform(-0.15, 0.15, size=2), TABLE_HEIGHT + rng.choice([0.0, 0.05, 0.1]))
    arm = objects[cube] + rng.choice([0.0, 0.05]) * np.array([0.0, 0.0, 1.0]) + rng.normal(0.0, 0.01, size=3)
    fingers = rng.choice([OBJECT_LENGTH, OBJECT_LENGTH / 2, 0.0]) + rng.normal(0.0, 0.002, size=2)
    zeros = np.zeros(3), np.zeros(2), np.zeros((n, 3))
    state = PickPlaceState(base, arm, fingers, objects, frozenset(tower), tower_position, *zeros)
    mode, _ = mode_of(subtask)
    return subtask, state.with_goal(mode, cube), float(rng.choice(NOISE))


def moved(state: PickPlaceState, rng: np.random.Generator, scale: float) -> PickPlaceState:
    """The entered state with the arm, fingers and cubes moved by ``N(0, scale)`` (some towards the goal)."""
    toward = rng.random() < 0.5
    arm = (state.goal_arm if toward else state.arm) + rng.normal(0.0, scale, size=3)
    fingers = (state.goal_fingers if toward else state.fingers) + rng.normal(0.0, scale / 3, size=2)
    objects = (state.goal_objects if toward else state.objects) + rng.normal(0.0, scale, size=state.objects.shape)
    return PickPlaceState(
        state.physics,
        arm,
        fingers,
        objects,
        state.tower,
        state.tower_position,
        state.goal_arm,
        state.goal_fingers,
        state.goal_objects,
    )


def compare(reference: Path, samples: int = 20_000, seed: int = 0) -> dict[str, Any]:
    """Compare the rules on ``samples`` configurations; the counts per rule and the first mismatches."""
    mode_module, transition_module = load_reference(reference)
    env = PickPlaceEnv()
    rng = np.random.default_rng(seed)
    base = env._base_physics
    compared: Counter[str] = Counter()
    explained: Counter[tuple[str, str]] = Counter()
    unexplained: Counter[str] = Counter()
    examples: list[str] = []

    def check(rule: str, same: bool, why: str | None = None, detail: str = "") -> None:
        compared[rule] += 1
        if same:
            return
        if why is not None:
            explained[(rule, why)] += 1
            return
        unexplained[rule] += 1
        if len(examples) < 20:
            examples.append(f"{rule}: {detail}")

    def goals_equal(theirs: dict[str, np.ndarray], state: PickPlaceState) -> bool:
        return (
            np.allclose(theirs["arm"], state.goal_arm, atol=1e-12)
            and np.allclose(theirs["finger"], state.goal_fingers, atol=1e-12)
            and all(np.allclose(theirs[f"obj{i}"], state.goal_objects[i], atol=1e-12) for i in range(env.num_objects))
        )

    def configuration(state: PickPlaceState) -> dict[str, np.ndarray]:
        """The positions of ``state`` as a goal dict (the goal ours gives a subtask whose cube is in the tower)."""
        return dict(
            [("arm", state.arm), ("finger", state.fingers)]
            + [(f"obj{i}", state.objects[i]) for i in range(env.num_objects)]
        )

    for _ in range(samples):
        subtask, entered, scale = sample(env, rng, base)
        mode, cube = mode_of(subtask)
        in_tower = cube in entered.tower
        theirs = Theirs.make(mode_module, mode, cube, env.num_objects, env.distance_threshold)
        # goal on entry
        theirs.load(entered)
        theirs.enter()
        kept = in_tower and goals_equal(configuration(entered), entered)
        check("goal", goals_equal(theirs.env.goal_dict, entered), "tower cube" if kept else None, f"{mode}_{cube}")
        # the rules after a move
        state = moved(entered, rng, scale)
        theirs.load(state)
        theirs.set_goal(state)
        observation = theirs.env._get_obs()
        their_flat = np.concatenate([observation["achieved_goal"], observation["desired_goal"]])
        check("observation", np.array_equal(their_flat, env._observe(state, subtask)), None, f"{mode}_{cube}")
        distance = float(np.linalg.norm(state.achieved(cube) - state.desired(cube)))
        their_success = bool(theirs.env._is_success(state.achieved(cube), state.desired(cube)))
        check("success", their_success == (distance < env.distance_threshold), None, f"{mode}_{cube} d={distance}")
        safe = tower_is_safe(state.objects, state.tower, state.goal_objects)
        check("safety", bool(theirs.env.is_safe()) == safe, None, f"{mode}_{cube}")
        complete = env._is_complete(state, subtask)
        source = types.SimpleNamespace(
            name=f"{mode}_{cube}", multi_obj=theirs.env, set_state=lambda st: None, fixed_tower_height=None
        )
        target = types.SimpleNamespace(name="target", force_multi_obj=lambda: None, fixed_tower_height=None)
        transition = transition_module.PickPlaceTrans(source, target)
        check("completion", bool(transition.guard(None)) == complete, None, f"{mode}_{cube}")
        their_reward = float(theirs.env.compute_reward(state.achieved(cube), theirs.env.goal, None))
        ours = dense_reward(distance, safe) + (COMPLETION_BONUS if complete and safe else 0.0)
        why = None
        if not safe and their_success:
            why = "crash bonus"
        elif safe and complete and not their_success:
            why = "skip bonus"
        check("reward", abs(their_reward - ours) < 1e-9, why, f"{mode}_{cube}: theirs {their_reward} ours {ours}")
        # jumps from a final state into every successor
        if not complete:
            continue
        for nxt in np.flatnonzero(env.successors[subtask]):
            next_mode, next_cube = mode_of(int(nxt))
            ours_after = env._jump(state, subtask, int(nxt))
            their_target = Theirs.make(mode_module, next_mode, next_cube, env.num_objects, env.distance_threshold)

            def their_jump(
                tower: frozenset[int], target: Theirs = their_target, state: PickPlaceState = state
            ) -> dict[str, np.ndarray]:
                # their jump: the target mode set from the state (tower included), then its _sample_goal
                target.load(state, tower)
                target.enter()
                return dict(target.env.goal_dict)

            same = goals_equal(their_jump(state.tower), ours_after) and ours_after.tower == state.tower
            why = None
            if not same and next_cube in ours_after.tower and goals_equal(configuration(ours_after), ours_after):
                why = "tower cube"
            elif not same and mode == "PLACE_OBJ_PT2" and goals_equal(their_jump(ours_after.tower), ours_after):
                why = "tower grows"
            check("jump", same, why, f"{mode}_{cube} -> {next_mode}_{next_cube}")
    return {
        "samples": samples,
        "seed": seed,
        "compared": dict(compared),
        "explained": {f"{rule}: {why}": count for (rule, why), count in sorted(explained.items())},
        "mismatches": dict(unexplained),
        "unexplained": sum(unexplained.values()),
        "examples": examples,
    }


def markdown(report: dict[str, Any], command: str) -> str:
    """The report as Markdown."""
    lines = [
        "# RobustPickPlace-v0 against the authors' code",
        "",
        "Their `hybrid_gym/envs/pick_place/mode.py` and `transition.py` (keyshor/rosac), imports stubbed, on",
        f"{report['samples']} sampled configurations (seed {report['seed']}); rules, not trajectories "
        "(benchmarks/diff_pick_place.py's docstring says how).",
        "",
        f"    {command}",
        "",
        "| rule | compared | unexplained mismatches | explained |",
        "|---|---:|---:|---|",
    ]
    for rule in RULES:
        why = ", ".join(
            f"{key.split(': ', 1)[1]} {count}" for key, count in report["explained"].items() if key.startswith(rule)
        )
        lines.append(
            f"| {rule} | {report['compared'].get(rule, 0)} | {report['mismatches'].get(rule, 0)} | {why or '-'} |"
        )
    lines += [
        "",
        f"Unexplained mismatches in all: **{report['unexplained']}**.",
        "",
        "Explained: `tower cube`: the subtask's cube is in the tower, so ours keeps everything where it is as",
        "the goal (theirs would move a tower cube); `tower grows`: leaving `PLACE_OBJ_PT2`, ours adds the",
        "placed cube to the tower (their jump drops its `st_inter`): their jump with it added gives ours;",
        "`crash bonus`: theirs adds +10 to an unsafe step within 0.01 of the goal, ours never completes on a",
        "crash; `skip bonus`: ours adds B to a completion because the cube is in the tower (see",
        "`robust_options.envs.pick_place`, Differences).",
    ]
    if report["examples"]:
        lines += ["", "First mismatches:", ""] + [f"* {e}" for e in report["examples"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Run the comparison and write ``differential.json`` / ``.md``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", type=Path, default=os.environ.get("ROSAC_REFERENCE"))
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "differential")
    args = parser.parse_args(argv)
    if args.reference is None:
        parser.error("give --reference or set ROSAC_REFERENCE (the folder holding the authors' hybrid_gym/)")
    if args.samples < 1:
        parser.error("--samples must be positive")
    report = compare(args.reference, args.samples, args.seed)
    command = (
        f"ROSAC_REFERENCE=<checkout> python benchmarks/diff_pick_place.py --samples {args.samples} --seed {args.seed}"
    )
    write_report(args.out, report, markdown(report, command))
    print(markdown(report, command))


if __name__ == "__main__":
    main()
