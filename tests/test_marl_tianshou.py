"""tianshou 2.1 on the stagewise Rooms game: the padded game as a ``PettingZooEnv``, and the example's training run.

The example (``examples/tianshou_rooms_game.py``) trains one DDPG per agent with
``MultiAgentOffPolicyAlgorithm`` and tianshou's off-policy trainer; these tests run the real library.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("tianshou")
pytest.importorskip("supersuit")

import torch
from gymnasium import spaces
from pettingzoo.test import api_test
from tianshou.algorithm.multiagent.marl import MultiAgentOffPolicyAlgorithm
from tianshou.data import Batch, ReplayBuffer
from tianshou.env import PettingZooEnv

from robust_options.envs.game import ADVERSARY, OPTIONS

pytestmark = [
    pytest.mark.filterwarnings("ignore:We recommend agents to be named:UserWarning"),
    pytest.mark.filterwarnings("ignore:StagewiseGame.reset. options:UserWarning"),
]

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tianshou_rooms_game.py"


@pytest.fixture(scope="module")
def example():
    """The example script, imported from its path (the examples folder is no package)."""
    spec = importlib.util.spec_from_file_location("tianshou_rooms_game", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)


UP, LEFT = 2, 0  # Rooms' subtask indices (left, right, up)


def test_padded_game_passes_api_test_and_tianshou_accepts_it(example):
    api_test(example.make_game(), num_cycles=300)

    game = example.make_game()
    for agent in (OPTIONS, ADVERSARY):
        assert game.observation_space(agent).shape == (12,)
        assert game.action_space(agent) == spaces.Box(-1.0, 1.0, (3,), np.float32)

    env = PettingZooEnv(example.make_game())  # asserts identical spaces for all agents
    assert env.agents == [OPTIONS, ADVERSARY]
    assert env.observation_space.shape == (12,) and env.action_space.shape == (3,)

    # A scripted game through PettingZooEnv: two steps up complete "up" from (0.5, 3.5), then the
    # adversary's scores pick "left"; the padded third action entry of the options is ignored.
    obs, _ = env.reset(seed=0, options={"initial_state": (0.5, 3.5), "initial_subtask": UP})
    assert obs["agent_id"] == OPTIONS and obs["obs"].shape == (12,)
    np.testing.assert_allclose(obs["obs"][:5], [0.5 / 6, 3.5 / 6, 0, 0, 1], atol=1e-6)
    assert not obs["obs"][5:].any()  # padding

    obs, rew, term, trunc, _ = env.step(np.array([1.0, 1.0, -1.0], np.float32))
    assert obs["agent_id"] == OPTIONS and rew[0] < 0 and rew[0] == -rew[1]
    np.testing.assert_allclose(obs["obs"][:2], [0.5 / 6, 4.5 / 6], atol=1e-6)

    obs, rew, term, trunc, info = env.step(np.array([1.0, 1.0, 1.0], np.float32))
    assert obs["agent_id"] == ADVERSARY and not (term or trunc)
    assert rew[0] > 20 and rew[0] == -rew[1]  # the completion bonus, zero-sum
    assert info["allowed_subtasks"].tolist() == [1, 1, 1]  # the adversary's info: its turn

    obs, rew, term, trunc, info = env.step(np.array([1.0, -1.0, -1.0], np.float32))
    assert obs["agent_id"] == OPTIONS and list(rew) == [0.0, 0.0]
    assert info["subtasks_completed"] == 1
    np.testing.assert_allclose(obs["obs"][2:5], [1, 0, 0])  # now in "left"
    env.close()


def _scripted_buffer(example):
    """One scripted game (up completed, adversary picks left, a stay, a crash) in a tianshou buffer."""
    env = example.make_env()
    buffer = ReplayBuffer(32)
    obs, _ = env.reset(seed=0, options={"initial_state": (0.5, 3.5), "initial_subtask": UP})
    actions = [
        [1.0, 1.0, 0.0],  # options: up
        [1.0, 1.0, 0.0],  # options: up, completes "up"
        [1.0, -1.0, -1.0],  # adversary: "left"
        [0.0, 0.0, 0.0],  # options: stay
        [-1.0, 0.0, 0.0],  # options: westwards into the bar: a crash, the game ends
    ]
    for action in actions:
        obs_next, rew, term, trunc, info = env.step(np.array(action, np.float32))
        buffer.add(
            Batch(
                obs=obs,
                act=np.array(action, np.float32),
                rew=np.array(rew, dtype=np.float64),  # PettingZooEnv returns one list, updated in place
                terminated=term,
                truncated=trunc,
                obs_next=obs_next,
                info=info,
            )
        )
        obs = obs_next
    assert term and buffer.obs.agent_id[:5].tolist() == [OPTIONS, OPTIONS, ADVERSARY, OPTIONS, OPTIONS]
    return env, buffer


def test_turn_aware_targets_bootstrap_on_each_agents_own_next_observation(example):
    torch.manual_seed(0)
    env, buffer = _scripted_buffer(example)
    agents = {agent: example.make_agent(env, agent) for agent in env.agents}
    algorithm = MultiAgentOffPolicyAlgorithm(algorithms=[agents[a] for a in env.agents], env=env)
    batch, indices = buffer.sample(0)
    assert sorted(indices.tolist()) == [0, 1, 2, 3, 4]
    is_options = batch.obs.agent_id == OPTIONS
    processed = algorithm._preprocess_batch(batch, buffer, indices)  # the dispatcher, then each agent's DDPG

    def q(agent, index):  # the target networks' value of the agent's greedy action at obs_next[index]
        algo = agents[agent]
        obs = torch.as_tensor(buffer.obs_next.obs[[index]], dtype=torch.float32)
        with torch.no_grad():
            action = algo.actor_old(obs)[0]
            return float(algo.critic_old(obs, action).item())

    rew, gamma = buffer.rew, 0.99
    options = dict(zip(indices[is_options].tolist(), processed[OPTIONS].returns.tolist()))
    adversary = dict(zip(indices[~is_options].tolist(), processed[ADVERSARY].returns.tolist()))
    assert sorted(options) == [0, 1, 3, 4] and list(adversary) == [2]
    assert options[0] == pytest.approx(rew[0, 0] + gamma * q(OPTIONS, 0), rel=1e-5)
    # The completion bootstraps on the options' observation after the adversary's move (obs_next of
    # transition 2, in "left"), not on the adversary's view (obs_next of transition 1).
    assert options[1] == pytest.approx(rew[1, 0] + gamma * q(OPTIONS, 2), rel=1e-5)
    assert not math.isclose(q(OPTIONS, 1), q(OPTIONS, 2), rel_tol=1e-3)
    assert options[3] == pytest.approx(rew[3, 0] + gamma * q(OPTIONS, 3), rel=1e-5)
    assert options[4] == pytest.approx(rew[4, 0], rel=1e-6)  # terminated: no bootstrap
    # The adversary's move: worth 0 itself, then minus the options' rewards until the game ends.
    assert rew[2, 1] == 0.0
    assert adversary[2] == pytest.approx(-rew[3, 0] - gamma * rew[4, 0], rel=1e-6)
    env.close()


def test_example_trains_both_agents_and_evaluates(example):
    summary = example.main(steps=6000, seed=0, test_episodes=5)

    assert summary["env_steps"] >= 6000
    assert summary["adversary_moves_in_training"] > 0  # the options completed subtasks while training
    for agent in (OPTIONS, ADVERSARY):
        assert summary["gradient_updates"][agent] > 0, agent
        losses = summary["final_losses"][agent]
        assert {"actor_loss", "critic_loss"} <= set(losses), agent
        assert all(math.isfinite(value) for value in losses.values()), (agent, losses)
        for network in ("actor", "critic"):
            change = summary["parameter_change"][agent][network]
            assert math.isfinite(change) and change > 0, (agent, network)
    # The trainer's gradient steps: every minibatch holds options' transitions, only some the adversary's.
    assert summary["gradient_updates"][OPTIONS] == round(summary["env_steps"] * example.UPDATES_PER_STEP)
    assert summary["gradient_updates"][ADVERSARY] < summary["gradient_updates"][OPTIONS]

    assert summary["test_episodes"] == 5
    assert len(summary["test_subtasks_completed"]) == 5
    assert all(isinstance(n, int) and n >= 0 for n in summary["test_subtasks_completed"])
    assert summary["test_mean_episode_length"] >= 1
    assert math.isfinite(summary["test_mean_return_options"])


def test_example_is_reproducible_with_a_seed(example):
    first = example.main(steps=800, seed=3, test_episodes=2)
    assert example.main(steps=800, seed=3, test_episodes=2) == first
    assert example.main(steps=800, seed=4, test_episodes=2) != first
