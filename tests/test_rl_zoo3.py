"""The rl-zoo3 integration: its hyperparameter files, and train / enjoy / -optimize through the launcher."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

pytest.importorskip("rl_zoo3")
optuna = pytest.importorskip("optuna")
yaml = pytest.importorskip("yaml")

import robust_options  # noqa: E402
from robust_options.algos.registry import ALGORITHMS  # noqa: E402
from robust_options.integrations import rl_zoo3 as zoo  # noqa: E402

SPECS = Path(robust_options.__file__).parent / "experiments" / "specs"
ENVS = {"RobustRooms-v0": "rooms.toml", "RobustF110-v0": "f110.toml"}
LAUNCHER = [sys.executable, "-m", "robust_options.integrations.rl_zoo3"]


def _run(args: list[str], cwd: Path) -> str:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(Path(robust_options.__file__).parents[1]))
    done = subprocess.run([*LAUNCHER, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


@pytest.mark.parametrize("algo", sorted(zoo.ZOO_CONFIGS))
def test_yaml_holds_the_registry_settings_and_the_paper_budget(algo):
    with open(zoo.config_path(algo)) as f:
        table = yaml.safe_load(f)
    assert set(table) == set(ENVS)
    for env_id, spec_file in ENVS.items():
        entry = dict(table[env_id])
        with open(SPECS / spec_file, "rb") as f:
            spec = tomllib.load(f)
        assert entry.pop("n_timesteps") == spec["experiment"]["steps"]
        assert entry.pop("policy") == ("MultiInputPolicy" if algo == "sac" else "MultiTaskPolicy")
        if algo in ("arosac", "dagger", "naive"):
            assert entry.pop("backend") == spec["methods"][algo]["hyperparameters"]["backend"]
        expected = ALGORITHMS[algo].hyperparameters(env_id)
        if isinstance(expected.get("learning_rate"), dict):
            # a schedule rl-zoo3's yaml cannot write: left out, so the algorithm's default applies
            assert "learning_rate" not in entry
            expected.pop("learning_rate")
        assert entry == expected


def test_register_adds_the_algorithms_the_samplers_and_the_robust_callbacks():
    import rl_zoo3
    import rl_zoo3.exp_manager as exp_manager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    from robust_options.algos.arosac import NAIVE
    from robust_options.algos.rosac import ROSAC

    zoo.register()
    assert rl_zoo3.ALGOS["rosac"] is ROSAC
    # AROSAC's family: a subclass of the same name (same files) that drops rl-zoo3's Monitor CSV.
    assert issubclass(rl_zoo3.ALGOS["naive"], NAIVE) and rl_zoo3.ALGOS["naive"].__name__ == "NAIVE"
    assert rl_zoo3.ALGOS["sac"].__name__ == "SAC"  # rl-zoo3's own entries untouched
    trial = optuna.trial.FixedTrial({"learning_rate": 1e-3, "ent_coef": 0.06, "batch_size": 128, "net_arch": "medium"})
    sampled = HYPERPARAMS_SAMPLER["rosac"](trial, 2, 1, {})
    # FixedTrial's values in the algorithm's terms: F1/10th's paper settings, less learning_starts.
    f110 = ALGORITHMS["rosac"].hyperparameters("RobustF110-v0")
    assert sampled == {key: value for key, value in f110.items() if key != "learning_starts"}
    assert HYPERPARAMS_CONVERTER["arosac"](trial.params) == sampled
    assert exp_manager.TrialEvalCallback.__name__ == "RobustTrialEvalCallback"
    assert exp_manager.EvalCallback.__name__ == "RobustEvalCallback"


def test_launcher_refuses_an_option_of_the_other_adversary():
    with pytest.raises(ValueError, match="--mcts-simulations"):
        zoo.main(["train", "--robust-adversary", "exhaustive", "--mcts-simulations", "5"])


def test_train_then_enjoy(tmp_path):
    out = _run(
        [
            *("train", "--algo", "rosac", "--env", "RobustRooms-v0", "-n", "300", "-f", "logs", "--seed", "0"),
            *("--eval-freq", "-1", "-params", "learning_starts:100"),
        ],
        tmp_path,
    )
    assert f"Loading hyperparameters from: {zoo.config_path('rosac')}" in out
    run = tmp_path / "logs" / "rosac" / "RobustRooms-v0_1"
    from robust_options.algos.rosac import ROSAC

    model = ROSAC.load(run / "RobustRooms-v0.zip")
    assert model.num_timesteps == 300 and model.learning_starts == 100
    # the yaml's Rooms settings (the library's defaults; the learning rate is ROSAC's own schedule)
    assert model.batch_size == 256 and model.subtask_timeouts == "pessimistic"
    assert [model.lr_schedule(p) for p in (1.0, 0.0)] == pytest.approx([1e-2, 1e-3])

    out = _run(
        ["enjoy", "--algo", "rosac", "--env", "RobustRooms-v0", "-f", "logs", "-n", "60", "--no-render"], tmp_path
    )
    assert "Episode Reward" in out and "Mean reward" in out


def test_robust_evaluations_reach_rl_zoo3_s_plots(tmp_path):
    _run(
        [
            *("train", "--algo", "rosac", "--env", "RobustRooms-v0", "-n", "400", "-f", "logs", "--seed", "0"),
            *("--eval-freq", "200", "--eval-episodes", "4", "--mcts-simulations", "4"),
            *("-params", "learning_starts:100"),
        ],
        tmp_path,
    )
    log = np.load(tmp_path / "logs" / "rosac" / "RobustRooms-v0_1" / "evaluations.npz")
    assert log["timesteps"].tolist() == [200, 400] and log["results"].shape == (2, 4)
    plots = ["-a", "rosac", "-e", "RobustRooms-v0", "-f", "logs", "--no-display", "-o", "robust"]
    done = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.plots.all_plots", *plots],
        cwd=tmp_path,
        env=dict(os.environ, MPLBACKEND="Agg"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "robust.pkl").is_file()


def test_a_run_too_short_to_update_is_warned_about(tmp_path):
    done = subprocess.run(
        [
            *LAUNCHER,
            "train",
            *("--algo", "rosac", "--env", "RobustRooms-v0", "-n", "50", "-f", "logs", "--eval-freq", "-1"),
        ],
        cwd=tmp_path,
        env=dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(Path(robust_options.__file__).parents[1])),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "warning: learning_starts=10000 >= --n-timesteps 50" in done.stderr


def test_arosac_trains_with_robust_eval_freq_and_its_file_loads_in_robust_options(tmp_path):
    from robust_options.algos.arosac import AROSAC

    out = _run(
        [
            *("train", "--algo", "arosac", "--env", "RobustRooms-v0", "-n", "150", "-f", "logs", "--seed", "0"),
            *("--eval-freq", "150", "--eval-episodes", "4", "--robust-adversary", "exhaustive", "--robust-length", "1"),
            *("-params", "learning_starts:50", "steps_per_iteration:150", "n_rollouts:4"),
        ],
        tmp_path,
    )
    assert "robust success (exhaustive)" in out
    run = tmp_path / "logs" / "arosac" / "RobustRooms-v0_1"
    model = AROSAC.load(run / "best_model.zip")
    assert type(model) is AROSAC and model.steps_per_iteration == 150
    assert AROSAC.load(run / "RobustRooms-v0.zip").num_timesteps >= 150


def test_optimize_scores_trials_by_robust_success(tmp_path):
    from robust_options.algos.rosac import ROSAC
    from robust_options.eval import evaluate

    _run(
        [
            *("train", "--algo", "rosac", "--env", "RobustRooms-v0", "-n", "200", "-f", "opt", "--seed", "0"),
            *("-optimize", "--n-trials", "2", "--n-evaluations", "1", "--eval-episodes", "6"),
            *("--sampler", "random", "--pruner", "none", "--storage", "study.log", "--study-name", "s"),
            *("--optimization-log-path", "trials", "-params", "learning_starts:100"),
            *("--robust-adversary", "mcts", "--robust-length", "2", "--mcts-simulations", "8", "--robust-seed", "3"),
        ],
        tmp_path,
    )
    storage = optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(tmp_path / "study.log")))
    trials = optuna.load_study(study_name="s", storage=storage).trials
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 2
    for trial in trials:
        assert 0.0 <= trial.value <= 1.0
        assert trial.user_attrs["robust_adversary"] == "mcts"
        assert trial.user_attrs["robust_n_episodes"] == 6 and trial.user_attrs["robust_length"] == 2
        model = ROSAC.load(tmp_path / "trials" / f"trial_{trial.number}" / "best_model.zip")
        assert model.lr_schedule(1.0) == pytest.approx(trial.params["learning_rate"])
        direct = evaluate(
            model, "RobustRooms-v0", "mcts", length=2, n_episodes=6, seed=3,
            adversary_kwargs={"n_simulations": 8}, progress_bar=False,
        )  # fmt: skip
        assert trial.value == direct.success_rate
        assert trial.user_attrs["robust_worst_task"] == list(direct.worst_task)
        np.testing.assert_allclose(trial.user_attrs["robust_success_interval"], direct.success_interval)


def test_record_video_record_training_and_push_to_hub_take_robust_options_algorithms(tmp_path, monkeypatch):
    pytest.importorskip("moviepy")  # rl-zoo3's VecVideoRecorder writes with it (the video extra)
    _run(
        [
            *("train", "--algo", "rosac", "--env", "RobustRooms-v0", "-n", "300", "-f", "logs", "--seed", "0"),
            *("--eval-freq", "-1", "--save-freq", "150", "-params", "learning_starts:100"),
        ],
        tmp_path,
    )
    run = tmp_path / "logs" / "rosac" / "RobustRooms-v0_1"
    assert sorted(p.name for p in run.glob("rl_model_*")) == ["rl_model_150_steps.zip", "rl_model_300_steps.zip"]
    _run(["record_video", "--algo", "rosac", "--env", "RobustRooms-v0", "-f", "logs", "-n", "20"], tmp_path)
    assert [p.name for p in (run / "videos").glob("*.mp4")] == [
        "final-model-rosac-RobustRooms-v0-step-0-to-step-20.mp4"
    ]
    # record_training's children (one record_video per checkpoint) and its ffmpeg joins.
    _run(["record_training", "--algo", "rosac", "--env", "RobustRooms-v0", "-f", "logs", "-n", "20"], tmp_path)
    videos = sorted(p.name for p in (run / "videos").glob("*.mp4"))
    assert "training.mp4" in videos and sum(name.startswith("checkpoint-") for name in videos) == 2, videos

    import huggingface_hub

    uploaded: dict[str, list[str]] = {}
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", lambda self, **kw: f"https://hf.invalid/{kw['repo_id']}")
    monkeypatch.setattr(
        huggingface_hub.HfApi, "snapshot_download", lambda self, repo_id, local_dir, **kw: os.makedirs(local_dir)
    )
    monkeypatch.setattr(
        huggingface_hub.HfApi,
        "upload_folder",
        lambda self, repo_id, folder_path, **kw: uploaded.update({repo_id: sorted(os.listdir(folder_path))}),
    )
    push = ["push_to_hub", "--algo", "rosac", "--env", "RobustRooms-v0", "-f", "logs", "-orga", "someone"]
    try:
        zoo.main([*push, "--no-render", "-n", "20"])
    except SystemExit as refusal:  # rl-zoo3 2.9 with sb3-team-hf-integration 3.2: its script cannot import
        assert "push_to_hub: rl-zoo3's script does not import" in str(refusal)
        assert isinstance(refusal.__cause__, ImportError)
    else:
        assert "rosac-RobustRooms-v0.zip" in uploaded["someone/rosac-RobustRooms-v0"]


def test_the_sac_baseline_trains_from_the_shipped_yaml_on_robust_envs_only(tmp_path):
    out = _run(
        [
            *("train", "--algo", "sac", "--env", "RobustRooms-v0", "-n", "300", "-f", "logs", "--seed", "0"),
            *("--eval-freq", "-1", "-params", "learning_starts:100"),
        ],
        tmp_path,
    )
    assert f"Loading hyperparameters from: {zoo.config_path('sac')}" in out
    from stable_baselines3 import SAC

    model = SAC.load(tmp_path / "logs" / "sac" / "RobustRooms-v0_1" / "RobustRooms-v0.zip")
    assert type(model.policy).__name__ == "MultiInputPolicy" and model.batch_size == 300
    # Another env keeps rl-zoo3's own sac.yml.
    out = _run(
        ["train", "--algo", "sac", "--env", "Pendulum-v1", "-n", "200", "-f", "logs", "--eval-freq", "-1"], tmp_path
    )
    assert zoo.config_path("sac") not in out
