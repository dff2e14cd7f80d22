"""Per-env evaluation budgets: ``EnvInfo.evaluation_episodes`` and ``EnvInfo.mcts_simulations``, read by every
entry point that leaves the budget out (``evaluate``, ``RobustEvalCallback``, ``RunConfig``, the CLI, experiment
specs), the user's value winning, and run folders written before (which record 100 and 1000) resuming unchanged.

Most tests run on ``BudgetRooms-v0``, Rooms registered again with a small budget of its own (3 episodes, 5
simulations), so that a default that is not the env's shows as a count no other default gives.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import robust_options  # noqa: F401  (registers the envs)
from cli_runner import run_cli
from robust_options._runs.build import _record
from robust_options.cli import build_parser
from robust_options.envs import registry as registry_module
from robust_options.envs.registry import ENV_INFOS, EnvInfo, get_env_info, register_multitask_env
from robust_options.eval import (
    MCTSAdversary,
    RobustEvalCallback,
    default_evaluation_episodes,
    default_mcts_simulations,
    evaluate,
)
from robust_options.experiments import load_spec, plan
from robust_options.runs import RunConfig, RunFolderError, train_run
from run_helpers import InterruptAt

ENV_ID = "BudgetRooms-v0"
EPISODES, SIMULATIONS = 3, 5
TINY = dict(learning_starts=50, batch_size=16, buffer_size=2000, policy_kwargs={"net_arch": [16, 16]})
QUICK = dict(length=2, seed=0, progress_bar=False)
# The paper's budget: every env but the MuJoCo ones keeps it.
PAPER_ENVS = (
    "RobustRooms-v0",
    "RobustTwoDoorRooms-v0",
    "RobustGridRooms-v0",
    "RobustF110-v0",
    "RobustF110Rooms-v0",
    "RobustF110Blocked-v0",
    "RobustF110Turn-v0",
    "RobustF110ObstacleTesting-v0",
)
MUJOCO_ENVS = ("RobustAntRooms-v0", "RobustPickPlace-v0")
RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results"


@pytest.fixture
def budget_env():
    """Rooms under another id, with a budget of 3 episodes and 5 simulations; removed again afterwards."""
    info = EnvInfo(
        id=ENV_ID,
        entry_point="robust_options.envs.rooms:RoomsEnv",
        short_name="budget_rooms",
        evaluation_task_length=2,
        evaluation_episodes=EPISODES,
        mcts_simulations=SIMULATIONS,
        max_episode_steps=150,
    )
    register_multitask_env(info)
    yield info
    registry_module._REGISTRY.pop(info.id)
    gym.registry.pop(info.id)


class StandStill:
    """A policy that never moves: every episode ends at its first subtask's time limit."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(observation["subtask"]), 2), dtype=np.float32), state


# ---------------------------------------------------------------------------------- the registry
@pytest.mark.parametrize("name", ["evaluation_episodes", "mcts_simulations"])
@pytest.mark.parametrize(("value", "error"), [(0, ValueError), (-3, ValueError), (2.5, TypeError), (True, TypeError)])
def test_an_env_info_refuses_a_budget_that_is_not_a_positive_integer(name, value, error):
    with pytest.raises(error, match=f"{name} must be a positive integer, got {value!r}"):
        EnvInfo(id="A-v0", entry_point="a:B", **{name: value})


def test_the_defaults_are_the_paper_s_except_on_the_mujoco_envs():
    assert EnvInfo(id="A-v0", entry_point="a:B").evaluation_episodes == 100
    assert EnvInfo(id="A-v0", entry_point="a:B").mcts_simulations == 1000
    for env_id in PAPER_ENVS:
        assert (default_evaluation_episodes(env_id), default_mcts_simulations(env_id)) == (100, 1000), env_id
    for env_id in MUJOCO_ENVS:
        info = get_env_info(env_id)
        assert default_evaluation_episodes(env_id) == info.evaluation_episodes < 100
        assert default_mcts_simulations(env_id) == info.mcts_simulations < 1000
    assert set(PAPER_ENVS) | set(MUJOCO_ENVS) == set(ENV_INFOS)  # a new env is sorted into one of the two
    for unknown in ("Unknown-v0", None):
        assert (default_evaluation_episodes(unknown), default_mcts_simulations(unknown)) == (100, 1000)
    assert default_evaluation_episodes("robust_options:RobustAntRooms-v0") == default_evaluation_episodes(
        "RobustAntRooms-v0"
    )


# ---------------------------------------------------------------------------------- evaluate
def test_evaluate_takes_the_env_s_budget_unless_given(budget_env):
    random = evaluate(StandStill(), ENV_ID, "random", **QUICK)
    assert random.n_episodes == random.episodes_run == EPISODES
    mcts = evaluate(StandStill(), ENV_ID, "mcts", **QUICK)
    assert mcts.search["simulations"] == SIMULATIONS and mcts.n_episodes == EPISODES
    assert mcts.episodes_run == SIMULATIONS + EPISODES
    # An env instance states its id through its spec: the same budget.
    assert evaluate(StandStill(), gym.make(ENV_ID), "random", **QUICK).n_episodes == EPISODES
    # The caller's numbers win, named or in a configured adversary.
    given = evaluate(StandStill(), ENV_ID, "mcts", n_episodes=4, adversary_kwargs={"n_simulations": 7}, **QUICK)
    assert (given.n_episodes, given.search["simulations"]) == (4, 7)
    configured = evaluate(StandStill(), ENV_ID, MCTSAdversary(n_simulations=6), **QUICK)
    assert configured.search["simulations"] == 6
    # Other MCTS settings alone leave the budget to the env.
    parallel = evaluate(StandStill(), ENV_ID, "mcts", adversary_kwargs={"n_parallel": 2}, **QUICK)
    assert parallel.search["simulations"] == SIMULATIONS and parallel.search["n_parallel"] == 2
    with pytest.raises(ValueError, match="n_episodes must be a positive integer"):
        evaluate(StandStill(), ENV_ID, "random", n_episodes=0, **QUICK)


# ---------------------------------------------------------------------------------- the callback
def test_the_callback_takes_the_env_s_budget_unless_given(budget_env):
    callback = RobustEvalCallback(ENV_ID, eval_freq=10, adversaries=("random", "mcts"))
    assert callback.n_episodes == EPISODES and callback.length == 2

    class Model:
        num_timesteps = 10
        predict = StandStill().predict

    callback.init_callback(Model())
    callback.evaluate_now()
    _, results = callback.results[-1]
    assert results["random"].n_episodes == EPISODES == results["mcts"].n_episodes
    assert results["mcts"].search["simulations"] == SIMULATIONS
    given = RobustEvalCallback(ENV_ID, eval_freq=10, n_episodes=7, adversary_kwargs={"mcts": {"n_simulations": 9}})
    given.init_callback(Model())
    given.evaluate_now()
    _, results = given.results[-1]
    assert results["random"].n_episodes == 7 and results["mcts"].search["simulations"] == 9
    # The MuJoCo envs' own budget, read without building the env (no mujoco needed).
    ant = RobustEvalCallback("RobustAntRooms-v0", eval_freq=10)
    assert ant.n_episodes == get_env_info("RobustAntRooms-v0").evaluation_episodes
    assert RobustEvalCallback("RobustRooms-v0", eval_freq=10).n_episodes == 100


# ---------------------------------------------------------------------------------- run configs and run.json
def _eval_record(**fields) -> dict:
    config = RunConfig(algo="sac", steps=100, **fields)
    env_id = registry_module.resolve_env_id(config.env)
    return _record(config, env_id, "sac", {})["eval"]


def test_run_json_records_the_budget_the_env_resolves_to():
    rooms = _eval_record(env="rooms")
    assert rooms["episodes"] == 100 and rooms["adversary_kwargs"]["mcts"]["n_simulations"] == 1000
    ant = get_env_info("RobustAntRooms-v0")
    recorded = _eval_record(env="ant_rooms")
    assert recorded["episodes"] == ant.evaluation_episodes
    assert recorded["adversary_kwargs"]["mcts"] == {"n_simulations": ant.mcts_simulations, "n_parallel": 16}
    given = _eval_record(env="ant_rooms", eval_episodes=7, mcts_simulations=11)
    assert given["episodes"] == 7 and given["adversary_kwargs"]["mcts"]["n_simulations"] == 11
    assert "mcts" not in _eval_record(env="ant_rooms", eval_adversaries=["random"])["adversary_kwargs"]


COMMITTED_RUNS = sorted(RESULTS.glob("*/*/runs/*/seed*/run.json"))


def test_committed_run_folders_record_what_their_env_resolves_to_today():
    """Every committed run recorded the paper's 100 episodes and 1000 simulations explicitly; a config that
    leaves them out records the same, so those runs compare equal to one planned today."""
    assert COMMITTED_RUNS, "no committed run folders found"
    seen = set()
    for path in COMMITTED_RUNS:
        run = json.loads(path.read_text())
        evaluation = run["eval"]
        key = (run["env_id"], json.dumps(evaluation, sort_keys=True))
        if key in seen:
            continue
        seen.add(key)
        mcts = evaluation["adversary_kwargs"].get("mcts", {})
        today = _eval_record(
            env=run["env_id"],
            eval_freq=evaluation["freq"],
            eval_length=evaluation["length"],
            eval_adversaries=evaluation["adversaries"],
            eval_seed=evaluation["seed"],
            mcts_parallel=mcts.get("n_parallel", 16),
        )
        assert today == evaluation, path


def _config(out: Path, **changes) -> RunConfig:
    settings = dict(
        env="rooms",
        algo="sac",
        steps=120,
        seed=3,
        hyperparameters=dict(TINY),
        eval_freq=60,
        eval_length=2,
        eval_adversaries=["random", "mcts"],
        checkpoint_freq=50,
        progress=False,
        out=out,
    )
    settings.update(changes)
    return RunConfig(**settings)


def test_a_run_evaluates_with_the_env_s_budget_and_records_it(budget_env, tmp_path, monkeypatch):
    import robust_options.eval.callbacks as callbacks

    ran = []

    def recording(*args, **kwargs):
        result = evaluate(*args, **kwargs)
        ran.append(result)
        return result

    monkeypatch.setattr(callbacks, "evaluate", recording)
    run = train_run(_config(tmp_path / "run", env="budget_rooms"), log=None)
    assert run["eval"]["episodes"] == EPISODES
    assert run["eval"]["adversary_kwargs"]["mcts"]["n_simulations"] == SIMULATIONS
    assert len(ran) == 4  # random and MCTS at 60 and 120 steps
    assert all(result.n_episodes == EPISODES for result in ran)
    assert [result.search["simulations"] for result in ran if result.adversary == "mcts"] == [SIMULATIONS] * 2


def _untimed(row: dict) -> dict:
    return {key: value for key, value in row.items() if not key.endswith("time_s")}


def test_an_earlier_run_with_explicit_budgets_resumes_with_them_exactly(tmp_path):
    """Run folders of earlier versions hold explicit numbers; a resume that leaves them out goes on with
    the run's, and the resumed run equals an uninterrupted one."""
    explicit = dict(eval_episodes=4, mcts_simulations=8)
    with pytest.raises(KeyboardInterrupt):
        train_run(_config(tmp_path / "run", **explicit), callbacks=[InterruptAt(77)], log=None)
    # The env's own budget (100, 1000) differs from the run's: it is not what a resume asks for.
    resumed = train_run(_config(tmp_path / "run"), resume=True, log=None)
    assert resumed["status"] == "finished" and resumed["resumed"][0]["exact"] is True
    assert resumed["eval"]["episodes"] == 4 and resumed["eval"]["adversary_kwargs"]["mcts"]["n_simulations"] == 8
    reference = train_run(_config(tmp_path / "reference", **explicit), log=None)
    assert resumed["eval"] == reference["eval"]
    assert _untimed(resumed["final_evaluation"]) == _untimed(reference["final_evaluation"])
    # A value the resume gives still has to match the run's.
    with pytest.raises(KeyboardInterrupt):
        train_run(_config(tmp_path / "again", **explicit), callbacks=[InterruptAt(77)], log=None)
    with pytest.raises(RunFolderError, match=r"eval\.episodes: run 4, asked 5"):
        train_run(_config(tmp_path / "again", eval_episodes=5), resume=True, log=None)


# ---------------------------------------------------------------------------------- the CLI
def test_the_cli_leaves_the_budget_to_the_env_unless_given(capsys):
    parser = build_parser()
    train = parser.parse_args(["train", "ant_rooms", "--algo", "sac", "--steps", "10"])
    assert train.eval_episodes is None and train.mcts_simulations is None
    train = parser.parse_args(["train", "rooms", "--eval-episodes", "7", "--mcts-simulations", "9"])
    assert (train.eval_episodes, train.mcts_simulations) == (7, 9)
    evaluation = parser.parse_args(["evaluate", "runs/x"])
    assert evaluation.episodes is None and evaluation.simulations is None
    code, out, _ = run_cli(["train", "--help"], capsys)
    assert code == 0 and "the env's, 100 on Rooms" in " ".join(out.split())
    assert "the env's, 1000 on Rooms" in " ".join(out.split())


def test_cli_train_and_evaluate_use_the_env_s_budget_unless_given(budget_env, tmp_path, capsys):
    out = tmp_path / "run"
    tiny = [f"--set={key}={value!r}" for key, value in TINY.items()]
    argv = ["train", "budget_rooms", "--algo", "sac", "--steps", "100", "--out", str(out), *tiny]
    code, _, err = run_cli([*argv, "--eval-freq", "100", "--checkpoint-freq", "50", "--no-progress"], capsys)
    assert code == 0, err
    run = json.loads((out / "run.json").read_text())
    assert run["eval"]["episodes"] == EPISODES
    assert run["eval"]["adversary_kwargs"]["mcts"]["n_simulations"] == SIMULATIONS

    code, _, err = run_cli(["evaluate", str(out), "--adversary", "mcts", "--no-progress"], capsys)
    assert code == 0, err
    result = json.loads((out / "evaluation_mcts.json").read_text())
    assert result["n_episodes"] == EPISODES and result["search"]["simulations"] == SIMULATIONS
    assert result["length"] == 2
    code, _, err = run_cli(
        ["evaluate", str(out), "--adversary", "mcts", "--episodes", "4", "--simulations", "6", "--no-progress",
         "--json", str(tmp_path / "given.json")],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    given = json.loads((tmp_path / "given.json").read_text())
    assert given["n_episodes"] == 4 and given["search"]["simulations"] == 6


# ---------------------------------------------------------------------------------- experiment specs
SPEC = """
[experiment]
name = "budget"
env = "{env}"
seeds = 1
steps = 200

[evaluation]
freq = 100
{evaluation}

[methods.sac]
hyperparameters = {{ learning_starts = 50 }}
"""


def _spec(tmp_path: Path, env: str, evaluation: str = ""):
    path = tmp_path / f"{env}.toml"
    path.write_text(SPEC.format(env=env, evaluation=evaluation))
    return load_spec(path)


def test_a_spec_leaving_the_budget_out_takes_the_env_s(budget_env, tmp_path):
    assert (_spec(tmp_path, "rooms").evaluation.episodes, _spec(tmp_path, "rooms").evaluation.mcts_simulations) == (
        100,
        1000,
    )
    ant = get_env_info("RobustAntRooms-v0")
    evaluation = _spec(tmp_path, "ant_rooms").evaluation
    assert (evaluation.episodes, evaluation.mcts_simulations) == (ant.evaluation_episodes, ant.mcts_simulations)
    spec = _spec(tmp_path, "budget_rooms")
    assert (spec.evaluation.episodes, spec.evaluation.mcts_simulations) == (EPISODES, SIMULATIONS)
    (planned,) = plan(spec, tmp_path / "sweep")
    assert (planned.config["eval_episodes"], planned.config["mcts_simulations"]) == (EPISODES, SIMULATIONS)
    given = _spec(tmp_path, "budget_rooms", "episodes = 7\nmcts_simulations = 9").evaluation
    assert (given.episodes, given.mcts_simulations) == (7, 9)
    # The shipped specs state the paper's budget themselves.
    rooms = load_spec("rooms").evaluation
    assert (rooms.episodes, rooms.mcts_simulations) == (100, 1000)
