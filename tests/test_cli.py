"""The robust-options command line: help, argument errors (exit code 2) and a train/evaluate/plot round trip."""

from __future__ import annotations

import argparse
import csv
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import robust_options
from cli_runner import run_cli
from robust_options.algos.registry import ALGORITHMS, AlgorithmSpec
from robust_options.cli import SHORT_ENV_NAMES, main, parse_assignment
from robust_options.envs.registry import get_env_info

TINY_SAC = [
    "--set",
    "learning_starts=50",
    "--set",
    "batch_size=32",
    "--set",
    "buffer_size=2000",
    "--set",
    "policy_kwargs={'net_arch': [32, 32]}",
]


@pytest.mark.parametrize("command", [[], ["train"], ["evaluate"], ["plot"], ["list"]])
def test_help_everywhere(command, capsys):
    code, out, _ = run_cli([*command, "--help"], capsys)
    assert code == 0
    assert out.startswith("usage: robust-options")
    if command == ["train"]:
        assert "--algo" in out and "sac" in out and "--set KEY=VALUE" in out


def test_console_script_is_installed():
    executable = shutil.which("robust-options")
    command = [executable] if executable else [sys.executable, "-m", "robust_options.cli"]
    done = subprocess.run([*command, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "train" in done.stdout and "evaluate" in done.stdout


def test_list_shows_the_registry_and_envs(capsys):
    code, out, _ = run_cli(["list"], capsys)
    assert code == 0
    assert "sac" in out
    for short, env_id in SHORT_ENV_NAMES.items():
        assert short in out and env_id in out
    # one column: every name, however long (f110_obstacle_testing), is padded to the same width
    rows = [line for line in out.splitlines() if line.startswith("  ")]
    second_column = {re.match(r"  \S+ +", line).end() for line in rows}
    assert len(second_column) == 1, second_column
    # each env's row names its evaluation defaults, the registry's (Ant-Rooms' smaller budget included)
    for short, env_id in SHORT_ENV_NAMES.items():
        info = get_env_info(env_id)
        row = next(line for line in rows if line.split()[:2] == [short, env_id])
        expected = (
            f"{info.evaluation_task_length} subtasks, {info.evaluation_episodes} episodes, "
            f"{info.mcts_simulations} simulations"
        )
        assert expected in re.sub(r" +", " ", row), row


def test_parse_assignment():
    assert parse_assignment("learning_rate=1e-3") == ("learning_rate", 1e-3)
    assert parse_assignment("policy_kwargs={'net_arch': [64, 64]}") == ("policy_kwargs", {"net_arch": [64, 64]})
    assert parse_assignment("ent_coef=auto") == ("ent_coef", "auto")
    assert parse_assignment("train_freq=(1, 'step')") == ("train_freq", (1, "step"))
    for bad in ("no_equals", "=1", "two words=1"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_assignment(bad)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "moon", "--algo", "sac", "--steps", "10"], "unknown environment 'moon'"),
        (["train", "rooms", "--algo", "ppo2", "--steps", "10"], "invalid choice: 'ppo2'"),
        (["train", "rooms", "--algo", "sac", "--steps", "0"], "must be at least 1"),
        (["train", "rooms", "--algo", "sac", "--steps", "ten"], "expected a positive integer"),
        (["train", "rooms", "--algo", "sac", "--steps", "10", "--set", "lr"], "expected key=value"),
        (
            ["train", "rooms", "--algo", "sac", "--steps", "10", "--eval-adversaries", "random,oracle"],
            "comma-separated list",
        ),
        (
            ["train", "rooms", "--algo", "sac", "--steps", "10", "--set", "no_such_hyperparameter=1"],
            "--set: could not build sac",
        ),
        # The refusal's field (RunConfigError.field) -> the option that sets it.
        (
            ["train", "rooms", "--algo", "sac", "--steps", "10", "--env-set", "max_episode_steps=None"],
            "--env-set: max_episode_steps=None keeps the registered cap",
        ),
        (
            ["train", "rooms", "--algo", "sac", "--steps", "10", "--set", "learning_rate={'schedule': 'cosine'}"],
            "--set: learning_rate as a schedule must be",
        ),
        (["train", "rooms", "--algo", "sac", "--steps", str(10**13)], "--steps: steps must be a positive integer"),
        (["train", "grid", "--algo", "sac", "--steps", "10"], "ENV: sac cannot train on RobustGridRooms-v0"),
        (["evaluate", "/nonexistent/run"], "has no run.json"),
        (["plot", "/nonexistent/run", "--out", "x.png"], "neither a run directory"),
        (["frobnicate"], "invalid choice"),
        ([], "required"),
    ],
)
def test_bad_arguments_exit_with_code_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(argv, capsys)
    assert code == 2
    assert message in err
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def trained_runs(tmp_path_factory):
    """Two tiny SAC runs on Rooms (seeds 0 and 1), trained through the CLI."""
    root = tmp_path_factory.mktemp("runs")
    runs = []
    for seed in (0, 1):
        out = root / f"rooms_sac_s{seed}"
        code = main(
            [
                "train",
                "rooms",
                "--algo",
                "sac",
                "--steps",
                "300",
                "--seed",
                str(seed),
                "--out",
                str(out),
                *TINY_SAC,
                "--eval-freq",
                "150",
                "--eval-episodes",
                "4",
                "--eval-length",
                "2",
                "--mcts-simulations",
                "10",
                "--checkpoint-freq",
                "100",
                "--no-progress",
            ]
        )
        assert code == 0
        runs.append(out)
    return runs


def test_train_writes_the_run_directory(trained_runs):
    out = trained_runs[0]
    run = json.loads((out / "run.json").read_text())
    assert run["env_id"] == "RobustRooms-v0" and run["algo"] == "sac" and run["seed"] == 0
    assert run["steps"] == 300 and run["num_timesteps"] == 300 and run["status"] == "finished"
    assert run["hyperparameters"]["learning_starts"] == 50
    assert run["hyperparameters"]["learning_rate"] == 1e-2  # the registry's Rooms default, not overridden
    assert run["hyperparameters"]["policy_kwargs"] == {"net_arch": [32, 32]}
    assert run["version"] == run["versions"]["robust_options"]
    # The code that trained it: the commit of the library's source tree (a git checkout here).
    source = Path(robust_options.__file__).resolve().parent
    head = subprocess.run(["git", "-C", str(source), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert run["code"]["commit"] == head.stdout.strip() and isinstance(run["code"]["dirty"], bool)
    assert run["eval"]["length"] == 2 and run["eval"]["adversaries"] == ["random", "mcts"]
    assert (out / "model.zip").is_file()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "model_100_steps.zip",
        "model_200_steps.zip",
        "model_300_steps.zip",
        "model_replay_buffer_300_steps.pkl",  # only the latest checkpoint keeps its replay buffer
        "model_state_100_steps.pkl",
        "model_state_200_steps.pkl",
        "model_state_300_steps.pkl",
    ]
    with open(out / "logs" / "progress.csv", newline="") as handle:  # SB3's logger output
        progress = list(csv.DictReader(handle))
    assert progress and "train/critic_loss" in progress[0] and "time/total_timesteps" in progress[0]
    assert run["logs"][0] == "csv"
    with open(out / "eval.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["timesteps"]) for r in rows] == [150, 300]
    assert run["final_evaluation"]["timesteps"] == 300


def test_train_refuses_to_overwrite_a_run(trained_runs, capsys):
    def stamps():
        # The empty lock file aside: taking the lock to look (filelock) opens it with O_TRUNC.
        return {p: p.stat().st_mtime_ns for p in trained_runs[0].rglob("*") if p.name != ".lock"}

    before = stamps()
    code, _, err = run_cli(["train", "rooms", "--algo", "sac", "--steps", "10", "--out", str(trained_runs[0])], capsys)
    assert code == 2 and "--overwrite" in err and "finished run" in err
    assert stamps() == before  # a refused call changes nothing
    code, _, err = run_cli(
        ["train", "rooms", "--algo", "sac", "--steps", "10", "--out", str(trained_runs[0]), "--resume"], capsys
    )
    assert code == 2 and "nothing to resume" in err


def test_evaluate_prints_a_table_and_writes_json(trained_runs, capsys, tmp_path):
    out = tmp_path / "result.json"
    code, stdout, _ = run_cli(
        [
            "evaluate",
            str(trained_runs[0]),
            "--adversary",
            "random",
            "--length",
            "2",
            "--episodes",
            "10",
            "--seed",
            "3",
            "--json",
            str(out),
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0
    assert "P(complete task)" in stdout and "mean subtasks completed" in stdout
    result = json.loads(out.read_text())
    assert result["adversary"] == "random" and result["n_episodes"] == 10 and result["length"] == 2
    assert result["algo"] == "sac" and result["seed"] == 3

    code, stdout, _ = run_cli(
        [
            "evaluate",
            str(trained_runs[0]),
            "--adversary",
            "exhaustive",
            "--length",
            "2",
            "--episodes",
            "2",
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0 and "worst task" in stdout
    exhaustive = json.loads((trained_runs[0] / "evaluation_exhaustive.json").read_text())
    assert len(exhaustive["task_success_rates"]) == 9

    code, stdout, _ = run_cli(
        [
            "evaluate",
            str(trained_runs[0]),
            "--adversary",
            "mcts",
            "--length",
            "2",
            "--episodes",
            "3",
            "--simulations",
            "12",
            "--model",
            str(trained_runs[0] / "checkpoints" / "model_100_steps.zip"),
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0
    # Named after the model evaluated: a checkpoint's result does not replace the final model's.
    assert not (trained_runs[0] / "evaluation_mcts.json").exists()
    mcts = json.loads((trained_runs[0] / "evaluation_mcts_model_100_steps.json").read_text())
    assert mcts["search"]["simulations"] == 12 and mcts["model"].endswith("model_100_steps.zip")


def test_evaluate_s_progress_bar_leaves_its_output_clean(trained_runs, capsys):
    """The bar draws on stderr: stdout starts with the result (it began with a blank line)."""
    args = ["evaluate", str(trained_runs[0]), "--adversary", "random", "--length", "2", "--episodes", "4"]
    code, stdout, _ = run_cli(args, capsys)
    assert code == 0 and stdout.splitlines()[0].startswith(("sac from", "rosac from"))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--length", "0"], "must be at least 1"),
        (["--adversary", "oracle"], "invalid choice: 'oracle'"),
        (["--adversary", "exhaustive", "--length", "12"], "exceed max_tasks"),
        (["--model", "/nonexistent.zip"], "no model file"),
    ],
)
def test_evaluate_bad_arguments(trained_runs, extra, message, capsys):
    code, _, err = run_cli(["evaluate", str(trained_runs[0]), *extra, "--no-progress"], capsys)
    assert code == 2 and message in err and "Traceback" not in err


def test_plot_groups_runs_by_algorithm(trained_runs, capsys, tmp_path):
    figure = tmp_path / "curves.png"
    code, stdout, _ = run_cli(["plot", *map(str, trained_runs), "--out", str(figure), "--title", "tiny"], capsys)
    assert code == 0 and "sac (2 runs)" in stdout
    assert figure.read_bytes().startswith(b"\x89PNG")
    code, _, err = run_cli(["plot", str(trained_runs[0]), "--out", str(tmp_path / "curves.gif")], capsys)
    assert code == 2 and "must end in one of" in err


def test_plot_and_evaluate_replace_a_file_only_when_asked(trained_runs, capsys, tmp_path):
    figure, result = tmp_path / "mine.png", tmp_path / "mine.json"
    figure.write_bytes(b"my figure")
    result.write_text("my notes")
    code, _, err = run_cli(["plot", str(trained_runs[0]), "--out", str(figure)], capsys)
    assert code == 2 and "--out: " in err and "--overwrite" in err and figure.read_bytes() == b"my figure"
    quick = ["--adversary", "random", "--length", "2", "--episodes", "2", "--no-progress"]
    code, _, err = run_cli(["evaluate", str(trained_runs[0]), *quick, "--json", str(result)], capsys)
    assert code == 2 and "--json: " in err and "--overwrite" in err and result.read_text() == "my notes"
    assert run_cli(["plot", str(trained_runs[0]), "--out", str(figure), "--overwrite"], capsys)[0] == 0
    assert figure.read_bytes().startswith(b"\x89PNG")
    assert run_cli(["evaluate", str(trained_runs[0]), *quick, "--json", str(result), "--overwrite"], capsys)[0] == 0
    assert json.loads(result.read_text())["n_episodes"] == 2


def test_file_system_errors_are_one_line_naming_the_path(trained_runs, capsys, tmp_path, monkeypatch):
    import errno
    import importlib
    import tempfile

    evaluate_module = importlib.import_module("robust_options.eval.evaluate")  # the package exports the function

    quick = ["--adversary", "random", "--length", "2", "--episodes", "2", "--no-progress"]

    # A folder evaluate cannot write into is refused before the evaluation (which may take hours), not after.
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    def must_not_run(*args, **kwargs):
        raise AssertionError("evaluated although the result could not be written")

    with monkeypatch.context() as patch:
        patch.setattr(tempfile, "TemporaryFile", read_only)
        patch.setattr(evaluate_module, "evaluate", must_not_run)
        code, _, err = run_cli(["evaluate", str(trained_runs[0]), *quick, "--json", str(tmp_path / "r.json")], capsys)
    assert code == 2 and f"--json: cannot write into {tmp_path} (Read-only file system)" in err

    # Disk full while writing: one line with the path, exit 1, no traceback.
    import robust_options._io as io_module

    def disk_full(path, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    with monkeypatch.context() as patch:
        patch.setattr(io_module, "write_json_atomic", disk_full)
        code, _, err = run_cli(["evaluate", str(trained_runs[0]), *quick, "--json", str(tmp_path / "r.json")], capsys)
    assert code == 1 and "Traceback" not in err
    assert err.strip() == f"robust-options evaluate: error: No space left on device: {tmp_path / 'r.json'}"


def test_a_sweep_manifest_that_is_not_one_is_refused(tmp_path, capsys):
    (tmp_path / "sweep.json").write_text("[1, 2, 3]")
    code, _, err = run_cli(["reproduce", "rooms", "--out", str(tmp_path), "--aggregate-only"], capsys)
    assert code == 2 and "is not a sweep manifest" in err and "Traceback" not in err


def test_a_model_file_given_as_the_run_folder_and_a_wrong_suffix_are_named_first(trained_runs, capsys, tmp_path):
    model = trained_runs[0] / "model.zip"
    code, _, err = run_cli(["evaluate", str(model), "--no-progress"], capsys)
    assert code == 2 and f"is a model file; give its run folder and the model: DIR {trained_runs[0]} --model" in err
    (tmp_path / "clip_paths.png").write_bytes(b"mine")  # exists, and the video name is wrong: the name comes first
    code, _, err = run_cli(["render", str(trained_runs[0]), "--out", str(tmp_path / "clip.png")], capsys)
    assert code == 2 and "--out: 'clip.png' must end in one of .gif, .mp4" in err


def test_algorithms_registered_at_run_time_are_accepted(monkeypatch, tmp_path, capsys):
    sac = ALGORITHMS["sac"]
    monkeypatch.setitem(
        ALGORITHMS,
        "sac_copy",
        AlgorithmSpec(
            name="sac_copy", description="a second name for SAC", make=sac.make, load=sac.load, defaults=sac.defaults
        ),
    )
    code, out, _ = run_cli(["train", "--help"], capsys)
    assert "sac_copy" in out
    run_dir = tmp_path / "copy"
    code, _, _ = run_cli(
        [
            "train",
            "RobustRooms-v0",
            "--algo",
            "SAC_COPY",
            "--steps",
            "60",
            "--out",
            str(run_dir),
            *TINY_SAC,
            "--eval-freq",
            "0",
            "--checkpoint-freq",
            "0",
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0
    run = json.loads((run_dir / "run.json").read_text())
    assert run["algo"] == "sac_copy" and not (run_dir / "eval.csv").exists()
    assert not (run_dir / "checkpoints").exists()


def test_train_keeps_the_best_model_and_evaluate_certifies_it(trained_runs, capsys):
    from robust_options.eval.callbacks import worst_case_score

    out = trained_runs[1]
    run = json.loads((out / "run.json").read_text())
    with open(out / "eval.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    scores = [worst_case_score({k: float(v) for k, v in row.items() if k.endswith("_success_rate")})[0] for row in rows]
    best = scores.index(max(scores))  # the first of the best
    record = json.loads((out / "best_model.json").read_text())
    assert record["timesteps"] == int(rows[best]["timesteps"]) == run["best_model"]["timesteps"]
    assert record["score"] == scores[best] and (out / "best_model.zip").is_file()

    code, stdout, _ = run_cli(
        ["evaluate", str(out), "--best", "--adversary", "random", "--length", "2", "--episodes", "4", "--no-progress"],
        capsys,
    )
    assert code == 0 and f"the one at {record['timesteps']} steps" in stdout and "certified here on seed 1" in stdout
    result = json.loads((out / "evaluation_random_best_model.json").read_text())
    assert result["seed"] == 1 and result["model"].endswith("best_model.zip")
    code, _, err = run_cli(["evaluate", str(out), "--best", "--seed", "0", "--no-progress"], capsys)
    assert code == 2 and "--seed: 0 is the seed that selected the best model" in err
    code, _, err = run_cli(["evaluate", str(out), "--best", "--model", str(out / "model.zip")], capsys)
    assert code == 2 and "not allowed with argument" in err


def test_train_says_which_model_it_kept(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "rooms", "--algo", "sac", "--steps", "100", "--out", str(out), *TINY_SAC]
    argv += ["--eval-freq", "50", "--eval-episodes", "2", "--eval-length", "2", "--mcts-simulations", "5"]
    code, stdout, _ = run_cli([*argv, "--no-progress"], capsys)
    assert code == 0
    best = json.loads((out / "best_model.json").read_text())
    assert f"kept {out / 'best_model.zip'}: the model at {best['timesteps']} steps" in stdout
    assert "of the run's 2 evaluations" in stdout and f"robust-options evaluate {out} --best" in stdout
