"""``RobustPickPlace-v0``: a Fetch arm stacking cubes into a tower, one subtask per phase of each cube's move.

A benchmark the authors built and never published (keyshor/rosac, ``hybrid_gym/envs/pick_place/``:
``mode.py`` holds the modes, their goals, rewards and resets; ``transition.py`` the guards and jumps;
``hybrid_env.py`` how the modes compose; trained there by ``test/pick_place/cegrl.py``). Their code runs
on gym 0.x, ``mujoco_py`` and ``gym.envs.robotics``; this one on the ``mujoco`` package, with the Fetch
robot, table and meshes of Gymnasium-Robotics (its ``envs/assets/fetch/pick_and_place.xml``, read as
files: Gymnasium-Robotics' own Fetch envs are not used) and three cubes added to that model here.
Install with ``pip install robust-options[mujoco]``.

Scene: the Fetch arm (its gripper driven through a mocap weld, as Fetch's envs do) above a table, with
``num_objects`` (3) cubes of side 5 cm. A *tower* is a set of cubes stacked at ``tower_position``; the
``h``-th cube of a tower of height ``h`` rests at height ``TABLE_HEIGHT + h * 0.05``.

Subtasks (index order as the authors' ``make_pick_place_model`` lists its modes, their names), for each
cube ``i`` in turn: ``MOVE_WITHOUT_OBJ_i`` (go 5 cm above cube ``i``, fingers open), ``PICK_OBJ_PT1_i``
(descend onto it, fingers open), ``PICK_OBJ_PT2_i`` (close the fingers on it), ``PICK_OBJ_PT3_i`` (lift
it 5 cm), ``PLACE_OBJ_PT1_i`` (lower it 5 cm above the tower's free slot), ``PLACE_OBJ_PT2_i`` (open the
fingers and rise 5 cm), ``MOVE_WITH_OBJ_i`` (carry it 10 cm above the tower's free slot): 21 subtasks.
(``cegrl.py`` builds the variant with one ``MOVE_WITH_OBJ_h{j}_i`` per tower height ``j``, whose guard
depends on the tower's height; the contract's successors are fixed, so it is not offered.)

Successors (their transitions): ``MOVE_WITHOUT_OBJ_i -> PICK_OBJ_PT1_i -> PICK_OBJ_PT2_i ->
PICK_OBJ_PT3_i -> MOVE_WITH_OBJ_i -> PLACE_OBJ_PT1_i -> PLACE_OBJ_PT2_i -> MOVE_WITHOUT_OBJ_k`` for every
cube ``k`` (the adversary picks which cube comes next).

Goal of a subtask: an 8-vector ``(arm position, two finger positions, cube i's position)`` fixed when
the subtask is entered (their ``make_goal_dict``), from the positions then; with ``top`` the tower's
free slot ``(tower_position, TABLE_HEIGHT + |tower| * 0.05)`` and ``o`` the length 0.05:

==================  =====================  =======  ============================
subtask             arm                    fingers  cube ``i``
==================  =====================  =======  ============================
MOVE_WITHOUT_OBJ    cube + (0, 0, o)       o, o     where it is
PICK_OBJ_PT1        cube                   o, o     where it is
PICK_OBJ_PT2        cube                   o/2      where it is
PICK_OBJ_PT3        arm + (0, 0, o)        o/2      arm + (0, 0, o)
MOVE_WITH_OBJ       top + (0, 0, 2 o)      o/2      top + (0, 0, 2 o)
PLACE_OBJ_PT1       top + (0, 0, o)        o/2      top + (0, 0, o)
PLACE_OBJ_PT2       cube + (0, 0, o)       o, o     where it is
==================  =====================  =======  ============================

Every other cube's goal is where it is on entry.

Spaces: action ``Box(-1, 1, (4,))``: the gripper's displacement ``a[:3] * 0.05`` m (the mocap target,
reset to the gripper first, as Fetch) and the fingers' position-servo offset ``a[3]`` (both fingers).
Observation ``Dict(observation=Box(-inf, inf, (16,), float32), subtask=Discrete(21))``: the achieved
goal (the 8-vector now) then the desired goal (their flattened ``achieved_goal``, ``desired_goal``; their
``observation`` entry is empty).

Rules of a step in subtask ``sigma`` about cube ``i`` (their dense reward, ``cegrl.py``'s setting),
``d`` the distance between the achieved and the desired goal after the step:

* crash (unsafe): a cube of the tower 2 cm or more from its goal (their ``is_safe``); the episode
  terminates;
* reward ``0.02 - d``, and ``-50`` more on a crash;
* completion (their guard): cube ``i`` belongs to the tower, or ``d < 0.01`` (their
  ``distance_threshold`` in ``make_pick_place_model``); ``+10`` (B) on the completing step.

Jump into ``sigma'``: the physics is kept, the goal is recomputed for ``sigma'`` from the positions at
the jump; leaving ``PLACE_OBJ_PT2_i``, cube ``i`` joins the tower.

Start states: the authors' per-mode reset (their ``initialize_positions``): a tower of random height
``0 .. num_objects - 1`` of other cubes at ``tower_position ~ start + U[-0.15, 0.15]^2``, the other cubes
at least 10 cm from the start, the tower and each other, the gripper at the subtask's starting point
(``xy`` jittered by ``U[-0.02, 0.02]``) holding cube ``i`` in the subtasks that carry it. The first
subtask is uniformly random unless ``initial_subtask`` is given. Or ``reset(options={"initial_state":
env.hand_set_state(...)})`` (:meth:`PickPlaceEnv.hand_set_state`, any configuration).
Time limits: 20 steps per subtask (their ``max_ep_len`` and ``test_ep_len``), 400 per episode for
training (20 subtasks, their ``MAX_JUMPS``). ``gamma = 0.95`` (their SAC's).

Differences from the authors' code, and why:

* the tower grows: their ``jump`` builds the state with the placed cube added to the tower and then
  sets the target mode from the state without it (``st_inter`` is unused), so their tower never
  grows and every cube is placed on the first free slot; here leaving ``PLACE_OBJ_PT2_i`` adds cube
  ``i`` (adding it on every jump, as ``st_inter`` would, marks the cube being picked as in the tower,
  which completes its subtasks at once);
* a subtask whose cube is already in the tower has the configuration on entry as its goal (so any
  safe step completes it): theirs gives it the table's goal, which for ``PICK_OBJ_PT3``,
  ``MOVE_WITH_OBJ`` and ``PLACE_OBJ_PT1`` moves a tower cube, so that entering them is unsafe;
* safety is checked on the step's state with the subtask's goal, before the jump (the contract: a
  crash ends the step, it completes nothing); theirs checks it after the jump, with the next mode's
  goal (the positions then), which forgives a tower knocked over by the completing step; their step
  also adds the +10 of success to an unsafe step; and a completion because the cube is already in
  the tower gets the bonus B here, none in theirs (their +10 is for ``d < 0.01`` only);
* cubes are teleported at rest (their ``set_object_position`` keeps the velocity a cube had);
  randomness comes from the env's ``np_random``; the physics is MuJoCo 3+ on Gymnasium-Robotics' model
  (theirs: ``mujoco_py`` on their copy of gym's), so trajectories differ; the rules do not
  (``benchmarks/diff_pick_place.py``);
* their placing height puts the cube 5 cm above the tower's free slot (``PLACE_OBJ_PT1``), and
  ``PLACE_OBJ_PT2`` then asks the released cube to stay where it was released; both are kept as they
  are.

Rendering: ``rgb_array`` frames are a top view of the table drawn with the library's canvas (no
OpenGL needed), or, with ``renderer="mujoco"``, MuJoCo's 3-D frames from the authors' camera, which
need an OpenGL context (``MUJOCO_GL=egl`` on a headless machine: set it before mujoco is imported).

Version History:

* v0: initial version.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from robust_options._validation import positive_int
from robust_options.envs.core import Adversary, MultiTaskEnv, parse_subtask
from robust_options.envs.rendering import Canvas

try:
    import mujoco
except ModuleNotFoundError as error:  # the optional extra
    raise ModuleNotFoundError(
        "RobustPickPlace-v0 needs MuJoCo and Gymnasium-Robotics' Fetch model: pip install robust-options[mujoco]",
        name=error.name,
    ) from error

__all__ = [
    "COMPLETION_BONUS",
    "DISTANCE_THRESHOLD",
    "MODE_TYPES",
    "OBJECT_LENGTH",
    "RENDERERS",
    "TABLE_HEIGHT",
    "PickPlaceEnv",
    "PickPlaceState",
    "dense_reward",
    "fetch_assets",
    "mode_of",
    "subtask_goal",
    "top_of_tower",
    "tower_is_safe",
]

#: ``PickPlaceEnv``'s frame makers: the library's top view, or MuJoCo's renderer.
RENDERERS = ("topdown", "mujoco")

#: The mode types in the order ``make_pick_place_model`` lists one cube's modes.
MODE_TYPES = (
    "MOVE_WITHOUT_OBJ",
    "PICK_OBJ_PT1",
    "PICK_OBJ_PT2",
    "PICK_OBJ_PT3",
    "PLACE_OBJ_PT1",
    "PLACE_OBJ_PT2",
    "MOVE_WITH_OBJ",
)
OBJECT_LENGTH = 0.05  # a cube's side (their object_length)
PICK_HEIGHT_OFFSET = 0.05  # how far above a cube the gripper hovers (their pick_height_offset)
MIN_OBJECT_DISTANCE = 0.1  # between cubes off the tower at a reset (their min_obj_dist)
OBJECT_POSITION_TOLERANCE = 0.02  # a tower cube this far from its goal: unsafe (their obj_pos_tolerance)
TABLE_HEIGHT = 0.42470206262153437  # a cube's centre resting on the table (their height_offset)
UNSAFE_REWARD = -50.0  # their unsafe_reward
COMPLETION_BONUS = 10.0  # their +1e1 on success
DISTANCE_THRESHOLD = 0.01  # make_pick_place_model's distance_threshold
OBJECT_RANGE = 0.15  # their obj_range
N_SUBSTEPS = 20  # physics steps per env step (their n_substeps)
GRIPPER_EXTRA_HEIGHT = 0.2  # their gripper_extra_height
MAX_MOVE = 0.05  # metres of gripper displacement per unit of action (their pos_ctrl scale)
# Where the mocap target sits relative to the grip site it should bring there (their set_gripper_position).
_MOCAP_OFFSET = np.array([-0.0001, 0.0, 0.0203])
_GRIPPER_QUAT = np.array([1.0, 0.0, 1.0, 0.0])
_FINGERS = ("robot0:l_gripper_finger_joint", "robot0:r_gripper_finger_joint")
_OBJECT_COLORS = ((0.85, 0.25, 0.2, 1.0), (0.2, 0.55, 0.85, 1.0), (0.3, 0.75, 0.3, 1.0), (0.9, 0.7, 0.2, 1.0))
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def fetch_assets() -> Path:
    """The folder of Gymnasium-Robotics' Fetch models (found without importing ``gymnasium_robotics``).

    Raises ``ModuleNotFoundError`` naming the extra when Gymnasium-Robotics is not installed.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "RobustPickPlace-v0 needs Gymnasium-Robotics' Fetch model: pip install robust-options[mujoco]"
        )
    folder = Path(next(iter(spec.submodule_search_locations))) / "envs" / "assets" / "fetch"
    if not (folder / "pick_and_place.xml").is_file():
        raise FileNotFoundError(f"Gymnasium-Robotics is installed but {folder / 'pick_and_place.xml'} is missing")
    return folder


def _build_model(num_objects: int) -> mujoco.MjModel:
    """Gymnasium-Robotics' Fetch pick-and-place scene with ``num_objects`` coloured cubes (its object0 first)."""
    spec = mujoco.MjSpec.from_file(str(fetch_assets() / "pick_and_place.xml"))
    template = spec.body("object0")
    for i in range(num_objects):
        body = template if i == 0 else spec.worldbody.add_body(name=f"object{i}", pos=[0.025, 0.025, 0.025])
        if i > 0:
            body.add_freejoint(name=f"object{i}:joint")
            # damping as object0's joint
            body.joints[0].damping = template.joints[0].damping
            body.add_geom(
                name=f"object{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[OBJECT_LENGTH / 2] * 3,
                condim=3,
                mass=2.0,
            )
        geom = body.geoms[0]
        geom.material = ""
        geom.rgba = _OBJECT_COLORS[i % len(_OBJECT_COLORS)]
    return spec.compile()


def mode_of(subtask: int) -> tuple[str, int]:
    """``(mode type, cube)`` of a subtask index."""
    return MODE_TYPES[subtask % len(MODE_TYPES)], subtask // len(MODE_TYPES)


def top_of_tower(tower_size: int, tower_position: np.ndarray) -> np.ndarray:
    """The tower's free slot: where its next cube rests (their ``top_tower_block_pos``)."""
    return np.array([tower_position[0], tower_position[1], TABLE_HEIGHT + tower_size * OBJECT_LENGTH])


def subtask_goal(
    mode: str, cube: int, arm: np.ndarray, objects: np.ndarray, tower_size: int, tower_position: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The goal ``(arm, fingers (2,), cubes (N, 3))`` of ``mode`` about ``cube`` entered in this configuration.

    The rules of the module docstring's table (their ``make_goal_dict``).
    """
    if mode not in MODE_TYPES:
        raise ValueError(f"mode must be one of {MODE_TYPES}, got {mode!r}")
    goal_objects = np.array(objects, dtype=np.float64, copy=True)
    held = np.full(2, OBJECT_LENGTH / 2.0)
    open_fingers = np.full(2, OBJECT_LENGTH)
    lift = np.array([0.0, 0.0, PICK_HEIGHT_OFFSET])
    above = np.array([0.0, 0.0, OBJECT_LENGTH])
    top = top_of_tower(tower_size, tower_position)
    if mode == "MOVE_WITH_OBJ":
        goal_arm, fingers = top + above + lift, held
        goal_objects[cube] = goal_arm
    elif mode == "MOVE_WITHOUT_OBJ":
        goal_arm, fingers = goal_objects[cube] + lift, open_fingers
    elif mode == "PICK_OBJ_PT1":
        goal_arm, fingers = goal_objects[cube].copy(), open_fingers
    elif mode == "PICK_OBJ_PT2":
        goal_arm, fingers = goal_objects[cube].copy(), held
    elif mode == "PICK_OBJ_PT3":
        goal_arm, fingers = np.asarray(arm, dtype=np.float64) + lift, held
        goal_objects[cube] = goal_arm
    elif mode == "PLACE_OBJ_PT1":
        goal_objects[cube] = top + above
        goal_arm, fingers = goal_objects[cube].copy(), held
    else:  # PLACE_OBJ_PT2
        goal_arm, fingers = goal_objects[cube] + lift, open_fingers
    return goal_arm, fingers, goal_objects


def tower_is_safe(objects: np.ndarray, tower: frozenset[int], goal_objects: np.ndarray) -> bool:
    """Whether every cube of the tower is within 2 cm of its goal (their ``is_safe``)."""
    return all(np.linalg.norm(objects[i] - goal_objects[i]) < OBJECT_POSITION_TOLERANCE for i in tower)


def dense_reward(distance: float, safe: bool) -> float:
    """Their dense reward without the success bonus: ``0.02 - distance``, ``-50`` more when unsafe."""
    return OBJECT_POSITION_TOLERANCE - float(distance) + (0.0 if safe else UNSAFE_REWARD)


_ARRAY_FIELDS = ("physics", "arm", "fingers", "objects", "tower_position", "goal_arm", "goal_fingers", "goal_objects")


@dataclasses.dataclass(frozen=True, eq=False)
class PickPlaceState:
    """One state of :class:`PickPlaceEnv`: the physics, the tower, and the current subtask's goal.

    Attributes:
        physics: MuJoCo's integration state (``mj_getState``, ``mjSTATE_INTEGRATION``), read-only.
        arm: the grip site's position ``(3,)``.
        fingers: the two finger joints' positions ``(2,)``.
        objects: the cubes' centres ``(N, 3)``.
        tower: the cubes in the tower.
        tower_position: the tower's ``(x, y)``.
        goal_arm, goal_fingers, goal_objects: the goal fixed when the subtask was entered.
    """

    physics: np.ndarray
    arm: np.ndarray
    fingers: np.ndarray
    objects: np.ndarray
    tower: frozenset[int]
    tower_position: np.ndarray
    goal_arm: np.ndarray
    goal_fingers: np.ndarray
    goal_objects: np.ndarray

    def __eq__(self, other: object) -> bool:
        """Equal when every field is (the arrays element by element)."""
        if not isinstance(other, PickPlaceState):
            return NotImplemented
        return self.tower == other.tower and all(
            np.array_equal(getattr(self, name), getattr(other, name)) for name in _ARRAY_FIELDS
        )

    # Array-valued: states are compared, never hashed.
    __hash__ = None  # type: ignore[assignment]

    def achieved(self, cube: int) -> np.ndarray:
        """The achieved goal: arm, fingers, and ``cube``'s position (8,)."""
        return np.concatenate([self.arm, self.fingers, self.objects[cube]])

    def desired(self, cube: int) -> np.ndarray:
        """The desired goal: the goal's arm, fingers, and ``cube``'s goal position (8,)."""
        return np.concatenate([self.goal_arm, self.goal_fingers, self.goal_objects[cube]])

    def with_goal(self, mode: str, cube: int, tower: frozenset[int] | None = None) -> PickPlaceState:
        """This configuration entering ``mode`` about ``cube`` (with ``tower`` instead of its own if given)."""
        tower = self.tower if tower is None else frozenset(tower)
        if cube in tower:
            # Nothing to do (the subtask is complete after any safe step): the goal is where things are.
            goal = (self.arm, self.fingers, self.objects)
        else:
            goal = subtask_goal(mode, cube, self.arm, self.objects, len(tower), self.tower_position)
        goal_arm, goal_fingers, goal_objects = _frozen(*goal)
        return dataclasses.replace(
            self, tower=tower, goal_arm=goal_arm, goal_fingers=goal_fingers, goal_objects=goal_objects
        )


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    out = []
    for array in arrays:
        copy = np.array(array, dtype=np.float64, copy=True)
        copy.setflags(write=False)
        out.append(copy)
    return tuple(out)


class PickPlaceEnv(MultiTaskEnv[PickPlaceState]):
    """The authors' Fetch pick-and-place as a multi-task env; see the module docstring.

    Args:
        num_objects: cubes on the table (their 3; 1 to 4).
        distance_threshold: a subtask completes when the achieved goal is this close to the desired one.
        subtask_time_limit: steps allowed per subtask.
        max_episode_steps: steps allowed per episode (``None``: no cap).
        initial_subtask: the first subtask (name or index), ``None`` for a uniformly random one.
        adversary: who picks the next cube after a placement (default: uniform random).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        width: frame width in pixels.
        height: frame height in pixels.
        renderer: ``"topdown"`` (the library's canvas, no OpenGL) or ``"mujoco"`` (MuJoCo's renderer;
            needs an OpenGL context: an OpenGL failure inside MuJoCo can abort the process, so it is
            asked for, never tried).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 25}

    def __init__(
        self,
        num_objects: int = 3,
        distance_threshold: float = DISTANCE_THRESHOLD,
        subtask_time_limit: int | None = 20,
        max_episode_steps: int | None = 400,
        initial_subtask: int | str | None = None,
        adversary: Adversary | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
        renderer: str = "topdown",
    ) -> None:
        if renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
        self.renderer = renderer
        self.num_objects = positive_int(num_objects, "num_objects")
        if self.num_objects > len(_OBJECT_COLORS):
            raise ValueError(f"num_objects must be between 1 and {len(_OBJECT_COLORS)}, got {num_objects}")
        if isinstance(distance_threshold, bool) or not isinstance(distance_threshold, (int, float, np.floating)):
            raise TypeError(f"distance_threshold must be a number, got {type(distance_threshold).__name__}")
        if not (np.isfinite(distance_threshold) and distance_threshold > 0):
            raise ValueError(f"distance_threshold must be positive and finite, got {distance_threshold}")
        self.distance_threshold = float(distance_threshold)
        self.width = positive_int(width, "width")
        self.height = positive_int(height, "height")
        names = tuple(f"{mode}_{i}" for i in range(self.num_objects) for mode in MODE_TYPES)
        k = len(names)
        successors = np.zeros((k, k), dtype=bool)
        stride = len(MODE_TYPES)
        # One cube's modes in the order their transitions chain them.
        chain = (*MODE_TYPES[:4], "MOVE_WITH_OBJ", "PLACE_OBJ_PT1", "PLACE_OBJ_PT2")
        for i in range(self.num_objects):
            for before, after in itertools.pairwise(chain):
                successors[i * stride + MODE_TYPES.index(before), i * stride + MODE_TYPES.index(after)] = True
            for j in range(self.num_objects):
                successors[i * stride + MODE_TYPES.index("PLACE_OBJ_PT2"), j * stride] = True
        super().__init__(
            observation_space=spaces.Box(-np.inf, np.inf, (16,), np.float32),
            action_space=spaces.Box(-1.0, 1.0, (4,), np.float32),
            subtasks=names,
            completion_bonus=COMPLETION_BONUS,
            gamma=0.95,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            successors=successors,
            adversary=adversary,
            render_mode=render_mode,
        )
        self.model = _build_model(self.num_objects)
        self.data = mujoco.MjData(self.model)
        self._loaded: PickPlaceState | None = None
        self._renderer: Any = None
        m = self.model
        self._grip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        self._gripper_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0:gripper_link")
        finger_joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name) for name in _FINGERS]
        self._finger_qpos = np.array([m.jnt_qposadr[j] for j in finger_joints])
        self._finger_dof = np.array([m.jnt_dofadr[j] for j in finger_joints])
        self._finger_actuators = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in _FINGERS])
        object_joints = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"object{i}:joint") for i in range(self.num_objects)
        ]
        self._object_qpos = np.array([m.jnt_qposadr[j] for j in object_joints])
        self._object_dof = np.array([m.jnt_dofadr[j] for j in object_joints])
        self._setup()

    # ---------------------------------------------------------------- physics
    def _setup(self) -> None:
        """The start of every reset: the robot's initial pose and the gripper above the table (their ``_env_setup``)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        for name, value in (("robot0:slide0", 0.405), ("robot0:slide1", 0.48), ("robot0:slide2", 0.0)):
            d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = value
        # Park the cubes apart, off the table (theirs start them in one place, where they collide).
        for i in range(self.num_objects):
            self._put_object(i, np.array([1.25 + 0.1 * i, 1.3, 0.03]))
        # The weld holds the gripper exactly at the mocap body (Fetch's reset_mocap_welds).
        for e in range(m.neq):
            if m.eq_type[e] == mujoco.mjtEq.mjEQ_WELD:
                m.eq_data[e, 3:10] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
        mujoco.mj_forward(m, d)
        target = np.array([-0.498, 0.005, -0.431 + GRIPPER_EXTRA_HEIGHT]) + d.site_xpos[self._grip_site]
        d.mocap_pos[0] = target
        d.mocap_quat[0] = _GRIPPER_QUAT
        self._simulate(10)
        self.initial_gripper_position = d.site_xpos[self._grip_site].copy()
        self._base_physics = self._physics()

    def _physics(self) -> np.ndarray:
        size = mujoco.mj_stateSize(self.model, _STATE_SPEC)
        physics = np.empty(size)
        mujoco.mj_getState(self.model, self.data, physics, _STATE_SPEC)
        physics.setflags(write=False)
        return physics

    def _restore(self, physics: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, np.asarray(physics), _STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)

    def _simulate(self, env_steps: int) -> None:
        """``env_steps`` times ``N_SUBSTEPS`` physics steps (one of their ``sim.step()`` each)."""
        for _ in range(env_steps * N_SUBSTEPS):
            mujoco.mj_step(self.model, self.data)

    def _put_object(self, i: int, position: np.ndarray) -> None:
        """Teleport cube ``i`` to ``position``, upright and at rest."""
        q = self._object_qpos[i]
        self.data.qpos[q : q + 7] = (*position, 1.0, 0.0, 0.0, 0.0)
        self.data.qvel[self._object_dof[i] : self._object_dof[i] + 6] = 0.0

    def _set_fingers(self, fingers: np.ndarray) -> None:
        self.data.qpos[self._finger_qpos] = fingers
        self.data.qvel[self._finger_dof] = 0.0

    def _move_gripper(self, target: np.ndarray, corrections: int = 0) -> None:
        """Bring the grip site to ``target`` through the mocap (their ``set_gripper_position``; ``corrections``
        more rounds move the mocap by the remaining error, for hand-set states)."""
        d = self.data
        d.mocap_pos[0] = np.asarray(target) + _MOCAP_OFFSET
        d.mocap_quat[0] = _GRIPPER_QUAT
        self._simulate(10)
        for _ in range(corrections):
            d.mocap_pos[0] += np.asarray(target) - d.site_xpos[self._grip_site]
            self._simulate(10)
        mujoco.mj_forward(self.model, d)

    def _apply_action(self, action: np.ndarray) -> None:
        """The action as Fetch's envs apply it: the mocap at the gripper plus the displacement, the fingers' servo."""
        m, d = self.model, self.data
        # The mocap first follows the gripper (Fetch's reset_mocap2body_xpos), then moves.
        d.mocap_pos[0] = d.xpos[self._gripper_body] + action[:3] * MAX_MOVE
        d.mocap_quat[0] = d.xquat[self._gripper_body] + _GRIPPER_QUAT
        # Position servos (affine bias): the target is the finger's position plus the action.
        ctrl = d.qpos[self._finger_qpos] + action[3]
        low, high = m.actuator_ctrlrange[self._finger_actuators].T
        d.ctrl[self._finger_actuators] = np.clip(ctrl, low, high)

    def _capture(
        self, tower: frozenset[int], tower_position: np.ndarray, goal: tuple[np.ndarray, ...] | None
    ) -> PickPlaceState:
        """The state of the loaded physics, with ``tower`` and ``goal`` (``None``: a zero placeholder)."""
        d = self.data
        arm = d.site_xpos[self._grip_site]
        fingers = d.qpos[self._finger_qpos]
        objects = np.stack([d.qpos[q : q + 3] for q in self._object_qpos])
        if goal is None:
            goal = (np.zeros(3), np.zeros(2), np.zeros((self.num_objects, 3)))
        arm, fingers, objects, tower_position, goal_arm, goal_fingers, goal_objects = _frozen(
            arm, fingers, objects, tower_position, *goal
        )
        state = PickPlaceState(
            self._physics(),
            arm,
            fingers,
            objects,
            frozenset(tower),
            tower_position,
            goal_arm,
            goal_fingers,
            goal_objects,
        )
        self._loaded = state
        return state

    def _load(self, state: PickPlaceState) -> None:
        # Jump candidates share their physics: a state entered from the loaded one needs no restore.
        if self._loaded is None or self._loaded.physics is not state.physics:
            self._restore(state.physics)
        self._loaded = state

    # ---------------------------------------------------------------- states
    def _initialize(self, subtask: int, tower_height: int) -> PickPlaceState:
        """Their per-mode reset (``initialize_positions``), drawn from ``self.np_random``."""
        mode, cube = mode_of(subtask)
        rng = self.np_random
        self._restore(self._base_physics)
        start = self.initial_gripper_position
        others = np.array([i for i in range(self.num_objects) if i != cube], dtype=int)
        tower_position = start[:2] + rng.uniform(-OBJECT_RANGE, OBJECT_RANGE, size=2)
        order = rng.permutation(others)
        tower_cubes, loose = order[:tower_height], [cube, *order[tower_height:].tolist()]
        objects = np.empty((self.num_objects, 3))
        objects[:, :2] = start[:2]
        objects[:, 2] = TABLE_HEIGHT
        for level, i in enumerate(tower_cubes):
            objects[i, :2] = tower_position + rng.uniform(-0.1 * OBJECT_LENGTH, 0.1 * OBJECT_LENGTH, size=2)
            objects[i, 2] += level * OBJECT_LENGTH
        for n, i in enumerate(loose):
            placed = objects[loose[:n], :2]
            while (
                np.linalg.norm(objects[i, :2] - start[:2]) < MIN_OBJECT_DISTANCE
                or np.linalg.norm(objects[i, :2] - tower_position) < MIN_OBJECT_DISTANCE
                or np.any(np.linalg.norm(objects[i, :2] - placed, axis=1) < MIN_OBJECT_DISTANCE)
            ):
                objects[i, :2] = start[:2] + rng.uniform(-OBJECT_RANGE, OBJECT_RANGE, size=2)
        tower = frozenset(int(i) for i in tower_cubes)
        top = top_of_tower(len(tower), tower_position)
        lift = np.array([0.0, 0.0, PICK_HEIGHT_OFFSET])
        if mode in ("PICK_OBJ_PT1", "MOVE_WITH_OBJ"):
            target = objects[cube] + lift
        elif mode in ("PICK_OBJ_PT2", "PICK_OBJ_PT3"):
            target = objects[cube].copy()
        elif mode in ("PLACE_OBJ_PT1", "MOVE_WITHOUT_OBJ"):
            target = top + np.array([0.0, 0.0, OBJECT_LENGTH]) + lift
        else:  # PLACE_OBJ_PT2
            target = top + np.array([0.0, 0.0, OBJECT_LENGTH])
        target[:2] += rng.uniform(-2 * self.distance_threshold, 2 * self.distance_threshold, size=2)
        self._move_gripper(target)
        for i in range(self.num_objects):
            self._put_object(i, objects[i])
        self._simulate(5)
        mujoco.mj_forward(self.model, self.data)
        self._set_fingers(np.full(2, OBJECT_LENGTH))
        if mode in ("PLACE_OBJ_PT1", "PLACE_OBJ_PT2", "MOVE_WITH_OBJ", "PICK_OBJ_PT2", "PICK_OBJ_PT3"):
            # Put the cube in the gripper and close the fingers on it.
            for _ in range(3):
                mujoco.mj_forward(self.model, self.data)
                self._put_object(cube, self.data.site_xpos[self._grip_site].copy())
                self._raw_step(np.array([0.0, 0.0, 0.0, -1.0]))
        if mode == "PICK_OBJ_PT2":
            for _ in range(3):  # fingers apart around the cube
                self._raw_step(np.array([0.0, 0.0, 0.0, 1.0]))
            self._set_fingers(np.full(2, OBJECT_LENGTH))
        self._simulate(5)
        mujoco.mj_forward(self.model, self.data)
        state = self._capture(tower, tower_position, None)
        return self._entered(state, subtask)

    def _raw_step(self, action: np.ndarray) -> None:
        self._apply_action(action)
        self._simulate(1)

    def _entered(self, state: PickPlaceState, subtask: int, tower: frozenset[int] | None = None) -> PickPlaceState:
        mode, cube = mode_of(subtask)
        entered = state.with_goal(mode, cube, tower)
        if self._loaded is state:
            self._loaded = entered  # same physics
        return entered

    def hand_set_state(
        self,
        subtask: int | str,
        arm: Any,
        fingers: Any,
        objects: Any,
        tower: Any = (),
        tower_position: Any = None,
        goals_from: PickPlaceState | None = None,
    ) -> PickPlaceState:
        """A state set by hand: the grip site brought to ``arm``, fingers and cubes put exactly where given.

        The goal is ``subtask``'s for this configuration (as on entering it), or ``goals_from``'s goal.
        ``tower`` names the cubes of the tower, ``tower_position`` its ``(x, y)`` (default: the first
        tower cube's, else the start's). The result passes ``reset(options={"initial_state": ...})``.
        """
        index = parse_subtask(subtask, self.subtasks)
        arm = self._array(arm, "arm", (3,))
        fingers = self._array(fingers, "fingers", (2,))
        objects = self._array(objects, "objects", (self.num_objects, 3))
        tower = self._tower(tower)
        if tower_position is None:
            tower_position = objects[min(tower), :2] if tower else self.initial_gripper_position[:2]
        tower_position = self._array(tower_position, "tower_position", (2,))
        self._restore(self._base_physics)
        for i in range(self.num_objects):  # out of the arm's way while it moves
            self._put_object(i, np.array([1.25 + 0.1 * i, 1.3, 0.03]))
        self._move_gripper(arm, corrections=3)
        for i in range(self.num_objects):
            self._put_object(i, objects[i])
        self._set_fingers(fingers)
        self.data.ctrl[self._finger_actuators] = fingers
        mujoco.mj_forward(self.model, self.data)
        if goals_from is not None:
            return self._capture(
                tower, tower_position, (goals_from.goal_arm, goals_from.goal_fingers, goals_from.goal_objects)
            )
        return self._entered(self._capture(tower, tower_position, None), index)

    def _array(self, value: Any, name: str, shape: tuple[int, ...]) -> np.ndarray:
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be numbers of shape {shape}, got {value!r}") from None
        if array.shape != shape or not np.isfinite(array).all():
            raise ValueError(f"{name} must be finite numbers of shape {shape}, got {value!r}")
        return array

    def _tower(self, tower: Any) -> frozenset[int]:
        try:
            cubes = frozenset(int(i) for i in tower)
        except (TypeError, ValueError):
            raise TypeError(f"tower must be a collection of cube indices, got {tower!r}") from None
        if any(not 0 <= i < self.num_objects for i in cubes):
            raise ValueError(f"tower: cube indices lie in [0, {self.num_objects}), got {sorted(cubes)}")
        return cubes

    # ---------------------------------------------------------------- the contract's hooks
    def _sample_initial_state(self, subtask: int) -> PickPlaceState:
        return self._initialize(subtask, int(self.np_random.integers(self.num_objects)))

    def sample_naive_initial_state(self, subtask: int) -> PickPlaceState:
        """NAIVE's hand-chosen start distribution: the authors' per-mode reset (as the env's own)."""
        return self._sample_initial_state(subtask)

    def _check_initial_state(self, state: Any, subtask: int) -> PickPlaceState:
        if not isinstance(state, PickPlaceState):
            raise ValueError(
                "initial_state must be a PickPlaceState (from env.hand_set_state or a step), "
                f"got {type(state).__name__}"
            )
        size = mujoco.mj_stateSize(self.model, _STATE_SPEC)
        if state.physics.shape != (size,) or state.objects.shape != (self.num_objects, 3):
            raise ValueError(f"initial_state belongs to a model with another number of cubes than {self.num_objects}")
        self._tower(state.tower)
        return state

    def _transition(self, state: PickPlaceState, action: Any, subtask: int) -> tuple[PickPlaceState, float, bool]:
        self._load(state)
        self._apply_action(np.asarray(action, dtype=np.float64))
        self._simulate(1)
        goal = (state.goal_arm, state.goal_fingers, state.goal_objects)
        after = self._capture(state.tower, state.tower_position, goal)
        _, cube = mode_of(subtask)
        safe = tower_is_safe(after.objects, after.tower, after.goal_objects)
        distance = float(np.linalg.norm(after.achieved(cube) - after.desired(cube)))
        return after, dense_reward(distance, safe), not safe

    def _is_complete(self, state: PickPlaceState, subtask: int) -> bool:
        _, cube = mode_of(subtask)
        if cube in state.tower:
            return True
        return bool(np.linalg.norm(state.achieved(cube) - state.desired(cube)) < self.distance_threshold)

    def is_final(self, state: PickPlaceState, subtask: int | str) -> bool:
        """Whether ``state`` lies in the final set of ``subtask`` (cube in the tower, or the goal reached)."""
        return self._is_complete(state, parse_subtask(subtask, self.subtasks))

    def _jump(self, state: PickPlaceState, completed: int, next_subtask: int) -> PickPlaceState:
        mode, cube = mode_of(completed)
        tower = state.tower | {cube} if mode == "PLACE_OBJ_PT2" else state.tower
        return self._entered(state, next_subtask, tower)

    def _observe(self, state: PickPlaceState, subtask: int) -> np.ndarray:
        _, cube = mode_of(subtask)
        return np.concatenate([state.achieved(cube), state.desired(cube)]).astype(np.float32)

    def completing_moves(self, subtask: int) -> list[tuple[PickPlaceState, Any]]:
        """A state with the subtask's cube on the tower and the arm at rest above: a still action completes it."""
        _, cube = mode_of(subtask)
        start = self.initial_gripper_position
        objects = np.empty((self.num_objects, 3))
        for i in range(self.num_objects):
            objects[i] = (start[0] - 0.12 + 0.12 * i, start[1] + 0.12, TABLE_HEIGHT)
        objects[cube] = (start[0], start[1] - 0.12, TABLE_HEIGHT)
        state = self.hand_set_state(subtask, start, np.full(2, OBJECT_LENGTH), objects, tower=(cube,))
        return [(state, np.zeros(4, dtype=np.float32))]

    # ---------------------------------------------------------------- rendering
    def _draw(self) -> np.ndarray:
        assert self.state is not None
        if self.renderer == "topdown":
            return self._top_view()
        self._load(self.state)
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        camera = mujoco.MjvCamera()
        camera.lookat[:] = self.data.xpos[self._gripper_body]
        camera.distance, camera.azimuth, camera.elevation = 2.5, 132.0, -14.0  # their _viewer_setup
        self._renderer.update_scene(self.data, camera)
        return np.asarray(self._renderer.render(), dtype=np.uint8).copy()

    def _top_view(self) -> np.ndarray:
        """A top view of the table (the library's canvas), sized ``width x height``."""
        assert self.state is not None
        state = self.state
        cx, cy = 1.3, 0.75
        half_x = 0.35 * self.width / self.height
        canvas = Canvas((cx - half_x, cx + half_x, cy - 0.35, cy + 0.35), size=self.width, background=(235, 235, 235))
        canvas.fill_rect(1.05, 0.4, 1.55, 1.1, (250, 250, 250))
        x, y = state.tower_position
        canvas.fill_rect(x - 0.03, y - 0.03, x + 0.03, y + 0.03, (200, 200, 120))
        half = OBJECT_LENGTH / 2
        for i, (ox, oy, _) in enumerate(state.objects):
            color = tuple(int(255 * c) for c in _OBJECT_COLORS[i % len(_OBJECT_COLORS)][:3])
            canvas.fill_rect(ox - half, oy - half, ox + half, oy + half, color)  # type: ignore[arg-type]
        canvas.circle(state.arm[:2], 0.015, (30, 30, 30))
        canvas.circle(state.goal_arm[:2], 0.008, (220, 40, 40))
        canvas.text((cx - half_x + 0.02, cy + 0.33), self.subtasks[self.current_subtask], (0, 0, 0))
        frame = canvas.image
        out = np.zeros((self.height, self.width, 3), dtype=np.uint8)
        h, w = min(self.height, frame.shape[0]), min(self.width, frame.shape[1])
        out[:h, :w] = frame[:h, :w]
        return out

    def close(self) -> None:
        """Free the renderer and close the human-mode window."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
