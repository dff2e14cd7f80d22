"""Train both agents of the stagewise Rooms game with tianshou 2.1 (one DDPG learner per agent).

The stagewise zero-sum game of ``RobustRooms-v0`` (:mod:`robust_options.envs.game`) has two agents:
``"options"`` steers the point robot (``Box(-1, 1, (2,))``, observation of 5) until it completes a
subtask; then ``"adversary"`` moves once, scoring the three next subtasks (``Box(-1, 1, (3,))``,
observation of 12; the env plays the highest-scoring allowed one). Rewards are zero-sum.

What the script does, with tianshou's 2.x API only:

1. builds the flat game with score actions for the adversary and pads it with SuperSuit
   (``pad_observations_v0``: both agents observe ``Box(12,)``; ``pad_action_space_v0``: both act in
   ``Box(-1, 1, (3,))``, and SuperSuit cuts the options' action back to its 2 entries), because
   ``tianshou.env.PettingZooEnv`` requires one observation and one action space for all agents;
2. wraps it in ``PettingZooEnv`` and vectorises copies with ``DummyVectorEnv``;
3. gives each agent its own ``tianshou.algorithm.DDPG`` (actor and critic MLPs [64, 64]) and
   combines them with ``MultiAgentOffPolicyAlgorithm``, which routes every transition to the agent
   that acted (``obs.agent_id``) and hands that agent its own reward column;
4. trains with ``OffPolicyTrainer`` for ``--steps`` collected transitions (each options' step and
   each adversary move is one transition of the turn-based game);
5. evaluates the greedy policies (no exploration noise) with a ``Collector`` and prints a summary.

Run it (tianshou 2.1 and SuperSuit come with ``pip install -e ".[dev]"``):

    python examples/tianshou_rooms_game.py --steps 20000 --seed 0

What tianshou 2.1 leaves to the user on this game, done by :class:`GameDDPG` (a DDPG subclass;
nothing in tianshou or in the game is patched):

* **Observations in TD targets.** The multi-agent buffer stores the ``PettingZooEnv`` observation
  ``{"agent_id", "obs"}``; the dispatcher unwraps ``obs`` and ``obs_next`` of the sampled batch, but
  DDPG's (and SAC's, TD3's) TD target reads ``buffer[indices].obs_next`` again and hands the dict to
  the networks, which fails (DQN-family algorithms unwrap it themselves). ``_target_q`` unwraps it.
* **Turns in TD targets.** tianshou's target bootstraps on the next transition's observation, which
  after a turn change belongs to the other agent: the options would bootstrap on the adversary's
  padded view after every completion, the adversary on the options' view after its move. And
  ``PettingZooEnv`` reports the rewards of the step just taken, so the adversary's own transitions
  always carry 0 (its move is worth 0; the zero-sum losses come on the options' steps). With these
  one-step targets the adversary has nothing to learn from. ``_preprocess_batch`` instead runs each
  agent's return on to its own next observation: through the other agent's transitions, adding this
  agent's reward column (the adversary's is minus the options' reward) and discounting by the game's
  ``info["discount"]`` (the env's gamma per options' step, 1 for the adversary's move). For the
  options this is the step plus the jump; for the adversary, the discounted sum of the options'
  negated rewards until its next turn. ``TURN_AWARE_TARGETS = False`` gives tianshou's own targets.
* **Per-agent counts.** The dispatcher skips an agent whose share of a minibatch is empty, so the
  trainer's update count is not per agent; ``GameDDPG`` counts its own updates and keeps its losses.

The adversary only gets transitions once the options complete subtasks, which random and early
policies rarely do in Rooms (the paper trains 350k-500k steps): expect few adversary moves and
updates in short runs.

Seeding: ``torch.manual_seed``, NumPy's global seed (tianshou samples minibatches and exploration
noise from it) and the env seeds are set from ``--seed``; on CPU two runs with the same seed give
identical numbers (``DummyVectorEnv`` steps the envs in order in one process).
"""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

import numpy as np
import supersuit as ss
import torch
from pettingzoo import AECEnv
from tianshou.algorithm import DDPG
from tianshou.algorithm.modelfree.ddpg import ContinuousDeterministicPolicy
from tianshou.algorithm.multiagent.marl import MultiAgentOffPolicyAlgorithm
from tianshou.algorithm.optim import AdamOptimizerFactory
from tianshou.data import Batch, Collector, ReplayBuffer, VectorReplayBuffer
from tianshou.env import DummyVectorEnv, PettingZooEnv
from tianshou.exploration import GaussianNoise
from tianshou.trainer import OffPolicyTrainer, OffPolicyTrainerParams
from tianshou.utils.net.common import Net
from tianshou.utils.net.continuous import ContinuousActorDeterministic, ContinuousCritic

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs.game import ADVERSARY, OPTIONS
from robust_options.envs.game import env as game_env

ENV_ID = "RobustRooms-v0"
HIDDEN = [64, 64]
LEARNING_RATE = 3e-3
EXPLORATION_SIGMA = 0.3
BATCH_SIZE = 128
UPDATES_PER_STEP = 0.5  # gradient steps per collected transition (shared by both agents' minibatches)
COLLECT_STEPS = 16  # transitions per collection step (8 per training env)
NUM_TRAIN_ENVS = 2
TURN_AWARE_TARGETS = True  # False: tianshou's own one-step targets (see GameDDPG)


def make_game() -> AECEnv:
    """The flat stagewise game of Rooms with score actions, padded to one observation and action space."""
    aec = game_env(ENV_ID, observation_mode="flat", adversary_action="scores")
    return ss.pad_action_space_v0(ss.pad_observations_v0(aec))


def make_env() -> PettingZooEnv:
    """The padded game as tianshou's multi-agent env."""
    return PettingZooEnv(make_game())


class GameDDPG(DDPG):
    """tianshou's DDPG as one agent of ``MultiAgentOffPolicyAlgorithm`` on the turn-based game.

    Three additions to DDPG (its actor and critic updates are unchanged):

    * :meth:`_target_q` unwraps the ``PettingZooEnv`` observation ``{"agent_id", "obs"}`` that
      tianshou 2.1 hands to the networks for ``obs_next`` (DQN-family algorithms unwrap it,
      DDPG/SAC/TD3 do not and fail on it);
    * :meth:`_preprocess_batch` bootstraps on the agent's *own* next observation: tianshou's
      one-step target uses the next transition's observation, which after a turn change is the
      other agent's; here the return runs on through the other agent's transitions (adding this
      agent's reward column and the game's ``info["discount"]``, 1 for the adversary's move) to the
      next observation of this agent (see the module docstring);
    * it counts its own gradient updates and keeps its last losses (the dispatcher skips an agent
      whose share of a minibatch is empty, so the trainer's update count is not per agent).
    """

    def __init__(self, *, agent_id: str, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.agent_id = agent_id
        self.gradient_updates = 0
        self.last_losses: dict[str, float] = {}

    def _target_q(self, buffer: ReplayBuffer, indices: np.ndarray) -> torch.Tensor:
        obs_next = buffer[indices].obs_next
        if isinstance(obs_next, Batch) and "obs" in obs_next.get_keys():
            obs_next = obs_next.obs  # drop the PettingZooEnv's agent_id, as the dispatcher does for obs
        obs_next_batch = Batch(obs=obs_next, info=[None] * len(indices))
        return self._target_q_compute_value(obs_next_batch, self._target_q_compute_action(obs_next_batch))

    def _preprocess_batch(self, batch, buffer: ReplayBuffer, indices: np.ndarray):  # type: ignore[no-untyped-def]
        if not TURN_AWARE_TARGETS:
            return super()._preprocess_batch(batch, buffer, indices)
        # The dispatcher has set buffer.rew to this agent's column for the duration of this call.
        rew, discount = buffer.rew, np.asarray(buffer.info.discount, dtype=np.float64)
        next_agent = buffer.obs_next.agent_id
        returns = np.asarray(rew[indices], dtype=np.float64).copy()
        scale = discount[indices].copy()
        last = np.asarray(indices).copy()
        valid = np.ones(len(last), dtype=bool)
        active = ~buffer.done[last] & (next_agent[last] != self.agent_id)
        while active.any():
            rows = np.flatnonzero(active)
            following = buffer.next(last[rows])
            # The latest transition of an unfinished episode: this agent's next turn is not collected yet.
            stuck = following == last[rows]
            valid[rows[stuck]] = False
            active[rows[stuck]] = False
            rows, following = rows[~stuck], following[~stuck]
            returns[rows] += scale[rows] * rew[following]
            scale[rows] *= discount[following]
            last[rows] = following
            active[rows] = ~buffer.done[following] & (next_agent[following] != self.agent_id)
        # Bootstrap where the chain ends on this agent's observation, not at a termination; a time limit
        # in the other agent's turn leaves the return of the steps so far.
        bootstrap = valid & ~buffer.terminated[last] & (next_agent[last] == self.agent_id)
        with torch.no_grad():
            target_q = self._target_q(buffer, last).flatten()
        returns += scale * bootstrap * target_q.cpu().numpy()
        batch.returns = torch.as_tensor(returns, dtype=target_q.dtype)
        batch.weight = torch.as_tensor(valid, dtype=target_q.dtype)  # unfinished chains do not train the critic
        return batch

    def _update_with_batch(self, batch):  # type: ignore[no-untyped-def]
        stats = super()._update_with_batch(batch)
        self.gradient_updates += 1
        self.last_losses = stats.get_loss_stats_dict()
        return stats


def make_agent(env: PettingZooEnv, agent_id: str) -> GameDDPG:
    """One agent's DDPG: actor and critic MLPs ``HIDDEN``, Gaussian exploration noise."""
    obs_shape, act_shape = env.observation_space.shape, env.action_space.shape
    actor = ContinuousActorDeterministic(
        preprocess_net=Net(state_shape=obs_shape, hidden_sizes=HIDDEN), action_shape=act_shape
    )
    critic = ContinuousCritic(
        preprocess_net=Net(state_shape=obs_shape, action_shape=act_shape, hidden_sizes=HIDDEN, concat=True)
    )
    policy = ContinuousDeterministicPolicy(
        actor=actor,
        exploration_noise=GaussianNoise(sigma=EXPLORATION_SIGMA),
        action_space=env.action_space,
        observation_space=env.observation_space,
    )
    return GameDDPG(
        agent_id=agent_id,
        policy=policy,
        policy_optim=AdamOptimizerFactory(lr=LEARNING_RATE),
        critic=critic,
        critic_optim=AdamOptimizerFactory(lr=LEARNING_RATE),
        gamma=0.99,  # used only with TURN_AWARE_TARGETS = False; else the game's info['discount']
        tau=0.005,
    )


def _parameters(agent: GameDDPG) -> dict[str, torch.Tensor]:
    """The actor's and the critic's parameters, flattened into one vector each (a copy)."""
    return {
        "actor": torch.nn.utils.parameters_to_vector(agent.policy.actor.parameters()).detach().clone(),
        "critic": torch.nn.utils.parameters_to_vector(agent.critic.parameters()).detach().clone(),
    }


def main(steps: int, seed: int, test_episodes: int = 10) -> dict[str, Any]:
    """Train both agents for ``steps`` transitions, evaluate ``test_episodes`` episodes; return a summary.

    ``env_steps`` counts transitions of the turn-based game (options' env steps and adversary moves);
    ``parameter_change`` is the L2 norm of each network's change from its initial parameters;
    ``test_mean_episode_length`` counts transitions too; ``test_subtasks_completed`` is read from
    the last info of each test episode (the game ends on an options' step, so it is the options' info).
    """
    # tianshou draws minibatch indices and exploration noise from NumPy's global generator.
    np.random.seed(seed)  # noqa: NPY002
    torch.manual_seed(seed)
    # The collector's return statistics flatten the (episodes, agents) returns and warn each time; the
    # trainer reduces them to the options' column below, and the summary reads the column itself.
    stats_log = logging.getLogger("tianshou.data.stats")
    stats_level = stats_log.level
    stats_log.setLevel(logging.ERROR)
    try:
        env = make_env()
        agents = {agent: make_agent(env, agent) for agent in env.agents}
        algorithm = MultiAgentOffPolicyAlgorithm(algorithms=[agents[agent] for agent in env.agents], env=env)
        initial = {agent: _parameters(algo) for agent, algo in agents.items()}
        train_envs = DummyVectorEnv([make_env for _ in range(NUM_TRAIN_ENVS)])
        train_envs.seed(seed)
        test_envs = DummyVectorEnv([make_env])
        test_envs.seed(seed + 10_000)

        options_column = env.agent_idx[OPTIONS]
        train_collector = Collector(
            algorithm, train_envs, VectorReplayBuffer(max(steps, 1000), NUM_TRAIN_ENVS), exploration_noise=True
        )
        trainer = OffPolicyTrainer(
            algorithm,
            OffPolicyTrainerParams(
                training_collector=train_collector,
                max_epochs=1,
                epoch_num_steps=steps,
                collection_step_num_env_steps=COLLECT_STEPS,
                batch_size=BATCH_SIZE,
                update_step_num_gradient_steps_per_sample=UPDATES_PER_STEP,
                multi_agent_return_reduction=lambda returns: returns[:, options_column],
                show_progress=False,
                verbose=False,
            ),
        )
        info = trainer.run()
        buffer = train_collector.buffer
        adversary_moves = int(np.sum(buffer.obs.agent_id == ADVERSARY))

        # Evaluation: greedy actions (no exploration noise).
        completed: list[int] = []

        def record_subtasks(episode: Batch) -> None:
            completed.append(int(episode.info.subtasks_completed[-1]))

        test_collector = Collector(algorithm, test_envs, on_episode_done_hook=record_subtasks)
        test_stats = test_collector.collect(n_episode=test_episodes, reset_before_collect=True)
    finally:
        stats_log.setLevel(stats_level)
    returns = np.asarray(test_stats.returns).reshape(-1, len(env.agents))
    summary = {
        "seed": seed,
        "env_steps": int(info.train_step),
        "train_episodes": int(info.train_episode),
        "adversary_moves_in_training": adversary_moves,
        "gradient_updates": {agent: algo.gradient_updates for agent, algo in agents.items()},
        "final_losses": {agent: algo.last_losses for agent, algo in agents.items()},
        "parameter_change": {
            agent: {
                name: float(torch.linalg.vector_norm(now - initial[agent][name]))
                for name, now in _parameters(algo).items()
            }
            for agent, algo in agents.items()
        },
        "test_episodes": int(test_stats.n_collected_episodes),
        "test_mean_return_options": float(np.mean(returns[:, options_column])),
        "test_mean_episode_length": float(np.mean(test_stats.lens)),
        "test_subtasks_completed": completed,
        "test_mean_subtasks_completed": float(np.mean(completed)) if completed else 0.0,
    }
    train_envs.close()
    test_envs.close()
    return summary


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="transitions to collect for training")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)  # small networks: one thread is faster than several contended ones
    print(json.dumps(main(args.steps, args.seed), indent=2))
