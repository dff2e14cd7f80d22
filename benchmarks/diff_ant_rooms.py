"""RobustAntRooms-v0 against the authors' rules, on states set by hand: crashes, completions, rewards, jumps.

The authors' ``hybrid_gym/envs/ant_rooms/`` (keyshor/rosac: ``mode.py``, ``transition.py`` and
``gym_ant.py``, their copy of gym's ``Ant-v3``) is imported from a local checkout (``--reference`` or
``ROSAC_REFERENCE``, the folder holding ``hybrid_gym/``) with ``gym``, ``mujoco_py`` and
``hybrid_gym.model`` stubbed: their ``AntEnv`` runs on a stub ``MujocoEnv`` whose simulator is a
record of the state (``qpos``, ``qvel``, ``cfrc_ext``) set here. Nothing of their code is copied.
The physics versions differ (MuJoCo 2 through mujoco-py there, MuJoCo 3 here), so trajectories are
not compared: the rules are, on the same states, through their own functions:

* ``structure``: their ``ModeType`` names and order, ``ROOM_RADIUS``, ``DOOR_THICKNESS``, the time
  step (their ``ant.xml``'s ``timestep`` times their ``frame_skip``) against ours;
* ``walls``: the wall boxes of their ``ant.xml`` against :func:`~robust_options.envs.ant_rooms.wall_boxes`;
* ``start``: their ``reset`` (Ant's ``reset_model`` on the stub, then ``y -= 6``), drawing from a
  generator seeded as our env's, against our ``reset(seed=...)``;
* ``crash``: ``not is_safe(state)`` (Ant's ``is_healthy`` and their wrong-way rule) against ours;
* ``completion``: ``is_success(state)`` against ours;
* ``guard``: their transition's ``guard`` (``>= 6``) against our completion (``> 6``): they differ
  on the line itself only, which counts as explained (``on the line``);
* ``reward`` (states both call safe): ``_reward_fn(before, action, after)`` with their ``State``\\s
  from their ``get_state`` (their Ant's survive reward, contact cost and control cost) against ours
  plus the completion bonus;
* ``jump`` (completing states): their ``AntTrans.jump`` against ours. Two typos of theirs explain
  mismatches, each checked by rerunning their jump with it corrected: ``quat_mul`` (their product's
  last component adds ``k1 + t2`` for ``k1 * t2``) and ``velocity offset`` (their jump subtracts 12
  from a component of the velocity as from the position).

    python benchmarks/diff_ant_rooms.py --reference /tmp/rosac_ref --states 20000
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import types
import xml.etree.ElementTree as ElementTree
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np
from gymnasium.utils import seeding

import robust_options  # noqa: F401  (registers the envs)
from robust_options._io import write_report
from robust_options.envs import ant_rooms as ours
from robust_options.envs.ant_rooms import NQ, NV, AntRoomsEnv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _reference import load_module

RESULTS = Path(__file__).resolve().parent / "results" / "suite" / "ant_rooms"
RULES = ("structure", "walls", "start", "crash", "completion", "guard", "reward", "jump")


# ----------------------------------------------------------------------------- their code, stubbed


class _StubData:
    """What their ``AntEnv`` reads of ``sim.data``: ``qpos``, ``qvel``, ``cfrc_ext`` (14 bodies, the world's first)."""

    def __init__(self) -> None:
        self.qpos = np.zeros(NQ)
        self.qvel = np.zeros(NV)
        self.cfrc_ext = np.zeros((NQ - 1, 6))


class _OldGenerator:
    """A numpy ``Generator`` under gym 0.x's ``RandomState`` names (their Ant's ``reset_model`` calls ``randn``)."""

    def __init__(self, generator: np.random.Generator) -> None:
        self.generator = generator

    def uniform(self, low: float, high: float, size: int) -> np.ndarray:
        return self.generator.uniform(low, high, size)

    def randn(self, size: int) -> np.ndarray:
        return self.generator.standard_normal(size)


def _stub_mujoco_env(timestep: float, torso_height: float) -> type:
    """A ``MujocoEnv`` holding a state record instead of a simulator (their ``AntEnv`` subclasses it)."""

    class MujocoEnv:
        def __init__(self, model_path: str, frame_skip: int) -> None:
            self.frame_skip = frame_skip
            self.sim = types.SimpleNamespace(data=_StubData())
            # MuJoCo's qpos0 for their ant.xml: the torso at its body's position, upright, joints at 0.
            self.init_qpos = np.zeros(NQ)
            self.init_qpos[2], self.init_qpos[3] = torso_height, 1.0
            self.init_qvel = np.zeros(NV)
            self.model = types.SimpleNamespace(nq=NQ, nv=NV)
            self.np_random: Any = _OldGenerator(np.random.default_rng(0))
            self.action_space = self.observation_space = None

        @property
        def dt(self) -> float:
            return timestep * self.frame_skip

        def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
            self.sim.data.qpos = np.array(qpos, dtype=np.float64)
            self.sim.data.qvel = np.array(qvel, dtype=np.float64)

        def state_vector(self) -> np.ndarray:
            return np.concatenate([self.sim.data.qpos.flat, self.sim.data.qvel.flat])

        def get_body_com(self, name: str) -> np.ndarray:
            # The torso's centre of mass is its free joint's position in this model (checked by the tests).
            assert name == "torso"
            return self.sim.data.qpos[:3].copy()

        def reset(self) -> np.ndarray:
            return self.reset_model()

    return MujocoEnv


@contextmanager
def _stubbed(modules: dict[str, types.ModuleType]) -> Iterator[None]:
    saved = {name: sys.modules.get(name) for name in modules}
    sys.modules.update(modules)
    try:
        yield
    finally:
        for name, previous in saved.items():
            if previous is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = previous


def reference_folder(reference: Path | str | None) -> Path:
    """The checkout's folder (``reference``, else ``ROSAC_REFERENCE``); ``ValueError`` if neither names one."""
    folder = reference if reference is not None else os.environ.get("ROSAC_REFERENCE")
    if not folder:
        raise ValueError("reference: give --reference or set ROSAC_REFERENCE to the folder holding hybrid_gym/")
    path = Path(folder) / "hybrid_gym" / "envs" / "ant_rooms"
    if not (path / "mode.py").is_file():
        raise ValueError(f"reference: {path / 'mode.py'} does not exist (give the folder holding hybrid_gym/)")
    return path


def their_xml(folder: Path) -> ElementTree.Element:
    """Their ``ant.xml``'s root element."""
    return ElementTree.parse(folder / "ant.xml").getroot()


def load_reference(folder: Path) -> dict[str, types.ModuleType]:
    """Their ``gym_ant``, ``mode`` and ``transition`` modules, imports stubbed (``sys.modules`` restored after)."""
    root = their_xml(folder)
    option = root.find("option")
    timestep = float(option.get("timestep", "0.002")) if option is not None else 0.002
    torso = root.find("worldbody/body[@name='torso']")
    assert torso is not None
    torso_height = float(torso.get("pos", "0 0 0").split()[2])

    TypeVarState = TypeVar("TypeVarState")

    class Mode(Generic[TypeVarState]):
        def __init__(self, name: str, action_space: Any, observation_space: Any) -> None:
            self.name, self.action_space, self.observation_space = name, action_space, observation_space

    class Transition:
        def __init__(self, source: str, targets: list[str]) -> None:
            self.source, self.targets = source, targets

    class EzPickle:
        def __init__(*args: Any, **kwargs: Any) -> None:
            pass

    gym = types.ModuleType("gym")
    gym_utils = types.ModuleType("gym.utils")
    gym_utils.EzPickle = EzPickle  # type: ignore[attr-defined]
    gym_envs = types.ModuleType("gym.envs")
    gym_mujoco = types.ModuleType("gym.envs.mujoco")
    mujoco_env = types.ModuleType("gym.envs.mujoco.mujoco_env")
    mujoco_env.MujocoEnv = _stub_mujoco_env(timestep, torso_height)  # type: ignore[attr-defined]
    gym.utils, gym.envs, gym_envs.mujoco, gym_mujoco.mujoco_env = gym_utils, gym_envs, gym_mujoco, mujoco_env  # type: ignore[attr-defined]
    model = types.ModuleType("hybrid_gym.model")
    model.Mode, model.Transition = Mode, Transition  # type: ignore[attr-defined]
    stubs = {
        "gym": gym,
        "gym.utils": gym_utils,
        "gym.envs": gym_envs,
        "gym.envs.mujoco": gym_mujoco,
        "gym.envs.mujoco.mujoco_env": mujoco_env,
        "mujoco_py": types.ModuleType("mujoco_py"),
        "hybrid_gym": types.ModuleType("hybrid_gym"),
        "hybrid_gym.model": model,
        "hybrid_gym.envs": types.ModuleType("hybrid_gym.envs"),
        "hybrid_gym.envs.ant_rooms": types.ModuleType("hybrid_gym.envs.ant_rooms"),
    }
    names = ["gym.envs.mujoco.ant_v3", "hybrid_gym.envs.ant_rooms.mode", "hybrid_gym.envs.ant_rooms.transition"]
    with _stubbed({**stubs, **{name: types.ModuleType(name) for name in names}}):
        gym_ant = load_module("gym.envs.mujoco.ant_v3", folder / "gym_ant.py")
        mode = load_module("hybrid_gym.envs.ant_rooms.mode", folder / "mode.py")
        transition = load_module("hybrid_gym.envs.ant_rooms.transition", folder / "transition.py")
    return {"gym_ant": gym_ant, "mode": mode, "transition": transition}


def hamilton_product(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """The quaternion product their ``quat_mul`` means (``k1 * t2`` in the last component)."""
    (t1, i1, j1, k1), (t2, i2, j2, k2) = a, b
    return (
        t1 * t2 - i1 * i2 - j1 * j2 - k1 * k2,
        t1 * i2 + i1 * t2 + j1 * k2 - k1 * j2,
        t1 * j2 + j1 * t2 - i1 * k2 + k1 * i2,
        t1 * k2 + k1 * t2 + i1 * j2 - j1 * i2,
    )


# ----------------------------------------------------------------------------- states set by hand


def sample_state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A state ``(qpos, qvel, raw cfrc_ext (14, 6))``: the torso anywhere, near the rule lines a third of the time."""
    qpos = np.zeros(NQ)
    if rng.random() < 0.35:
        # Near a completion line (6) or a wall's outer face (7), in x or y, either side.
        line = rng.choice([6.0, 7.0]) * rng.choice([-1.0, 1.0]) + rng.uniform(-0.05, 0.05)
        along = rng.uniform(-3.0, 3.0)
        qpos[:2] = (line, along) if rng.random() < 0.5 else (along, line)
        if rng.random() < 0.05:
            qpos[int(rng.integers(2))] = rng.choice([-7.0, -6.0, 6.0, 7.0])  # exactly on a line
    else:
        qpos[:2] = rng.uniform(-9.0, 9.0, 2)
    qpos[2] = rng.uniform(0.25, 0.95) if rng.random() < 0.8 else rng.uniform(0.0, 1.3)
    quaternion = rng.standard_normal(4)
    qpos[3:7] = quaternion / np.linalg.norm(quaternion)
    qpos[7:] = rng.uniform(-1.2, 1.2, NQ - 7)
    qvel = 2.0 * rng.standard_normal(NV)
    if rng.random() < 0.02:
        qvel[int(rng.integers(NV))] = np.nan  # a simulation that blew up: unhealthy
    forces = np.zeros((NQ - 1, 6))
    forces[1:] = rng.uniform(-2.0, 2.0, (NQ - 2, 6)) * (rng.random((NQ - 2, 1)) < 0.3)
    return qpos, qvel, forces


# ----------------------------------------------------------------------------- the comparison


class _Tally:
    def __init__(self) -> None:
        self.counts = {rule: {"compared": 0, "mismatches": 0, "explained": 0} for rule in RULES}
        self.explanations: dict[str, dict[str, int]] = {rule: {} for rule in RULES}
        self.examples: dict[str, list[Any]] = {rule: [] for rule in RULES}

    def __call__(self, rule: str, same: bool, example: Any, explanation: str | None = None) -> None:
        count = self.counts[rule]
        count["compared"] += 1
        if same:
            return
        count["mismatches"] += 1
        if explanation is not None:
            count["explained"] += 1
            self.explanations[rule][explanation] = self.explanations[rule].get(explanation, 0) + 1
        elif len(self.examples[rule]) < 5:
            self.examples[rule].append(example)


def compare(
    reference: Path | str | None = None, states: int = 20_000, seed: int = 0, starts: int = 50
) -> dict[str, Any]:
    """Counts of agreements, mismatches and explained mismatches per rule (see the module docstring)."""
    folder = reference_folder(reference)
    modules = load_reference(folder)
    mode_module, transition = modules["mode"], modules["transition"]
    mode_types = list(mode_module.ModeType)
    modes = [mode_module.AntMode(mt) for mt in mode_types]
    transitions = [transition.AntTrans(mt) for mt in mode_types]
    tally = _Tally()

    # Structure and walls.
    names = tuple(mt.name.lower() for mt in mode_types)
    tally("structure", names == ours.ANT_ROOMS_SUBTASKS, {"theirs": names, "ours": ours.ANT_ROOMS_SUBTASKS})
    constants = (mode_module.ROOM_RADIUS, mode_module.DOOR_THICKNESS, modes[0].ant.dt)
    tally("structure", np.allclose(constants, (ours.ROOM_RADIUS, ours.DOOR_THICKNESS, ours.DT)), {"theirs": constants})
    walls = []
    for geom in their_xml(folder).findall("worldbody/geom"):
        if geom.get("name", "").startswith("wall"):
            (x, y, z), (sx, sy, sz) = (tuple(float(v) for v in geom.get(key, "").split()) for key in ("pos", "size"))
            walls.append((x - sx, x + sx, y - sy, y + sy, z - sz, z + sz))
    ours_walls = [(*row, -ours.WALL_HEIGHT, ours.WALL_HEIGHT) for row in ours.wall_boxes().tolist()]
    tally("walls", len(walls) == len(ours_walls), {"theirs": len(walls), "ours": len(ours_walls)})
    for wall in walls:
        tally("walls", any(np.allclose(wall, row) for row in ours_walls), {"theirs": wall})

    # Starts: their reset from a generator seeded as our env's.
    env = AntRoomsEnv()
    for i in range(starts):
        env.reset(seed=seed + i, options={"initial_subtask": i % 3})  # a given subtask: no draw before the state's
        mode = modes[i % 3]
        mode.ant.np_random = _OldGenerator(seeding.np_random(seed + i)[0])
        state = mode.reset()
        theirs = np.concatenate([state.qpos, mode.ant.sim.data.qvel])
        assert env.state is not None
        mine = env.state[: NQ + NV]
        same = bool(np.allclose(theirs, mine, rtol=0, atol=1e-12))
        tally("start", same, {"seed": seed + i, "theirs": theirs[:3].tolist(), "ours": mine[:3].tolist()})

    # Rules on states set by hand.
    rng = np.random.default_rng(seed)
    for _ in range(states):
        subtask = int(rng.integers(3))
        mode, trans = modes[subtask], transitions[subtask]
        qpos, qvel, raw = sample_state(rng)
        action = rng.uniform(-1.0, 1.0, 8)
        before_qpos = qpos.copy()
        before_qpos[:2] += rng.uniform(-0.3, 0.3, 2)
        ant = mode.ant
        ant.set_state(before_qpos, qvel)
        ant.sim.data.cfrc_ext = np.zeros_like(raw)
        their_before = mode.get_state(observation=np.zeros(1))
        ant.set_state(qpos, qvel)
        ant.sim.data.cfrc_ext = raw
        their_after = mode.get_state(observation=np.zeros(1), info={"reward_ctrl": -ant.control_cost(action)})
        x, y = float(qpos[0]), float(qpos[1])
        where = {
            "subtask": ours.ANT_ROOMS_SUBTASKS[subtask],
            "x": round(x, 5),
            "y": round(y, 5),
            "z": round(float(qpos[2]), 5),
        }

        their_crash = not mode.is_safe(their_after)
        alive = ours.healthy(qpos, qvel)
        our_crash = not alive or ours.wrong_way(x, y, subtask)
        tally("crash", their_crash == our_crash, {**where, "theirs": their_crash, "ours": our_crash})

        their_done = bool(mode.is_success(their_after))
        our_done = ours.completes(x, y, subtask)
        tally("completion", their_done == our_done, {**where, "theirs": their_done, "ours": our_done})
        their_guard = bool(trans.guard(their_after))
        coordinate = (y, x, -x)[subtask]  # the one that crosses the subtask's completion line
        on_line = their_guard and not our_done and coordinate == ours.COMPLETION_LINE
        tally("guard", their_guard == our_done, {**where, "theirs": their_guard}, "on the line" if on_line else None)

        if their_crash or our_crash:
            continue
        forces = np.clip(raw[1:], *ours.CONTACT_FORCE_RANGE)
        their_reward = float(mode._reward_fn(their_before, action, their_after))
        our_reward = ours.progress_reward(before_qpos[:2], qpos[:2], subtask, action, forces, alive)
        our_reward += ours.COMPLETION_BONUS if our_done else 0.0
        tally(
            "reward",
            math.isclose(their_reward, our_reward, rel_tol=1e-9, abs_tol=1e-9),
            {**where, "theirs": their_reward, "ours": our_reward},
        )

        if their_done and our_done:
            target = mode_types[int(rng.integers(3))].name
            jumped = trans.jump(target, their_after)
            our_qpos, our_qvel = ours.jump_pose(qpos, qvel, subtask)
            same = np.allclose(jumped.qpos, our_qpos, atol=1e-12) and np.allclose(jumped.qvel, our_qvel, atol=1e-12)
            explanation = None
            if not same:
                explanation = _explain_jump(transition, trans, target, their_after, our_qpos, our_qvel)
            tally(
                "jump",
                bool(same),
                {**where, "theirs": jumped.qpos[:7].tolist(), "ours": our_qpos[:7].tolist()},
                explanation,
            )
    return {
        "states": states,
        "seed": seed,
        "starts": starts,
        "counts": tally.counts,
        "explanations": tally.explanations,
        "examples": tally.examples,
    }


def _explain_jump(
    transition: types.ModuleType, trans: Any, target: str, state: Any, qpos: np.ndarray, qvel: np.ndarray
) -> str | None:
    """Which of their typos, corrected, gives our jump (``None``: neither explains it)."""
    original = transition.quat_mul
    transition.quat_mul = hamilton_product
    try:
        corrected = trans.jump(target, state)
    finally:
        transition.quat_mul = original
    typos = []
    if not np.allclose(trans.jump(target, state).qpos, corrected.qpos, atol=1e-12):
        typos.append("quat_mul")
    their_qvel = np.array(corrected.qvel)
    if trans.src_mt.name != "STRAIGHT":
        their_qvel[1] += 12.0  # their jump's "- 12.0" on the velocity, taken back
        typos.append("velocity offset")
    if np.allclose(corrected.qpos, qpos, atol=1e-12) and np.allclose(their_qvel, qvel, atol=1e-12):
        return " and ".join(typos) if typos else None
    return None


def report(result: dict[str, Any]) -> str:
    """The Markdown report of :func:`compare`'s result."""
    lines = ["# RobustAntRooms-v0 against keyshor/rosac's ant_rooms", "", f"`{result['command']}`", ""]
    lines += [
        f"{result['states']} states set by hand (seed {result['seed']}), {result['starts']} seeded starts; "
        "their code through its own functions on a stubbed simulator (see the script's docstring).",
        "",
        "| rule | compared | mismatches | explained | unexplained | explanations |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for rule, count in result["counts"].items():
        reasons = ", ".join(f"{name}: {n}" for name, n in result["explanations"][rule].items()) or ""
        found, explained = count["mismatches"], count["explained"]
        lines.append(f"| {rule} | {count['compared']} | {found} | {explained} | {found - explained} | {reasons} |")
    for rule, found in result["examples"].items():
        if found:
            lines += ["", f"{rule}: unexplained mismatches (first {len(found)}):", ""] + [f"- {e}" for e in found]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the comparison, print the report and write it (JSON and Markdown) under ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reference", type=Path, default=None, help="a checkout of keyshor/rosac (or ROSAC_REFERENCE)")
    parser.add_argument("--states", type=int, default=20_000)
    parser.add_argument("--starts", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "differential")
    args = parser.parse_args(argv)
    result = compare(args.reference, args.states, args.seed, args.starts)
    result["command"] = "python benchmarks/diff_ant_rooms.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = report(result)
    print(text)
    write_report(args.out, result, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
