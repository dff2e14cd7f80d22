"""Third-party multi-agent clients on the flat stagewise game: SuperSuit's wrappers and skrl's MAPPO.

These are the clients the flat observation mode exists for; each test runs the real library with
no adapter of ours between it and :func:`robust_options.envs.game.parallel_env` / ``env``.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

import robust_options  # noqa: F401  (registers the envs)
from robust_options.envs.game import ADVERSARY, OPTIONS, parallel_env
from robust_options.envs.game import env as game_env
from rooms_controller import safe_action

pytestmark = [
    pytest.mark.filterwarnings("ignore:We recommend agents to be named:UserWarning"),
    pytest.mark.filterwarnings("ignore:The class of .* spaces is different between two agents:UserWarning"),
    pytest.mark.filterwarnings("ignore:Agents have different .* space sizes:UserWarning"),
    pytest.mark.filterwarnings("ignore:Observations are different shapes:UserWarning"),
    pytest.mark.filterwarnings("ignore:StagewiseGame.reset. options:UserWarning"),
]

ROOMS = "RobustRooms-v0"
GRID = "RobustGridRooms-v0"


@pytest.mark.parametrize(
    "name",
    ["flatten_v0", "dtype_v0", "pad_observations_v0", "frame_stack_v1", "normalize_obs_v0", "clip_reward_v0"],
)
def test_supersuit_wrappers_pass_pettingzoos_api_test_on_the_flat_game(name):
    ss = pytest.importorskip("supersuit")
    wrap = {
        "flatten_v0": ss.flatten_v0,
        "dtype_v0": lambda e: ss.dtype_v0(e, np.float32),
        "pad_observations_v0": ss.pad_observations_v0,
        "frame_stack_v1": lambda e: ss.frame_stack_v1(e, 3),
        "normalize_obs_v0": lambda e: ss.normalize_obs_v0(ss.dtype_v0(e, np.float32)),
        "clip_reward_v0": lambda e: ss.clip_reward_v0(e, -1, 1),
    }[name]
    wrapped = wrap(game_env(ROOMS, observation_mode="flat"))
    api_test(wrapped, num_cycles=300)
    if name == "frame_stack_v1":
        assert wrapped.observation_space(OPTIONS).shape == (15,)  # 3 stacked frames of 5
    if name == "pad_observations_v0":
        assert wrapped.observation_space(OPTIONS).shape == wrapped.observation_space(ADVERSARY).shape == (12,)
    parallel_api_test(wrap(parallel_env(ROOMS, observation_mode="flat")), num_cycles=300)


def test_supersuit_vector_env_runs_where_both_agents_act_discretely():
    """SuperSuit's parameter-sharing vector env needs one action space for both agents: grid Rooms after padding."""
    ss = pytest.importorskip("supersuit")
    par = ss.pad_action_space_v0(ss.pad_observations_v0(parallel_env(GRID, observation_mode="flat")))
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 2, num_cpus=0, base_class="gymnasium")
    observations, _ = vec.reset(seed=0)
    assert observations.shape == (4, 246)  # 2 copies x 2 agents; the adversary's 3 + 3 x 80 + 3 entries
    rng = np.random.default_rng(0)
    for _ in range(200):
        # Options move 0-3; the adversary's padded Discrete(4) keeps to its 3 legal subtasks (all allowed in Rooms).
        actions = np.array([rng.integers(4), rng.integers(3)] * 2)
        observations, rewards, _, _, _ = vec.step(actions)
        assert observations.shape == (4, 246) and np.isfinite(rewards).all()
    vec.close()


def test_supersuit_vector_env_runs_on_rooms_with_score_actions():
    """With the adversary's scores, Rooms' Box options and the adversary pad to one Box: SuperSuit's vector env runs."""
    ss = pytest.importorskip("supersuit")
    game = parallel_env(ROOMS, observation_mode="flat", adversary_action="scores")
    par = ss.pad_action_space_v0(ss.pad_observations_v0(game))
    assert par.action_space(OPTIONS) == par.action_space(ADVERSARY)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 2, num_cpus=0, base_class="gymnasium")
    observations, _ = vec.reset(seed=0)
    assert observations.shape == (4, 12)  # 2 copies x 2 agents, padded to the adversary's 12 entries
    rng = np.random.default_rng(0)
    moves = 0
    for _ in range(300):
        actions = rng.uniform(-1, 1, (4, 3)).astype(np.float32)  # random scores for the adversary rows
        for row in (0, 2):  # the options rows: the scripted controller, which completes subtasks
            observation = {"observation": observations[row, :2], "subtask": int(np.argmax(observations[row, 2:5]))}
            actions[row] = [*safe_action(observation), 0.0]  # the padded third entry is dropped
        observations, rewards, _, _, infos = vec.step(actions)
        assert observations.shape == (4, 12) and np.isfinite(rewards).all()
        moves += sum(info.get("active_agent") == ADVERSARY for info in infos[1::2])
    vec.close()
    assert moves >= 4  # the adversary's turns came, and each random score vector was a legal move


def test_skrl_mappo_trains_on_the_parallel_flat_game():
    """skrl's MAPPO: its PettingZoo wrapper reads spaces, state_space and state() from the game itself."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("skrl")
    from skrl import config
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.memories.torch import RandomMemory
    from skrl.models.torch import CategoricalMixin, DeterministicMixin, GaussianMixin, Model
    from skrl.multi_agents.torch.mappo import MAPPO
    from skrl.trainers.torch import SequentialTrainer

    class Gaussian(GaussianMixin, Model):
        def __init__(self, **kwargs):
            Model.__init__(self, **kwargs)
            GaussianMixin.__init__(self, clip_actions=True)
            self.net = torch.nn.Sequential(
                torch.nn.Linear(self.num_observations, 32), torch.nn.Tanh(), torch.nn.Linear(32, self.num_actions)
            )
            self.log_std = torch.nn.Parameter(torch.zeros(self.num_actions))

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {"log_std": self.log_std}

    class Categorical(CategoricalMixin, Model):
        def __init__(self, **kwargs):
            Model.__init__(self, **kwargs)
            CategoricalMixin.__init__(self)
            self.net = torch.nn.Sequential(
                torch.nn.Linear(self.num_observations, 32), torch.nn.Tanh(), torch.nn.Linear(32, self.num_actions)
            )

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {}

    class Critic(DeterministicMixin, Model):  # MAPPO's centralised critic reads the game's state()
        def __init__(self, **kwargs):
            Model.__init__(self, **kwargs)
            DeterministicMixin.__init__(self)
            self.net = torch.nn.Sequential(
                torch.nn.Linear(self.num_states, 32), torch.nn.Tanh(), torch.nn.Linear(32, 1)
            )

        def compute(self, inputs, role=""):
            return self.net(inputs["states"]), {}

    torch.manual_seed(0)
    config.torch.key = 0  # the first reset's seed
    game = parallel_env(ROOMS, observation_mode="flat", subtask_time_limit=10)
    env = wrap_env(game, wrapper="pettingzoo", verbose=False)
    assert env.state_space(OPTIONS).shape == (17,)
    models = {}
    for agent in env.possible_agents:
        spaces_ = {
            "observation_space": env.observation_space(agent),
            "state_space": env.state_space(agent),
            "action_space": env.action_space(agent),
            "device": env.device,
        }
        actor = Gaussian if agent == OPTIONS else Categorical
        models[agent] = {"policy": actor(**spaces_), "value": Critic(**spaces_)}
    before = {a: copy.deepcopy(m["policy"].state_dict()) for a, m in models.items()}
    memories = {a: RandomMemory(memory_size=64, num_envs=env.num_envs, device=env.device) for a in env.possible_agents}
    # skrl 2.1 cannot spread an empty-dict default over the agents: give those per agent.
    per_agent = {
        key: {agent: {} for agent in env.possible_agents}
        for key in (
            "learning_rate_scheduler_kwargs",
            "observation_preprocessor_kwargs",
            "state_preprocessor_kwargs",
            "value_preprocessor_kwargs",
        )
    }
    agent = MAPPO(
        possible_agents=env.possible_agents,
        models=models,
        memories=memories,
        observation_spaces=env.observation_spaces,
        state_spaces=env.state_spaces,
        action_spaces=env.action_spaces,
        device=env.device,
        cfg={"rollouts": 64, "learning_epochs": 2, "mini_batches": 2, **per_agent},
    )
    resets = []
    original_reset = game.reset
    game.reset = lambda *a, **k: resets.append(1) or original_reset(*a, **k)
    trainer = SequentialTrainer(
        env=env,
        agents=agent,
        cfg={"timesteps": 320, "headless": True, "disable_progressbar": True, "close_environment_at_exit": False},
    )
    trainer.train()
    assert len(resets) >= 3  # episodes ended (10-step subtask limit) and skrl restarted the game by itself
    for name, model in models.items():
        after = model["policy"].state_dict()
        assert any(not torch.equal(before[name][k], after[k]) for k in after), f"{name}'s policy was not updated"
