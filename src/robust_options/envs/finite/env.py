"""Gymnasium envs over finite multi-task MDPs: :class:`FiniteMultiTaskEnv` (any MDP) and ``RobustGridRooms-v0``.

:class:`FiniteMultiTaskEnv` runs any :class:`~robust_options.envs.finite.mdp.FiniteMultiTaskMDP` as a
multi-task env (:mod:`robust_options.envs.core`):

* Observation ``Dict(observation=Discrete(S), subtask=Discrete(K))``, action ``Discrete(A)``.
* Reward of a step: ``R[sigma, s, a]`` (plus ``completion_bonus``, 0 by default, on completion).
* A step samples ``s' ~ P(. | s, a)``; if ``s'`` is in ``F_sigma`` the subtask is complete, the
  adversary picks the next subtask ``sigma'`` and the state jumps to ``s'' ~ T_sigma(. | s')``. The
  jump is drawn once per completion and is the same for every candidate next subtask (``T`` does
  not depend on ``sigma'``). Nothing terminates except a completed fixed task; time limits truncate.

:class:`GridRoomsEnv` (``RobustGridRooms-v0``) is the Rooms grid world of
:mod:`robust_options.envs.finite.grid_rooms` (cells, actions, rewards, jumps and start documented there).

Version History:

* v0: initial version (Rooms on a grid of unit cells, slip 0.1, 40 steps per subtask and 200 per
  episode; ``gymnasium.make(..., max_episode_steps=N)`` sets the episode cap).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from robust_options._validation import integer
from robust_options.envs.core import Adversary, MultiTaskEnv, parse_subtask
from robust_options.envs.finite.drawing import draw_grid_rooms, draw_states
from robust_options.envs.finite.grid_rooms import build_grid_rooms
from robust_options.envs.finite.mdp import FiniteMultiTaskMDP

__all__ = ["FiniteMultiTaskEnv", "GridRoomsEnv"]


def _sample_index(generator: np.random.Generator, probabilities: np.ndarray) -> int:
    """Draw an index with the given weights by inverting their cumulative sum."""
    cumulative = np.cumsum(probabilities)
    return int(min(np.searchsorted(cumulative, generator.random() * cumulative[-1], side="right"), len(cumulative) - 1))


class FiniteMultiTaskEnv(MultiTaskEnv[int]):
    """Any :class:`FiniteMultiTaskMDP` as a multi-task Gymnasium env (see the module docstring).

    Args:
        mdp: the finite multi-task MDP.
        subtask_time_limit: steps per subtask before truncation (``None``: no limit).
        max_episode_steps: steps per episode before truncation (``None``: no cap).
        initial_subtask: first subtask (name or index); ``None`` uses the MDP's ``initial_subtask``.
        random_initial_subtask: start every episode in a uniformly random subtask instead.
        adversary: who picks the next subtask (default uniform random).
        completion_bonus: added on completion, on top of the MDP's rewards (which already hold
            any bonus; default 0).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width in pixels.

    The start state of an episode in subtask ``sigma`` is drawn from ``eta`` restricted to the
    states outside F_sigma; ``reset(options={"initial_state": s})`` pins it (an integer state).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}

    def __init__(
        self,
        mdp: FiniteMultiTaskMDP,
        *,
        subtask_time_limit: int | None = None,
        max_episode_steps: int | None = None,
        initial_subtask: int | str | None = None,
        random_initial_subtask: bool = False,
        adversary: Adversary | None = None,
        completion_bonus: float = 0.0,
        render_mode: str | None = None,
        render_size: int = 360,
    ) -> None:
        if not isinstance(mdp, FiniteMultiTaskMDP):
            raise TypeError(f"mdp must be a FiniteMultiTaskMDP, got {type(mdp).__name__}")
        self.mdp = mdp
        if random_initial_subtask:
            if initial_subtask is not None:
                raise ValueError("initial_subtask and random_initial_subtask=True contradict each other")
            first = None
        else:
            first = mdp.initial_subtask if initial_subtask is None else initial_subtask
        super().__init__(
            observation_space=spaces.Discrete(mdp.num_states),
            action_space=spaces.Discrete(mdp.num_actions),
            subtasks=mdp.subtask_names,
            completion_bonus=completion_bonus,
            gamma=mdp.gamma,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=first,
            successors=mdp.successors,
            adversary=adversary,
            render_mode=render_mode,
        )
        # eta restricted to each subtask's S_1 (an episode must not start in F_sigma).
        weights = mdp.initial_distribution[None, :] * mdp.nonfinal
        possible = range(mdp.num_subtasks) if self.initial_subtask is None else [self.initial_subtask]
        for subtask in possible:
            if weights[subtask].sum() <= 0:
                raise ValueError(
                    f"initial_distribution puts no mass outside F_{mdp.subtask_names[subtask]!r}, so no episode "
                    f"can start in subtask {mdp.subtask_names[subtask]!r}; choose another initial_subtask"
                )
        self._start_weights = weights
        self.render_size = int(render_size)

    # ------------------------------------------------------------------ hooks
    def _sample_initial_state(self, subtask: int) -> int:
        return _sample_index(self.np_random, self._start_weights[subtask])

    def _check_initial_state(self, state: Any, subtask: int) -> int:
        if isinstance(state, np.ndarray) and state.shape == () and np.issubdtype(state.dtype, np.integer):
            state = state[()]  # a 0-d integer array, as np.int64
        value = integer(state, "initial_state", rule="an integer state")
        if not 0 <= value < self.mdp.num_states:
            raise ValueError(f"initial_state {value} is out of range [0, {self.mdp.num_states})")
        if self.mdp.final[subtask, value]:
            raise ValueError(f"initial_state {value} already completes subtask {self.subtasks[subtask]!r}")
        return value

    def completing_moves(self, subtask: int, limit: int = 3) -> list[tuple[int, int]]:
        """Up to ``limit`` pairs (non-final state, action) whose every successor under ``P`` is in ``F_subtask``."""
        subtask = parse_subtask(subtask, self.subtasks)
        final = self.mdp.final[subtask]
        moves: list[tuple[int, int]] = []
        for state in np.flatnonzero(~final):
            for action in range(self.mdp.num_actions):
                next_states, probabilities = self.mdp.transition_probabilities(int(state), action)
                if final[next_states[probabilities > 0]].all():
                    moves.append((int(state), action))
                    if len(moves) == limit:
                        return moves
        return moves

    def _transition(self, state: int, action: int, subtask: int) -> tuple[int, float, bool]:
        next_states, probabilities = self.mdp.transition_probabilities(state, action)
        next_state = int(next_states[_sample_index(self.np_random, probabilities)])
        return next_state, float(self.mdp.rewards[subtask, state, action]), False

    def _is_complete(self, state: int, subtask: int) -> bool:
        return bool(self.mdp.final[subtask, state])

    def _jump(self, state: int, completed: int, next_subtask: int) -> int:
        next_states, probabilities = self.mdp.jump_probabilities(completed, state)
        return int(next_states[_sample_index(self.np_random, probabilities)])

    def _jump_candidates(self, state: int, completed: int) -> list[int]:
        # T_sigma does not depend on the next subtask: one draw serves every candidate.
        landed = self._jump(state, completed, 0)
        return [landed] * self.num_subtasks

    def _observe(self, state: int, subtask: int) -> np.int64:
        return np.int64(state)

    # ------------------------------------------------------------------ rendering
    def _draw(self) -> np.ndarray:
        """States as squares in rows, final states of the current subtask in its colour."""
        return draw_states(self.mdp, self.current_subtask, self.state, self.render_size)


class GridRoomsEnv(FiniteMultiTaskEnv):
    """``RobustGridRooms-v0``: the Rooms grid world (see the module docstring) as a multi-task env.

    Args:
        scale: cells per Rooms unit (1: 80 states).
        slip: probability that a move goes sideways.
        exit_bonus: the completion bonus B, inside the MDP's rewards (the env adds nothing more).
        gamma: discount factor.
        subtask_time_limit: steps per subtask before truncation (``None``: no limit).
        max_episode_steps: steps per episode before truncation (``None``: no cap).
        initial_subtask: first subtask (name or index), or ``None`` for a uniformly random one.
        successors: optional ``(3, 3)`` boolean constraints on which subtask may follow which.
        adversary: who picks the next subtask (default uniform random).
        render_mode: ``"rgb_array"``, ``"human"`` or ``None``.
        render_size: frame width and height in pixels.

    ``env.world`` is the :class:`GridRooms` (its ``mdp`` is what the tabular solvers take).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 8}

    def __init__(
        self,
        *,
        scale: int = 1,
        slip: float = 0.1,
        exit_bonus: float = 25.0,
        gamma: float = 0.99,
        subtask_time_limit: int | None = 40,
        max_episode_steps: int | None = 200,
        initial_subtask: int | str | None = None,
        successors: np.ndarray | Sequence[Sequence[bool]] | None = None,
        adversary: Adversary | None = None,
        render_mode: str | None = None,
        render_size: int = 360,
    ) -> None:
        self.world = build_grid_rooms(
            scale=scale,
            slip=slip,
            exit_bonus=exit_bonus,
            gamma=gamma,
            initial_subtask="up" if initial_subtask is None else initial_subtask,
            successors=successors,
        )
        super().__init__(
            self.world.mdp,
            subtask_time_limit=subtask_time_limit,
            max_episode_steps=max_episode_steps,
            initial_subtask=initial_subtask,
            random_initial_subtask=initial_subtask is None,
            adversary=adversary,
            render_mode=render_mode,
            render_size=render_size,
        )

    def _trace_point(self, state: int) -> tuple[float, float]:
        x, y = self.world.cell_centres[int(state)]
        return float(x), float(y)

    def _draw(self) -> np.ndarray:
        """The room's cells, walls, obstacle, exits (in the subtasks' colours), start cells and the agent's path."""
        return draw_grid_rooms(self.world, self.current_subtask, self.state, self.trace, self.render_size)
