"""``RobustAntRooms-v0``: MuJoCo's Ant walking through rooms and doors.

A benchmark the authors built and never published (keyshor/rosac, ``hybrid_gym/envs/ant_rooms/``:
``mode.py``, ``transition.py``, ``hybrid_env.py``, ``ant.xml``; trained there by
``test/ant_rooms/masac.py`` and ``cegrl.py``). The robot is Gymnasium's ``Ant-v5``
(:class:`gymnasium.envs.mujoco.ant_v5.AntEnv`, the ``mujoco`` package); the room is ours, built from
the constants below onto Gymnasium's ``ant.xml`` with :class:`mujoco.MjSpec` (the walls of the
authors' ``ant.xml``: the same boxes, written here once as data that the rules and the frames read too).

Geometry (metres, the room's frame; the floor is Gymnasium's 40 m plane):

* The room's interior is ``[-5, 5]^2``; its walls are 2 thick (from 5 to 7 on each side) and 5 high,
  and run out to 10 along each side. Each wall has a door of width 4 in its middle (``|x| < 2`` in the
  bottom and top walls, ``|y| < 2`` in the left and right ones). The ant collides with the walls.
* The ant enters through the bottom door: its torso starts at ``(0, -6)`` (Ant-v5's start pose
  shifted by 6 m: ``qpos = qpos0 + U(-0.1, 0.1)``, ``qvel = 0.1 N(0, 1)``, then ``y -= 6``).

Subtasks (index order, as the authors' ``ModeType``): ``straight``, ``right``, ``left``: leave by
the top, right or left door. With ``(x, y)`` the torso's position:

* final sets (their ``is_success``): straight ``y > 6``, right ``x > 6``, left ``x < -6`` (the middle
  of the door's passage), reached by a safe step;
* crash (not their ``is_safe``): the ant unhealthy (Ant's rule: a non-finite ``qpos``/``qvel``, or
  the torso's height outside ``[0.2, 1.0]``), or gone the wrong way, past the outer face of a wall
  other than the goal's: ``y < -7``; ``y > 7`` unless straight; ``x > 7`` unless right; ``x < -7``
  unless left. A crash terminates the episode; there is no crash penalty (the authors' has none).

Reward of a step in subtask ``sigma`` (their ``_reward_fn``): ``(|g - p| - |g - p'|) / dt``, the
progress speed toward the goal door's outer edge ``g`` (straight ``(0, 7)``, right ``(7, 0)``, left
``(-7, 0)``; ``p``, ``p'`` the torso before and after, ``dt = 0.05`` s), plus Ant's survive reward (1
while healthy), minus its control cost ``0.5 |a|^2`` and contact cost ``5e-4 |clip(F, -1, 1)|^2`` (``F``
the external contact forces ``cfrc_ext``); ``+100`` (B, their ``success_bonus``) on the completing step.

Jumps (their ``transition.py``): into the next room, whose bottom door is the door just taken, the
whole ant moved rigidly. straight: ``y -= 12``. left: ``(x, y) -> (y, -x - 12)``, the body turned by
-90 degrees about the vertical, the linear velocity ``(vx, vy) -> (vy, -vx)``. right: ``(x, y) -> (-y, x -
12)``, turned by +90 degrees, ``(vx, vy) -> (-vy, vx)``. The joint angles, the height and the angular
velocity (which MuJoCo expresses in the body's frame) are kept. The jump does not depend on the next
subtask.

Spaces: action ``Box(-1, 1, (8,), float32)``, Ant's eight hip and ankle torques. Observation
``Dict(observation=Box(-inf, inf, (107,), float32), subtask=Discrete(3))``: the torso's ``(x, y)``,
then Ant-v5's observation (``qpos[2:]``, ``qvel``, the clipped ``cfrc_ext`` of the 13 bodies: 105
values); ``observe_position=False`` leaves out ``(x, y)`` (105 values, as the authors' observation).

State: one float64 array of 107 values (:func:`split_state`): ``qpos`` (15), ``qvel`` (14) and the
clipped contact forces (13 x 6) that the observation and the contact cost read; the observation is
the state as float32 (from ``qpos[2]`` on without the position). ``reset(options={"initial_state":
...})`` takes a state, ``qpos`` and ``qvel`` concatenated (29 values) or a mapping with ``qpos`` and
``qvel`` (the contact forces are then MuJoCo's for that state); it refuses states that are unsafe in
the subtask, already in its final set, or with the torso inside a wall. Every step starts from
MuJoCo's data reset and the state's ``qpos`` and ``qvel`` put in, so a step is a function of the state
and the action alone (the solver's warm start is not carried from step to step), and a copied env
steps as the original.

Time limits: 500 steps per subtask (their ``time_limits``), 3000 per training episode (the
``max_ep_len`` of their ``masac.py``); ``gamma = 0.99``.

Differences from the authors' code, and why:

* Physics: MuJoCo 3 through Gymnasium's ``Ant-v5`` (theirs: ``Ant-v3`` on mujoco-py and MuJoCo 2),
  so trajectories differ; the rules above are compared on set states by
  ``benchmarks/diff_ant_rooms.py``. Ant-v5 computes the contact forces (MuJoCo 2 through mujoco-py
  left them at 0, so their contact cost and the observation's 84 force values were always 0).
* Positions are the torso's from ``qpos``, always current. Theirs lived in a dict that ``reset`` and
  the jump did not update: the first step of an episode and the first step after a jump were
  rewarded with the distance from the torso's place before the 6 m shift or the jump (a progress
  of -120 to -240), and the safety test right after a jump read the old room's coordinates.
* The jump's rotation is the rigid one ``transition.py`` means: their ``quat_mul`` adds ``k1 + t2``
  instead of ``k1 * t2`` in the product's last component (the ant is left turned by about +45
  degrees, not by -90 or +90), and their jump subtracts 12 from a component of the velocity too.
* The observation after a jump is the jumped state's (theirs kept the one from before the jump).
* Completion is tested on the step's end in the completed subtask before the jump, and only on safe
  steps (the contract); theirs jumped first and tested safety in the next mode.
* The torso's position is in the observation (``observe_position=True``), without which no
  memoryless option can tell where the doors are; ``False`` gives theirs.
* Their training scripts add 50 (``masac.py``) or 25 (``cegrl.py``) to the completion reward beside
  the mode's 100 (``ValueBasedReward``'s bonus); here B is the env's 100.
* Frames are drawn top-down with Pillow by default (no OpenGL, which headless machines may lack);
  ``renderer="mujoco"`` gives MuJoCo's 3-D frames (theirs) where an OpenGL context exists.

Version History:

* v0: initial version.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

try:  # before Gymnasium's MuJoCo envs, whose import raises an error that is not an ImportError
    import mujoco
except ImportError as error:
    raise ImportError("RobustAntRooms-v0 needs the mujoco extra: pip install 'robust-options[mujoco]'") from error

import gymnasium.envs.mujoco as gymnasium_mujoco
from gymnasium.envs.mujoco.ant_v5 import AntEnv

from robust_options._validation import positive_int
from robust_options.envs.core import Adversary, MultiTaskEnv
from robust_options.envs.rendering import Canvas

__all__ = [
    "ANT_ROOMS_SUBTASKS",
    "COMPLETION_BONUS",
    "DOOR_HALF_WIDTH",
    "DOOR_THICKNESS",
    "GOALS",
    "RENDERERS",
    "ROOM_RADIUS",
    "STATE_SIZE",
    "AntRoomsEnv",
    "build_ant_rooms_model",
    "completes",
    "healthy",
    "jump_pose",
    "progress_reward",
    "split_state",
    "wall_boxes",
    "wrong_way",
]

ANT_ROOMS_SUBTASKS = ("straight", "right", "left")
STRAIGHT, RIGHT, LEFT = range(3)

ROOM_RADIUS = 5.0  # the interior's half-width
DOOR_THICKNESS = 2.0  # the walls' thickness: a door's passage runs from 5 to 7
DOOR_HALF_WIDTH = 2.0
WALL_END = 10.0  # the walls run out to 10 along each side
WALL_HEIGHT = 5.0  # half-height of the wall boxes (centred on the floor)
COMPLETION_LINE = ROOM_RADIUS + 0.5 * DOOR_THICKNESS  # 6: the middle of a door's passage
OUTER_LINE = ROOM_RADIUS + DOOR_THICKNESS  # 7: the walls' outer faces
ROOM_SHIFT = 2.0 * COMPLETION_LINE  # 12: the next room's centre, from this one's
START_SHIFT = -COMPLETION_LINE  # the torso starts in the bottom door, 6 m below the centre
#: Each subtask's goal point (the goal door's outer edge), in index order.
GOALS = np.array([[0.0, OUTER_LINE], [OUTER_LINE, 0.0], [-OUTER_LINE, 0.0]])
GOALS.setflags(write=False)
COMPLETION_BONUS = 100.0

# Ant-v5's settings (its defaults, which are Ant-v3's the authors used), given to it explicitly.
FRAME_SKIP = 5
DT = 0.05  # seconds per step: five of the model's 0.01 s steps
CTRL_COST_WEIGHT = 0.5
CONTACT_COST_WEIGHT = 5e-4
HEALTHY_REWARD = 1.0
HEALTHY_Z_RANGE = (0.2, 1.0)
CONTACT_FORCE_RANGE = (-1.0, 1.0)
RESET_NOISE_SCALE = 0.1
NQ, NV, NBODIES = 15, 14, 13  # the ant's qpos and qvel sizes, its bodies (the world left out)
STATE_SIZE = NQ + NV + 6 * NBODIES  # a state: qpos, qvel, the clipped contact forces
TORSO_RADIUS = 0.25

# Turning the ant about the vertical by -90 and +90 degrees (unit quaternions, scalar first).
_SQRT_HALF = math.sqrt(0.5)
_TURNS = {LEFT: np.array([_SQRT_HALF, 0.0, 0.0, -_SQRT_HALF]), RIGHT: np.array([_SQRT_HALF, 0.0, 0.0, _SQRT_HALF])}

_COLORS = {
    "outside": (120, 120, 120),
    "floor": (245, 245, 245),
    "wall": (40, 40, 40),
    "straight": (150, 205, 150),
    "right": (150, 180, 230),
    "left": (240, 200, 140),
    "torso": (210, 30, 30),
    "leg": (150, 40, 40),
    "path": (40, 90, 200),
}


def split_state(state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Views of a state's ``qpos`` (15,), ``qvel`` (14,) and clipped contact forces (13, 6)."""
    state = np.asarray(state)
    if state.shape != (STATE_SIZE,):
        raise ValueError(f"state must have shape ({STATE_SIZE},), got {state.shape}")
    return state[:NQ], state[NQ : NQ + NV], state[NQ + NV :].reshape(NBODIES, 6)


# --------------------------------------------------------------------------------------------
# The rules, on plain arrays (the env and the differential script call these).
# --------------------------------------------------------------------------------------------


def wall_boxes() -> np.ndarray:
    """The eight wall boxes as rows ``(x_min, x_max, y_min, y_max)``: two pieces per wall, beside its door."""
    inner, outer, door = ROOM_RADIUS, OUTER_LINE, DOOR_HALF_WIDTH
    rows = []
    for sign in (-1.0, 1.0):
        lo, hi = sorted((sign * inner, sign * outer))
        rows += [(-WALL_END, -door, lo, hi), (door, WALL_END, lo, hi)]  # the bottom and top walls
        rows += [(lo, hi, -WALL_END, -door), (lo, hi, door, WALL_END)]  # the left and right walls
    return np.array(rows)


def completes(x: float, y: float, subtask: int) -> bool:
    """Whether a torso at ``(x, y)`` lies in the subtask's final set (the authors' ``is_success``)."""
    if subtask == STRAIGHT:
        return y > COMPLETION_LINE
    if subtask == RIGHT:
        return x > COMPLETION_LINE
    if subtask == LEFT:
        return x < -COMPLETION_LINE
    raise ValueError(f"subtask must be 0 (straight), 1 (right) or 2 (left), got {subtask!r}")


def wrong_way(x: float, y: float, subtask: int) -> bool:
    """Whether a torso at ``(x, y)`` is past the outer face of a wall other than the subtask's goal wall."""
    if subtask not in (STRAIGHT, RIGHT, LEFT):
        raise ValueError(f"subtask must be 0 (straight), 1 (right) or 2 (left), got {subtask!r}")
    return bool(
        y < -OUTER_LINE
        or (y > OUTER_LINE and subtask != STRAIGHT)
        or (x > OUTER_LINE and subtask != RIGHT)
        or (x < -OUTER_LINE and subtask != LEFT)
    )


def healthy(qpos: np.ndarray, qvel: np.ndarray) -> bool:
    """Ant's health: ``qpos`` and ``qvel`` finite and the torso's height in ``[0.2, 1.0]``."""
    low, high = HEALTHY_Z_RANGE
    return bool(np.isfinite(qpos).all() and np.isfinite(qvel).all() and low <= qpos[2] <= high)


def progress_reward(
    before: Sequence[float] | np.ndarray,
    after: Sequence[float] | np.ndarray,
    subtask: int,
    action: np.ndarray,
    forces: np.ndarray,
    alive: bool,
) -> float:
    """A step's reward without the bonus: progress speed toward the goal, survive, control and contact costs.

    ``before`` and ``after`` are the torso's ``(x, y)``, ``action`` the (clipped) torques, ``forces``
    the clipped contact forces after the step, ``alive`` whether the ant is healthy after it.
    """
    goal = GOALS[subtask]
    progress = (math.dist(tuple(before), goal) - math.dist(tuple(after), goal)) / DT
    control = CTRL_COST_WEIGHT * float(np.sum(np.square(action)))
    contact = CONTACT_COST_WEIGHT * float(np.sum(np.square(forces)))
    return progress + (HEALTHY_REWARD if alive else 0.0) - control - contact


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product ``a b`` of quaternions ``(w, x, y, z)``."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def jump_pose(qpos: np.ndarray, qvel: np.ndarray, completed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos, qvel)`` after the jump from a final state of ``completed`` into the next room (new arrays)."""
    qpos = np.array(qpos, dtype=np.float64)
    qvel = np.array(qvel, dtype=np.float64)
    x, y = qpos[0], qpos[1]
    vx, vy = qvel[0], qvel[1]
    if completed == STRAIGHT:
        qpos[1] = y - ROOM_SHIFT
    elif completed == LEFT:
        qpos[:2] = (y, -x - ROOM_SHIFT)
        qvel[:2] = (vy, -vx)
    elif completed == RIGHT:
        qpos[:2] = (-y, x - ROOM_SHIFT)
        qvel[:2] = (-vy, vx)
    else:
        raise ValueError(f"completed must be 0 (straight), 1 (right) or 2 (left), got {completed!r}")
    if completed in _TURNS:
        # The turn is applied in the world frame (on the left); the angular velocity is the body's own.
        qpos[3:7] = _quaternion_product(_TURNS[completed], qpos[3:7])
    return qpos, qvel


def build_ant_rooms_model() -> mujoco.MjModel:
    """Gymnasium's ``ant.xml`` with the room's walls (:func:`wall_boxes`, 5 m tall) added to the world body."""
    spec = mujoco.MjSpec.from_file(_GYMNASIUM_ANT_XML)
    for i, (x0, x1, y0, y1) in enumerate(wall_boxes()):
        # Attributes set one by one: add_geom's keyword arguments came after MjSpec itself (MuJoCo 3.2).
        geom = spec.worldbody.add_geom()
        geom.name = f"wall_{i}"
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.pos = [(x0 + x1) / 2, (y0 + y1) / 2, 0.0]
        geom.size = [(x1 - x0) / 2, (y1 - y0) / 2, WALL_HEIGHT]
        geom.contype, geom.conaffinity, geom.condim = 1, 1, 3
        geom.rgba = [0.8, 0.9, 0.8, 1.0]
    return spec.compile()


_GYMNASIUM_ANT_XML = os.path.join(os.path.dirname(gymnasium_mujoco.__file__), "assets", "ant.xml")


class _RoomsAnt(AntEnv):
    """Gymnasium's ``Ant-v5`` in the room: its model is :func:`build_ant_rooms_model`'s."""

    def _initialize_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        model = build_ant_rooms_model()
        # As Gymnasium's MujocoEnv does: the offscreen buffer at least as large as the frames.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)


# MuJoCo's own frames (renderer="mujoco"): the free camera looking down on the room from the bottom door's side.
_MUJOCO_CAMERA: dict[str, Any] = {
    "distance": 20.0,
    "elevation": -60.0,
    "azimuth": 90.0,
    "lookat": np.array([0.0, -1.0, 0.0]),
}
RENDERERS = ("topdown", "mujoco")


# --------------------------------------------------------------------------------------------
# The env.
# --------------------------------------------------------------------------------------------


class AntRoomsEnv(MultiTaskEnv[np.ndarray]):
    """The authors' Ant-Rooms; see the module docstring.

    Args:
        observe_position: put the torso's ``(x, y)`` first in the observation (``False``: the authors'
            observation, Ant-v5's alone).
        subtask_time_limit: steps per subtask (the authors' 500).
        max_episode_steps: steps per episode (``None``: no cap; ``gymnasium.make`` sets 3000).
        initial_subtask: the first subtask, or ``None`` for a uniformly random one.
        adversary: who picks the next subtask (default uniform random).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width and height in pixels.
        renderer: ``"topdown"`` (Pillow, no OpenGL: rooms, doors, final sets, the torso, its legs and
            path) or ``"mujoco"`` (MuJoCo's 3-D frames through Gymnasium's ``MujocoRenderer``; needs
            an OpenGL context, ``MUJOCO_GL=egl`` on a headless machine).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "human"], "render_fps": 20}

    def __init__(
        self,
        *,
        observe_position: bool = True,
        subtask_time_limit: int | None = 500,
        max_episode_steps: int | None = 3000,
        initial_subtask: int | str | None = None,
        adversary: Adversary | None = None,
        render_mode: str | None = None,
        render_size: int = 400,
        renderer: str = "topdown",
    ) -> None:
        if not isinstance(observe_position, (bool, np.bool_)):
            raise TypeError(f"observe_position must be a bool, got {type(observe_position).__name__}")
        self.observe_position = bool(observe_position)
        self.render_size = positive_int(render_size, "render_size")
        if self.render_size < 8:
            raise ValueError(f"render_size must be at least 8 pixels, got {render_size}")
        if renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
        self.renderer = renderer
        self.ant = _RoomsAnt(
            render_mode="rgb_array" if renderer == "mujoco" else None,
            width=self.render_size,
            height=self.render_size,
            default_camera_config=_MUJOCO_CAMERA,
            ctrl_cost_weight=CTRL_COST_WEIGHT,
            contact_cost_weight=CONTACT_COST_WEIGHT,
            healthy_reward=HEALTHY_REWARD,
            terminate_when_unhealthy=False,
            healthy_z_range=HEALTHY_Z_RANGE,
            contact_force_range=CONTACT_FORCE_RANGE,
            reset_noise_scale=RESET_NOISE_SCALE,
            frame_skip=FRAME_SKIP,
        )
        model = self.ant.model
        assert (model.nq, model.nv, model.nbody - 1) == (NQ, NV, NBODIES)  # Gymnasium's ant.xml
        assert math.isclose(self.ant.dt, DT)
        self.dt = DT
        size = 2 * self.observe_position + (NQ - 2) + NV + 6 * NBODIES
        super().__init__(
            observation_space=spaces.Box(-np.inf, np.inf, (size,), np.float32),
            action_space=spaces.Box(-1.0, 1.0, (model.nu,), np.float32),
            subtasks=ANT_ROOMS_SUBTASKS,
            completion_bonus=COMPLETION_BONUS,
            gamma=0.99,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            adversary=adversary,
            render_mode=render_mode,
        )

    # ---------------------------------------------------------------- the simulator
    def _put(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put ``(qpos, qvel)`` into a freshly reset simulator.

        ``mj_resetData`` first, so that a step depends on the state and the action alone (MuJoCo's
        data also holds the solver's warm start and the time, which a copied or restored env would
        otherwise carry differently).
        """
        data = self.ant.data
        mujoco.mj_resetData(self.ant.model, data)
        data.qpos[:] = qpos
        data.qvel[:] = qvel

    def _load(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """The state of ``(qpos, qvel)``, its contact forces MuJoCo's (``mj_forward``); the simulator holds it."""
        self._put(qpos, qvel)
        mujoco.mj_forward(self.ant.model, self.ant.data)
        mujoco.mj_rnePostConstraint(self.ant.model, self.ant.data)
        return self._read()

    def _read(self) -> np.ndarray:
        """The simulator's state: ``qpos``, ``qvel`` and the clipped contact forces, as one new array."""
        data = self.ant.data
        low, high = CONTACT_FORCE_RANGE
        return np.concatenate([data.qpos, data.qvel, np.clip(data.cfrc_ext[1:], low, high).ravel()])

    # ---------------------------------------------------------------- hooks
    def _sample_initial_state(self, subtask: int) -> np.ndarray:
        rng = self.np_random
        qpos = self.ant.init_qpos + rng.uniform(-RESET_NOISE_SCALE, RESET_NOISE_SCALE, NQ)
        qvel = self.ant.init_qvel + RESET_NOISE_SCALE * rng.standard_normal(NV)
        qpos[1] += START_SHIFT
        return self._load(qpos, qvel)

    def sample_naive_initial_state(self, subtask: int) -> np.ndarray:
        """The NAIVE baseline's start distribution: the authors' one ``reset`` for every mode, the bottom door."""
        return self._sample_initial_state(subtask)

    def completing_moves(self, subtask: int) -> list[tuple[np.ndarray, Any]]:
        """The ant at rest pose 0.1 m short of the subtask's completion line, sliding across it at 4 m/s.

        In one step (0.05 s) the torso travels about 0.2 m, whatever the torques (zero here): the
        physics is deterministic, so the move completes the subtask for certain.
        """
        if subtask not in (STRAIGHT, RIGHT, LEFT):
            raise ValueError(f"subtask must be 0 (straight), 1 (right) or 2 (left), got {subtask!r}")
        qpos = np.array(self.ant.init_qpos, dtype=np.float64)
        qvel = np.zeros(NV)
        direction = np.array([(0.0, 1.0), (1.0, 0.0), (-1.0, 0.0)][subtask])
        qpos[:2] = (COMPLETION_LINE - 0.1) * direction
        qvel[:2] = 4.0 * direction
        return [(np.concatenate([qpos, qvel]), np.zeros(self.ant.model.nu, dtype=np.float32))]

    def _check_initial_state(self, state: Any, subtask: int) -> np.ndarray:
        try:
            if isinstance(state, Mapping):
                missing = {"qpos", "qvel"} - set(state)
                if missing:
                    raise ValueError(f"initial_state must have 'qpos' and 'qvel', it misses {sorted(missing)}")
                qpos = np.array(state["qpos"], dtype=np.float64)
                qvel = np.array(state["qvel"], dtype=np.float64)
            else:
                flat = np.array(state, dtype=np.float64)
                if flat.shape not in ((NQ + NV,), (STATE_SIZE,)):
                    raise ValueError(
                        f"initial_state must be a state ({STATE_SIZE} values), qpos and qvel ({NQ + NV} values) "
                        f"or a mapping with 'qpos' and 'qvel', got shape {flat.shape}"
                    )
                qpos, qvel = flat[:NQ], flat[NQ : NQ + NV]
        except TypeError:
            raise TypeError(f"initial_state must be numbers, got {type(state).__name__}") from None
        if qpos.shape != (NQ,) or qvel.shape != (NV,):
            raise ValueError(
                f"initial_state: qpos must have shape ({NQ},) and qvel ({NV},), got {qpos.shape}, {qvel.shape}"
            )
        if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
            raise ValueError("initial_state: qpos and qvel must be finite")
        if not np.linalg.norm(qpos[3:7]) > 1e-9:
            raise ValueError("initial_state: qpos[3:7], the torso's orientation quaternion, must not be zero")
        x, y = float(qpos[0]), float(qpos[1])
        name = self.subtasks[subtask]
        if not healthy(qpos, qvel):
            raise ValueError(
                f"initial_state: the torso's height {qpos[2]} is outside the healthy range {HEALTHY_Z_RANGE}"
            )
        if wrong_way(x, y, subtask):
            raise ValueError(f"initial_state: the torso at ({x}, {y}) has gone the wrong way for subtask {name!r}")
        if completes(x, y, subtask):
            raise ValueError(f"initial_state: the torso at ({x}, {y}) already completes subtask {name!r}")
        for x0, x1, y0, y1 in wall_boxes():
            if x0 < x < x1 and y0 < y < y1:
                raise ValueError(f"initial_state: the torso at ({x}, {y}) is inside a wall")
        return self._load(qpos, qvel)

    def _transition(self, state: np.ndarray, action: np.ndarray, subtask: int) -> tuple[np.ndarray, float, bool]:
        qpos, qvel, _ = split_state(state)
        self._put(qpos, qvel)
        action = np.asarray(action, dtype=np.float64)
        self.ant.do_simulation(action, FRAME_SKIP)  # Gymnasium's Ant: mj_step, then mj_rnePostConstraint
        after = self._read()
        qpos, qvel, forces = split_state(after)
        alive = healthy(qpos, qvel)
        reward = progress_reward(state[:2], qpos[:2], subtask, action, forces, alive)
        crashed = not alive or wrong_way(float(qpos[0]), float(qpos[1]), subtask)
        return after, reward, crashed

    def _is_complete(self, state: np.ndarray, subtask: int) -> bool:
        return completes(float(state[0]), float(state[1]), subtask)

    def _jump(self, state: np.ndarray, completed: int, next_subtask: int) -> np.ndarray:
        qpos, qvel, _ = split_state(state)
        return self._load(*jump_pose(qpos, qvel, completed))

    def _jump_candidates(self, state: np.ndarray, completed: int) -> list[np.ndarray]:
        # The jump ignores the next subtask: one state serves every candidate.
        jumped = self._jump(state, completed, completed)
        return [jumped] * self.num_subtasks

    def _observe(self, state: np.ndarray, subtask: int) -> np.ndarray:
        # The state is qpos, qvel, forces: the observation is it from qpos[2] on, or all of it.
        return np.asarray(state if self.observe_position else state[2:], dtype=np.float32)

    def close(self) -> None:
        """Close the human-mode window and Gymnasium's Ant (its MuJoCo renderer, if one was opened)."""
        super().close()
        self.ant.close()

    # ---------------------------------------------------------------- rendering
    def _trace_point(self, state: np.ndarray) -> tuple[float, float]:
        return float(state[0]), float(state[1])

    def leg_segments(self, state: np.ndarray) -> np.ndarray:
        """The ant's legs seen from above: ``(4, 3, 2)``, each leg's hip, knee and foot ``(x, y)``."""
        self._load(*split_state(state)[:2])
        data, model = self.ant.data, self.ant.model
        legs = []
        for first in (2, 5, 8, 11):  # each leg's three bodies: its root (at the torso), thigh, shin
            hip, knee = data.xpos[first + 1, :2], data.xpos[first + 2, :2]
            # The shin's capsule runs from the knee to the foot; its centre is halfway.
            shin = int(np.flatnonzero(model.geom_bodyid == first + 2)[0])
            foot = 2.0 * data.geom_xpos[shin, :2] - knee
            legs.append([hip, knee, foot])
        return np.array(legs)

    def _draw(self) -> np.ndarray:
        assert self.state is not None  # render() is called on a reset env
        if self.renderer == "mujoco":
            self._load(*split_state(self.state)[:2])
            return np.asarray(self.ant.mujoco_renderer.render("rgb_array"), dtype=np.uint8).copy()
        half = OUTER_LINE + 1.0
        canvas = Canvas((-half, half, -half, half), size=self.render_size, background=_COLORS["outside"])
        canvas.fill_rect(-OUTER_LINE, -OUTER_LINE, OUTER_LINE, OUTER_LINE, _COLORS["floor"])
        for x0, x1, y0, y1 in wall_boxes():
            canvas.fill_rect(x0, y0, x1, y1, _COLORS["wall"])
        door, line, outer = DOOR_HALF_WIDTH, COMPLETION_LINE, OUTER_LINE
        # Each subtask's final set within its door; the current subtask's is drawn brighter by its outline.
        canvas.fill_rect(-door, line, door, outer, _COLORS["straight"])
        canvas.fill_rect(line, -door, outer, door, _COLORS["right"])
        canvas.fill_rect(-outer, -door, -line, door, _COLORS["left"])
        goal = GOALS[self.current_subtask]
        canvas.circle(goal, 0.3, _COLORS[self.subtasks[self.current_subtask]])
        if len(self.trace) >= 2:
            canvas.polyline(self.trace, _COLORS["path"], width=max(1.0, self.render_size / 200))
        legs = self.leg_segments(self.state)
        width = max(1.0, self.render_size / 100)
        torso = tuple(self.state[:2])
        for hip, knee, foot in legs:
            canvas.polyline([torso, hip, knee, foot], _COLORS["leg"], width=width)
        canvas.circle(torso, TORSO_RADIUS, _COLORS["torso"])
        canvas.text((-half + 0.2, half - 0.2), f"{self.subtasks[self.current_subtask]}", (255, 255, 255), size=14)
        return canvas.image
