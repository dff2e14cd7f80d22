"""Run folders (robust_options.runs): Ctrl-C, refusals, --overwrite, exact resume, atomic writes, training logs."""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback

from robust_options._io import atomic_write, write_json_atomic, write_report
from robust_options.algos.registry import get_algorithm
from robust_options.runs import (
    RunConfig,
    RunConfigError,
    RunFolder,
    RunFolderError,
    latest_checkpoint,
    run_status,
    train_run,
)
from run_helpers import InterruptAt

TINY = dict(learning_starts=50, batch_size=16, buffer_size=2000, policy_kwargs={"net_arch": [16, 16]})
CLI = [sys.executable, "-m", "robust_options.cli"]
TINY_ARGS = [f"--set={key}={value!r}" for key, value in TINY.items()]


def config(out: Path, algo: str = "sac", steps: int = 200, **changes) -> RunConfig:
    settings = dict(
        env="rooms",
        algo=algo,
        steps=steps,
        seed=3,
        hyperparameters=dict(TINY),
        eval_freq=50,
        eval_episodes=4,
        eval_length=2,
        eval_adversaries=["random"],
        checkpoint_freq=100,
        progress=False,
        out=out,
    )
    settings.update(changes)
    return RunConfig(**settings)


def eval_rows(out: Path) -> list[dict[str, str]]:
    with open(out / "eval.csv", newline="") as handle:
        return [{k: v for k, v in row.items() if not k.endswith("time_s")} for row in csv.DictReader(handle)]


def parameters(out: Path, algo: str) -> dict[str, torch.Tensor]:
    return get_algorithm(algo).load(str(out / "model.zip")).policy.state_dict()


def same_parameters(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def cli_env() -> dict[str, str]:
    src = str(Path(__file__).resolve().parents[1] / "src")
    return {**os.environ, "PYTHONPATH": src, "OMP_NUM_THREADS": "1"}


# ---------------------------------------------------------------------------------- item 4: resume
@pytest.mark.parametrize("algo", ["sac", pytest.param("rosac", marks=pytest.mark.slow)])
def test_a_run_resumed_after_a_hard_interrupt_equals_an_uninterrupted_one(tmp_path, algo):
    reference = train_run(config(tmp_path / "a", algo), log=None)
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "b", algo), callbacks=[InterruptAt(157)], log=None)
    run = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run["status"] == "interrupted" and run["num_timesteps"] == 157 and run["latest_checkpoint"] == 100
    assert run_status(tmp_path / "b") == "interrupted"
    assert (tmp_path / "b" / "model.zip").is_file()  # the model as it stopped
    assert [int(r["timesteps"]) for r in eval_rows(tmp_path / "b")] == [50, 100, 150]

    resumed = train_run(config(tmp_path / "b", algo), resume=True, log=None)
    assert resumed["status"] == "finished" and resumed["resumed"][0]["from_steps"] == 100
    # Each part of the run records the code it ran: the start's is kept, the resume's beside it.
    assert resumed["code_at_start"] == run["code"] and resumed["resumed"][0]["code"] == resumed["code"]
    # And the machine, which precision="auto" and so the results depend on.
    assert resumed["machine_at_start"] == run["machine"] and resumed["resumed"][0]["machine"] == resumed["machine"]
    assert set(run["machine"]) == {"cpu", "cpus", "fast_bf16", "cuda"} and run["machine"]["cpus"] == os.cpu_count()
    # The row at 150 was written before the interruption and again after: it is there once.
    assert [int(r["timesteps"]) for r in eval_rows(tmp_path / "b")] == [50, 100, 150, 200]
    assert eval_rows(tmp_path / "b") == eval_rows(tmp_path / "a")
    assert same_parameters(parameters(tmp_path / "a", algo), parameters(tmp_path / "b", algo))
    assert resumed["final_evaluation"]["random_env_steps"] == reference["final_evaluation"]["random_env_steps"]
    assert (tmp_path / "b" / "logs" / "progress_from_100.csv").is_file()


def test_resume_refuses_a_changed_configuration_and_a_folder_without_checkpoints(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "b", steps=120), callbacks=[InterruptAt(110)], log=None)
    listing = sorted(p.name for p in (tmp_path / "b").rglob("*"))
    with pytest.raises(RunFolderError, match=r"resume: .*seed: run 3, asked 4"):
        train_run(config(tmp_path / "b", steps=120, seed=4), resume=True, log=None)
    with pytest.raises(RunFolderError, match="resume and overwrite"):
        train_run(config(tmp_path / "b", steps=120), resume=True, overwrite=True, log=None)
    assert sorted(p.name for p in (tmp_path / "b").rglob("*")) == listing
    assert latest_checkpoint(tmp_path / "b")[0] == 100

    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "c", steps=120, checkpoint_freq=0), callbacks=[InterruptAt(60)], log=None)
    with pytest.raises(RunFolderError, match="no complete checkpoint"):
        train_run(config(tmp_path / "c", steps=120, checkpoint_freq=0), resume=True, log=None)
    with pytest.raises(RunFolderError, match="holds no run to resume"):
        train_run(config(tmp_path / "absent"), resume=True, log=None)


# ---------------------------------------------------------------------------------- item 1: Ctrl-C
def test_ctrl_c_saves_marks_the_run_interrupted_exits_130_and_resumes_exactly(tmp_path):
    out = tmp_path / "run"
    argv = [
        *CLI,
        "train",
        "rooms",
        "--algo",
        "sac",
        "--steps",
        "300",
        "--seed",
        "3",
        *TINY_ARGS,
        "--eval-freq",
        "50",
        "--eval-episodes",
        "4",
        "--eval-length",
        "2",
        "--eval-adversaries",
        "random",
        "--checkpoint-freq",
        "100",
        "--no-progress",
        "--threads",
        "1",
        "--out",
        str(out),
    ]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env())
    deadline = time.monotonic() + 120
    while not (out / "checkpoints" / "model_state_100_steps.pkl").exists():
        assert process.poll() is None and time.monotonic() < deadline, process.communicate()
        time.sleep(0.05)
    assert run_status(out) == "running"  # the live process holds the lock
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr and "--resume" in stdout
    run = json.loads((out / "run.json").read_text())
    stopped = run["num_timesteps"]
    assert run["status"] == "interrupted" and 100 <= stopped < 300
    # The first Ctrl-C finishes the step and checkpoints there, so resuming loses nothing.
    assert latest_checkpoint(out)[0] == stopped == run["latest_checkpoint"]
    assert (out / "model.zip").is_file()
    assert (out / "checkpoints" / f"model_replay_buffer_{stopped}_steps.pkl").is_file()

    done = subprocess.run([*argv, "--resume"], capture_output=True, text=True, env=cli_env(), timeout=300)
    assert done.returncode == 0, done.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "finished" and run["num_timesteps"] == 300
    steps = [int(r["timesteps"]) for r in eval_rows(out)]
    assert steps == list(range(50, 301, 50))

    reference = tmp_path / "reference"
    train_run(config(reference, steps=300), log=None)
    assert eval_rows(out) == eval_rows(reference)
    assert same_parameters(parameters(out, "sac"), parameters(reference, "sac"))


def test_train_out_dir_resume_alone_continues_the_run_as_its_run_json_says(tmp_path, capsys):
    from cli_runner import run_cli

    folder = tmp_path / "run"
    settings = dict(steps=200, eval_adversaries=["random", "mcts"], mcts_simulations=8)
    with pytest.raises(KeyboardInterrupt):
        train_run(config(folder, **settings), callbacks=[InterruptAt(157)], log=None)
    # A differing option is named by its flag, not as a dict dump.
    code, _, err = run_cli(["train", "--out", str(folder), "--resume", "--mcts-parallel", "4", "--no-progress"], capsys)
    assert code == 2 and "--mcts-parallel: the run's 16, asked 4" in err and "Traceback" not in err
    code, _, err = run_cli(["train", "--out", str(folder), "--resume", "--set", "batch_size=8"], capsys)
    assert code == 2 and "--set batch_size: the run's 16, asked 8" in err
    code, _, err = run_cli(["train", "--out", str(folder), "--resume", "--no-progress", "--threads", "1"], capsys)
    assert code == 0, err
    train_run(config(tmp_path / "reference", **settings), log=None)
    assert eval_rows(folder) == eval_rows(tmp_path / "reference")
    assert same_parameters(parameters(folder, "sac"), parameters(tmp_path / "reference", "sac"))
    code, _, err = run_cli(["train", "rooms", "--no-progress"], capsys)
    assert code == 2 and "--algo, --steps: required (or continue a run with --out DIR --resume)" in err


# ---------------------------------------------------------------------------------- items 2, 3: folders
def fake_run(folder: Path, status: str = "running") -> None:
    """A run folder as an interrupted run leaves it (run.json says running; no process holds the lock)."""
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "checkpoints" / "model_100_steps.zip").write_bytes(b"old")
    (folder / "eval.csv").write_text("timesteps,random_success_rate\n100,0.5\n")
    (folder / "evaluation_random.json").write_text("{}")
    (folder / "run.json").write_text(json.dumps({"status": status, "algo": "rosac", "seed": 9}))


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file's bytes, the lock file aside (a refused request may leave an empty ``.lock``)."""
    files = (p for p in folder.rglob("*") if p.is_file() and p.name != ".lock")
    return {str(p.relative_to(folder)): p.read_bytes() for p in files}


def test_a_folder_holding_an_interrupted_run_is_refused_unchanged_through_the_cli(tmp_path):
    folder = tmp_path / "run"
    fake_run(folder)
    assert run_status(folder) == "interrupted"  # "running", but no process holds the lock
    before = snapshot(folder)
    base = [*CLI, "train", "rooms", "--algo", "sac", "--steps", "40", "--out", str(folder), "--no-progress"]
    done = subprocess.run(base, capture_output=True, text=True, env=cli_env(), timeout=120)
    assert done.returncode == 2 and "interrupted run" in done.stderr and "--resume" in done.stderr
    assert "Traceback" not in done.stderr and snapshot(folder) == before

    # --overwrite clears the folder: no stale eval.csv, checkpoints or evaluation JSON remain.
    quick = [*TINY_ARGS, "--eval-freq", "0", "--checkpoint-freq", "0", "--threads", "1"]
    done = subprocess.run([*base, *quick, "--overwrite"], capture_output=True, text=True, env=cli_env(), timeout=120)
    assert done.returncode == 0, done.stderr
    assert "learning_starts=50 >= steps=40" in done.stderr  # issue 17: a run that would make no update says so
    assert "warning: learning_starts=50" in done.stderr and "runs.py" not in done.stderr  # advice, not a source line
    assert sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")) == ["logs", "model.zip", "run.json"]
    run = json.loads((folder / "run.json").read_text())
    assert run["algo"] == "sac" and run["status"] == "finished"


def test_folders_that_are_not_run_folders_are_refused(tmp_path):
    stranger = tmp_path / "mine"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("keep me")
    for overwrite in (False, True):
        with pytest.raises(RunFolderError, match=r"out: .*notes\.txt"):
            train_run(config(stranger), overwrite=overwrite, log=None)
    assert (stranger / "notes.txt").read_text() == "keep me"
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(RunFolderError, match=r"out: .* is not a directory"):
        train_run(config(a_file), log=None)


# ---------------------------------------------------------------------------------- issue 33: races and starts
@contextlib.contextmanager
def locked_by_another(folder: Path):
    """Hold ``folder/.lock`` as another training process would (flock binds an open file, not a process)."""
    with open(folder / ".lock", "a") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def test_a_folder_another_process_holds_is_refused_before_anything_is_read_or_cleared(tmp_path):
    folder = tmp_path / "run"
    train_run(config(folder, steps=100), log=None)
    before = snapshot(folder)
    # A finished run folder whose lock another process has just taken (it is in its start-up,
    # before it writes run.json): --overwrite must not clear the folder under it.
    with locked_by_another(folder):
        with pytest.raises(RunFolderError, match="another process is training"):
            train_run(config(folder, steps=100, seed=7), overwrite=True, log=None)
        assert (folder / ".lock").is_file()
    assert snapshot(folder) == before


def test_two_overwrites_at_once_never_mix_two_runs_in_one_folder(tmp_path):
    folder = tmp_path / "run"
    train_run(config(folder, steps=100), log=None)

    def argv(seed: int) -> list[str]:
        return [
            *CLI, "train", "rooms", "--algo", "sac", "--steps", "300", "--seed", str(seed), *TINY_ARGS,
            "--eval-freq", "50", "--eval-episodes", "2", "--eval-length", "2", "--eval-adversaries", "random",
            "--checkpoint-freq", "0", "--no-progress", "--threads", "1", "--out", str(folder), "--overwrite",
        ]  # fmt: skip

    processes = {seed: subprocess.Popen(argv(seed), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                        env=cli_env()) for seed in (0, 7)}  # fmt: skip
    outcomes = {seed: (process.wait(timeout=300), process.communicate()[1]) for seed, process in processes.items()}
    for code, stderr in outcomes.values():
        assert code == 0 or (code == 2 and "another process is training" in stderr), stderr
    winners = [seed for seed, (code, _) in outcomes.items() if code == 0]
    assert winners  # one trained, or both did, one after the other
    run = json.loads((folder / "run.json").read_text())
    assert run["status"] == "finished" and run["seed"] in winners
    # One run's rows, in order: no row of the other seed, none twice.
    assert [int(row["timesteps"]) for row in eval_rows(folder)] == list(range(50, 301, 50))
    assert len(list((folder / "logs").glob("progress*.csv"))) == 1


def test_every_state_a_killed_start_leaves_is_trained_into_again(tmp_path):
    # Killed before its first run.json: nothing but the lock file and a half-written file.
    folder = tmp_path / "early"
    folder.mkdir()
    (folder / ".lock").touch()
    (folder / ".run.json.k1ll3d_x.tmp").write_text('{"stat')
    train_run(config(folder, steps=100), log=None)  # neither --overwrite nor --resume needed
    assert run_status(folder) == "finished" and not list(folder.glob("*.tmp"))

    # SIGKILL as soon as run.json exists (the folder's first file after the lock).
    folder = tmp_path / "killed"
    argv = [*CLI, "train", "rooms", "--algo", "sac", "--steps", "300", *TINY_ARGS, "--eval-freq", "0",
            "--checkpoint-freq", "0", "--no-progress", "--threads", "1", "--out", str(folder)]  # fmt: skip
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=cli_env())
    deadline = time.monotonic() + 120
    while not (folder / "run.json").exists():
        assert process.poll() is None and time.monotonic() < deadline
        time.sleep(0.005)
    process.kill()
    process.wait(timeout=60)
    assert run_status(folder) == "interrupted"
    done = subprocess.run([*argv, "--resume"], capture_output=True, text=True, env=cli_env(), timeout=120)
    assert done.returncode == 2 and "no complete checkpoint" in done.stderr and "--overwrite" in done.stderr
    done = subprocess.run([*argv, "--overwrite"], capture_output=True, text=True, env=cli_env(), timeout=120)
    assert done.returncode == 0, done.stderr
    assert run_status(folder) == "finished"


def test_an_overwrite_interrupted_while_clearing_leaves_a_run_folder(tmp_path, monkeypatch):
    folder = tmp_path / "run"
    train_run(config(folder, steps=100), log=None)
    real_rmtree = shutil.rmtree

    def failing_rmtree(path, *args, **kwargs):
        raise OSError(f"disk gone while removing {path}")

    monkeypatch.setattr(shutil, "rmtree", failing_rmtree)
    with pytest.raises(OSError, match="disk gone"):
        train_run(config(folder, steps=100, seed=7), overwrite=True, log=None)
    monkeypatch.setattr(shutil, "rmtree", real_rmtree)
    # run.json goes last, so the half-cleared folder is still a run folder that --overwrite takes.
    assert run_status(folder) == "finished"
    run = train_run(config(folder, steps=100, seed=7), overwrite=True, log=None)
    assert run["seed"] == 7 and run["status"] == "finished"


def test_a_resume_removes_the_temporary_files_of_killed_writes(tmp_path):
    folder = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train_run(config(folder, steps=200), callbacks=[InterruptAt(157)], log=None)
    stale = [folder / ".run.json.abcd_123.tmp", folder / "checkpoints" / ".model_200_steps.zip.x1y2z3w4.tmp"]
    for path in stale:
        path.write_bytes(b"half")
    train_run(config(folder, steps=200), resume=True, log=None)
    assert not any(path.exists() for path in stale)


def test_a_refused_request_leaves_no_folder_and_no_lock_behind(tmp_path):
    with pytest.raises(RunFolderError, match="holds no run to resume"):
        train_run(config(tmp_path / "new" / "deeper" / "run"), resume=True, log=None)
    assert not (tmp_path / "new").exists()
    stranger = tmp_path / "mine"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("keep me")
    with pytest.raises(RunFolderError, match="not a run folder"):
        train_run(config(stranger), overwrite=True, log=None)
    assert sorted(p.name for p in stranger.iterdir()) == ["notes.txt"]


# ---------------------------------------------------------------------------------- issue 30: RunFolder, fields
def checkpoint_files(folder: Path, steps: int, *, model: bool = True, state: bool = True, buffer: bool = False) -> None:
    """Hand-made checkpoint files (their contents are never read by RunFolder)."""
    checkpoints = folder / "checkpoints"
    checkpoints.mkdir(parents=True, exist_ok=True)
    for wanted, name in ((model, "model_{}_steps.zip"), (state, "model_state_{}_steps.pkl"),
                         (buffer, "model_replay_buffer_{}_steps.pkl")):  # fmt: skip
        if wanted:
            (checkpoints / name.format(steps)).write_bytes(b"x")


def test_the_run_folder_reads_statuses_and_checkpoints_of_hand_made_folders(tmp_path):
    folder = RunFolder(tmp_path / "run")
    assert folder.status() == "absent" and folder.latest_checkpoint() is None and folder.read_run() is None
    assert not (tmp_path / "run").exists()  # reading makes nothing, not even the lock file
    for written, read in (("running", "interrupted"), ("interrupted", "interrupted"), ("finished", "finished"),
                          ("exploded", "interrupted")):  # fmt: skip
        shutil.rmtree(tmp_path / "run", ignore_errors=True)
        fake_run(tmp_path / "run", status=written)
        assert folder.status() == read == run_status(tmp_path / "run")
        assert not folder.is_locked() and not (tmp_path / "run" / ".lock").exists()
    with locked_by_another(tmp_path / "run"):
        (tmp_path / "run" / "run.json").write_text(json.dumps({"status": "running"}))
        assert folder.is_locked() and folder.status() == "running"
    assert folder.status() == "interrupted"  # its process died without saying so
    # Complete checkpoints (a model and, written last, the state file) count; the latest wins.
    assert folder.latest_checkpoint() is None  # fake_run's model_100_steps.zip has no state file
    checkpoint_files(tmp_path / "run", 200, buffer=True)
    checkpoint_files(tmp_path / "run", 300)
    checkpoint_files(tmp_path / "run", 400, model=False)
    checkpoint_files(tmp_path / "run", 500, state=False, buffer=True)
    steps, files = folder.latest_checkpoint()
    assert steps == 300 == latest_checkpoint(tmp_path / "run")[0] and set(files) == {"model", "state"}
    assert set(RunFolder(tmp_path / "run").latest_checkpoint()[1]) == {"model", "state"}
    folder.drop_checkpoints_after(200)
    assert folder.latest_checkpoint()[0] == 200 and set(folder.latest_checkpoint()[1]) == {
        "model", "state", "replay_buffer"
    }  # fmt: skip
    (tmp_path / "run" / "run.json").write_text('{"status": "runn')
    with pytest.raises(RunFolderError, match=r"out: .*run\.json is not readable JSON") as refused:
        folder.status()
    assert refused.value.field == "out"


def test_the_run_folder_prepares_only_what_the_request_allows_changing_nothing(tmp_path):
    def refused(folder: RunFolder, match: str, **request) -> RunFolderError:
        before = snapshot(folder.path)
        with pytest.raises(RunFolderError, match=match) as caught:
            folder.prepare(**{"resume": False, "overwrite": False, **request})
        assert snapshot(folder.path) == before and caught.value.field == "out"
        assert str(caught.value) == f"out: {caught.value.reason}"
        return caught.value

    empty = RunFolder(tmp_path / "empty")
    empty.path.mkdir()
    (empty.path / ".lock").touch()
    (empty.path / ".run.json.k1ll3d_x.tmp").write_text("{")  # the tool's own files: still empty
    assert empty.prepare(resume=False, overwrite=False) == "absent"
    refused(empty, "holds no run to resume", resume=True)
    stranger = RunFolder(tmp_path / "mine")
    stranger.path.mkdir()
    (stranger.path / "notes.txt").write_text("keep me")
    for overwrite in (False, True):
        refused(stranger, r"notes\.txt\) but no run\.json, so it is not a run folder", overwrite=overwrite)
    interrupted = RunFolder(tmp_path / "interrupted")
    fake_run(interrupted.path)
    refused(interrupted, "already holds a interrupted run .*--overwrite to replace it or --resume")
    assert interrupted.prepare(resume=False, overwrite=True) == "interrupted"
    refused(interrupted, "no complete checkpoint to resume from", resume=True)
    checkpoint_files(interrupted.path, 100)
    assert interrupted.prepare(resume=True, overwrite=False) == "interrupted"
    finished = RunFolder(tmp_path / "finished")
    fake_run(finished.path, status="finished")
    refused(finished, "already holds a finished run .*--overwrite to replace it$")
    refused(finished, "is finished; nothing to resume", resume=True)
    assert finished.prepare(resume=False, overwrite=True) == "finished"


def test_the_run_folder_lock_is_exclusive_and_a_refusal_leaves_the_folder_as_it_was(tmp_path):
    folder = RunFolder(tmp_path / "new" / "deeper" / "run")
    with folder.lock():
        assert folder.is_locked() and (folder.path / ".lock").is_file()
        with pytest.raises(RunFolderError, match="another process is training in") as refused:
            with RunFolder(folder.path).lock():
                pass
        assert refused.value.field == "out"
    assert not folder.is_locked() and sorted(p.name for p in folder.path.iterdir()) == [".lock"]
    with pytest.raises(RunFolderError, match="refused"):
        with RunFolder(tmp_path / "other" / "deeper" / "run").lock():
            raise RunFolderError("refused", field="resume")
    assert not (tmp_path / "other").exists()  # the folders it made are gone again
    stranger = RunFolder(tmp_path / "mine")
    stranger.path.mkdir()
    (stranger.path / "notes.txt").write_text("keep me")
    with pytest.raises(RunFolderError), stranger.lock():
        stranger.prepare(resume=False, overwrite=True)
    assert sorted(p.name for p in stranger.path.iterdir()) == ["notes.txt"]  # not even a lock file
    run = RunFolder(tmp_path / "run")
    fake_run(run.path)
    with pytest.raises(KeyboardInterrupt), run.lock():
        raise KeyboardInterrupt
    assert (run.path / ".lock").is_file() and (run.path / "run.json").is_file()  # a run folder keeps its lock
    with run.lock():
        run.clear()
        assert sorted(p.name for p in run.path.iterdir()) == [".lock"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="is not a directory") as refused, RunFolder(tmp_path / "file").lock():
        pass
    assert refused.value.field == "out"


@pytest.mark.parametrize(
    ("changes", "request_", "error", "field", "message"),
    [
        (dict(steps=0), {}, RunConfigError, "steps", "steps must be a positive integer"),
        (dict(eval_episodes=-1), {}, RunConfigError, "eval_episodes", "eval_episodes must be a positive integer"),
        (dict(eval_adversaries=["oracle"]), {}, RunConfigError, "eval_adversaries", "eval_adversaries must list"),
        (dict(env="moon"), {}, RunConfigError, "env", "env: unknown environment 'moon'"),
        (dict(algo="ppo2"), {}, RunConfigError, "algo", "algo: unknown algorithm 'ppo2'"),
        (dict(hyperparameters={"no_such_hyperparameter": 1}), {}, RunConfigError, "hyperparameters",
         "hyperparameters: could not build sac with hyperparameters"),
        (dict(hyperparameters={"learning_rate": {"schedule": "cosine"}}), {}, RunConfigError,
         "hyperparameters.learning_rate", "hyperparameters: learning_rate as a schedule must be"),
        (dict(env_kwargs={"max_episode_steps": None}), {}, RunConfigError, "env_kwargs.max_episode_steps",
         "env_kwargs: max_episode_steps=None keeps the registered cap"),
        (dict(env="grid", hyperparameters={}), {}, RunConfigError, "env", "env: sac cannot train on RobustGridRooms"),
        (dict(env="grid"), {}, RunConfigError, "env", "env: sac cannot train on RobustGridRooms"),
        ({}, dict(resume=True, overwrite=True), RunFolderError, "resume", "resume: resume and overwrite exclude"),
        ({}, dict(resume=True), RunFolderError, "out", "out: .* holds no run to resume"),
    ],
)  # fmt: skip
def test_a_refusal_names_its_field(tmp_path, changes, request_, error, field, message):
    with pytest.raises(error, match=message) as refused:
        train_run(config(tmp_path / "run", **changes), **request_, log=None)
    assert refused.value.field == field and refused.value.reason in str(refused.value)
    assert not (tmp_path / "run").exists()


def test_a_refusal_keeps_its_field_through_pickling(tmp_path):
    """Errors cross processes pickled (Ray's backend): the field, the reason and the differences come along."""
    import pickle

    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "b", steps=120), callbacks=[InterruptAt(110)], log=None)
    with pytest.raises(RunFolderError) as refused:
        train_run(config(tmp_path / "b", steps=120, seed=4), resume=True, log=None)
    copied = pickle.loads(pickle.dumps(refused.value))
    assert (copied.field, copied.reason, str(copied)) == ("resume", refused.value.reason, str(refused.value))
    assert copied.differences == [("seed", 3, 4)]
    with pytest.raises(RunFolderError, match="steps: 90 is below the 100 steps") as refused:
        train_run(config(tmp_path / "b", steps=90), resume=True, log=None)
    assert refused.value.field == "steps"


# ---------------------------------------------------------------------------------- issue 33: what --resume trusts
class RunsACommand:
    """Unpickled by plain ``pickle``, this touches a file: a crafted checkpoint's payload."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture
def interrupted_run(tmp_path) -> Path:
    folder = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train_run(config(folder, steps=200), callbacks=[InterruptAt(157)], log=None)
    return folder


def test_a_crafted_state_file_or_replay_buffer_runs_nothing(interrupted_run, tmp_path):
    import pickle

    marker = tmp_path / "pwned"
    checkpoints = interrupted_run / "checkpoints"
    state_path = checkpoints / "model_state_100_steps.pkl"
    state = pickle.loads(state_path.read_bytes())
    for path, payload in (
        (state_path, pickle.dumps({**state, "eval_rows": RunsACommand(marker)})),
        (state_path, pickle.dumps({**state, "envs": pickle.dumps([RunsACommand(marker)])})),
        (checkpoints / "model_replay_buffer_100_steps.pkl", pickle.dumps(RunsACommand(marker))),
    ):
        original = path.read_bytes()
        path.write_bytes(payload)
        if path.name.startswith("model_replay_buffer"):
            # Its digest in the state file is refused first; with a matching digest, the pickle itself is.
            forged = {**state, "sha256": {**state["sha256"], "replay_buffer": hashlib.sha256(payload).hexdigest()}}
            state_path.write_bytes(pickle.dumps(forged))
        with pytest.raises(RunFolderError, match=r"posix\.system .*never code"):
            train_run(config(interrupted_run, steps=200), resume=True, log=None)
        assert not marker.exists()
        path.write_bytes(original)
        state_path.write_bytes(pickle.dumps(state))
    # The untouched checkpoint still resumes.
    assert train_run(config(interrupted_run, steps=200), resume=True, log=None)["status"] == "finished"


def test_a_crafted_model_zip_runs_nothing(interrupted_run, tmp_path):
    import base64
    import pickle
    import zipfile

    marker = tmp_path / "pwned"
    checkpoints = interrupted_run / "checkpoints"
    zip_path = checkpoints / "model_100_steps.zip"
    with zipfile.ZipFile(zip_path) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    data["lr_schedule"] = {":serialized:": base64.b64encode(pickle.dumps(RunsACommand(marker))).decode()}
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(zip_path, "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    state_path = checkpoints / "model_state_100_steps.pkl"
    state = pickle.loads(state_path.read_bytes())
    state["sha256"]["model"] = hashlib.sha256(zip_path.read_bytes()).hexdigest()  # a forger matches it too
    state_path.write_bytes(pickle.dumps(state))
    with pytest.raises(RunFolderError, match=r"lr_schedule.*posix\.system"):
        train_run(config(interrupted_run, steps=200), resume=True, log=None)
    assert not marker.exists()


def test_a_swapped_or_damaged_checkpoint_is_refused_with_its_name(interrupted_run, tmp_path):
    import pickle

    checkpoints = interrupted_run / "checkpoints"
    zip_path, state_path = checkpoints / "model_100_steps.zip", checkpoints / "model_state_100_steps.pkl"
    original_zip, original_state = zip_path.read_bytes(), state_path.read_bytes()
    # Another run's model ([8, 8], not this run's [16, 16]) in place of the one trained on.
    other = tmp_path / "other"
    train_run(config(other, steps=100, hyperparameters={**TINY, "policy_kwargs": {"net_arch": [8, 8]}}), log=None)
    zip_path.write_bytes((other / "checkpoints" / "model_100_steps.zip").read_bytes())
    with pytest.raises(RunFolderError, match=r"model_100_steps\.zip is not the file saved with .*SHA-256"):
        train_run(config(interrupted_run, steps=200), resume=True, log=None)
    zip_path.write_bytes(original_zip)
    # Another run's state file (seed 3 against this run's seed 3, but other hyperparameters).
    state_path.write_bytes((other / "checkpoints" / "model_state_100_steps.pkl").read_bytes())
    with pytest.raises(RunFolderError, match="belongs to another run"):
        train_run(config(interrupted_run, steps=200), resume=True, log=None)
    # Damaged files: a traceback before (EOFError, UnpicklingError, BadZipFile), a message now.
    for path, damaged in ((state_path, original_state[:100]), (state_path, b"not a pickle"), (zip_path, b"PK")):
        state_path.write_bytes(original_state)
        path.write_bytes(damaged)
        with pytest.raises(RunFolderError, match=r"resume: .*(cannot be read|SHA-256).*--overwrite"):
            train_run(config(interrupted_run, steps=200), resume=True, log=None)
    zip_path.write_bytes(original_zip)
    state_path.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(RunFolderError, match="is not a checkpoint's state file"):
        train_run(config(interrupted_run, steps=200), resume=True, log=None)


# ---------------------------------------------------------------------------------- item 5: atomic writes
def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "run.json"
    write_json_atomic(path, {"status": "finished"})
    with pytest.raises(RuntimeError), atomic_write(path) as handle:
        handle.write('{"status": "runn')
        raise RuntimeError("killed mid-write")
    assert json.loads(path.read_text()) == {"status": "finished"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]  # no temporary file left behind
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()


def test_renders_are_written_atomically_with_the_usual_permissions(tmp_path):
    import numpy as np

    from robust_options._io import is_temporary
    from robust_options.eval.render import write_video

    out = write_video(np.zeros((3, 8, 8, 3), dtype=np.uint8), tmp_path / "clip.gif")
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.gif"]
    assert is_temporary(".clip.gif.ab12cd34.tmp.gif") and is_temporary(".run.json.ab12cd34.tmp")


def test_a_report_stem_with_dots_keeps_its_whole_name(tmp_path):
    (tmp_path / "lr0.json").write_text("another run's file\n")
    paths = write_report(tmp_path / "results" / "lr0.003", {"lr": 0.003}, "# lr 0.003")
    assert paths == (tmp_path / "results" / "lr0.003.json", tmp_path / "results" / "lr0.003.md")
    assert json.loads(paths[0].read_text()) == {"lr": 0.003} and paths[1].read_text() == "# lr 0.003\n"
    assert (tmp_path / "lr0.json").read_text() == "another run's file\n"


def test_json_data_gives_plain_json_of_numpy_tuples_and_non_finite_floats():
    import numpy as np

    from robust_options._io import json_data

    value = {
        "scalars": (np.int64(3), np.float32(0.5), np.bool_(True)),
        "array": np.arange(4).reshape(2, 2),
        "non_finite": [float("nan"), float("inf"), np.float64("-inf")],
        1: None,
    }
    expected = {"scalars": [3, 0.5, True], "array": [[0, 1], [2, 3]], "non_finite": [None, None, None], "1": None}
    assert json_data(value) == expected
    assert json.loads(json.dumps(json_data(value), allow_nan=False)) == expected  # strict JSON
    with pytest.raises(TypeError, match="object is not JSON data"):
        json_data({"env": object()})
    assert json_data({"env": range(2)}, default=repr) == {"env": "range(0, 2)"}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


WRITER = """
import sys
from robust_options._io import write_json_atomic
i = 0
while True:
    write_json_atomic(sys.argv[1], {"i": i, "padding": "x" * 200_000})
    i += 1
"""


def test_a_kill_at_any_moment_leaves_a_readable_file(tmp_path):
    path = tmp_path / "run.json"
    process = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], env=cli_env())
    try:
        deadline = time.monotonic() + 60
        while not path.exists():  # the writer is starting (imports)
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        versions = set()
        for delay in (0.05, 0.11, 0.02, 0.07, 0.13, 0.03):
            time.sleep(delay)
            process.send_signal(signal.SIGSTOP)  # a frozen writer shows what a kill at this moment would leave
            record = json.loads(path.read_text())
            assert record["padding"] == "x" * 200_000
            versions.add(record["i"])
            process.send_signal(signal.SIGCONT)
    finally:
        process.kill()
        process.wait()
    assert len(versions) > 1  # it was caught at different moments of its writing
    assert json.loads(path.read_text())["padding"] == "x" * 200_000  # and a kill too leaves the file whole


# ---------------------------------------------------------------------------------- issue 17 item 3: logs
def test_training_logs_and_the_learning_starts_warning(tmp_path):
    with pytest.warns(RuntimeWarning, match="learning_starts=50 >= steps=40"):
        run = train_run(config(tmp_path / "r", steps=40, eval_freq=0, checkpoint_freq=0, tensorboard=False), log=None)
    assert run["logs"] == ["csv"] and "learning_starts" in run["warnings"][0]
    assert (tmp_path / "r" / "logs" / "progress.csv").is_file()
    assert not (tmp_path / "r" / "logs" / "tensorboard").exists()
    run = train_run(config(tmp_path / "t", steps=60, eval_freq=0, checkpoint_freq=0, tensorboard=True), log=None)
    assert run["logs"] == ["csv", "tensorboard"]
    assert any(p.name.startswith("events.out.tfevents") for p in (tmp_path / "t" / "logs" / "tensorboard").iterdir())


def test_tensorboard_forced_without_tensorboard_is_refused(tmp_path, monkeypatch):
    from robust_options._runs import build as _build

    monkeypatch.setattr(_build, "_tensorboard_available", lambda: False)
    with pytest.raises(RunConfigError, match="tensorboard: tensorboard is not installed") as refused:
        train_run(config(tmp_path / "r", steps=60, eval_freq=0, checkpoint_freq=0, tensorboard=True), log=None)
    assert refused.value.field == "tensorboard"
    run = train_run(config(tmp_path / "s", steps=60, eval_freq=0, checkpoint_freq=0), log=None)
    assert run["logs"] == ["csv"]


# AROSAC and its baselines in iterations of 40 steps per subtask, trained in the run's process.
AROSAC_TINY = dict(TINY, learning_starts=20, steps_per_iteration=40, backend="sequential")


class InterruptAfter(BaseCallback):
    """Raise KeyboardInterrupt once ``num_timesteps`` reaches ``steps`` (AROSAC counts whole iterations)."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.steps:
            raise KeyboardInterrupt
        return True


@pytest.mark.parametrize("algo", ["arosac", "naive"])
def test_arosac_and_its_baselines_resume_exactly_from_an_iteration_end(tmp_path, algo):
    hyperparameters = dict(AROSAC_TINY, **({} if algo == "naive" else {"n_rollouts": 2}))
    settings = dict(hyperparameters=hyperparameters, steps=330, eval_freq=120, checkpoint_freq=120)
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "r", algo, **settings), callbacks=[InterruptAfter(250)], log=None)
    stopped = json.loads((tmp_path / "r" / "run.json").read_text())
    assert stopped["status"] == "interrupted" and stopped["latest_checkpoint"] is not None
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        run = train_run(config(tmp_path / "r", algo, **settings), resume=True, log=None)
    assert run["status"] == "finished" and run["num_timesteps"] >= 330
    assert run["resumed"][0]["exact"] is True and run["resumed"][0]["from_steps"] == stopped["latest_checkpoint"]
    # The subtask SACs' step counters come back: rebuilt at 0, they acted at random for another
    # learning_starts steps and the second iteration differed.
    train_run(config(tmp_path / "reference", algo, **settings), log=None)
    assert eval_rows(tmp_path / "r") == eval_rows(tmp_path / "reference")
    assert same_parameters(parameters(tmp_path / "r", algo), parameters(tmp_path / "reference", algo))
    steps = [int(r["timesteps"]) for r in eval_rows(tmp_path / "r")]
    # Evaluations and checkpoints wait for the end of the iteration whose networks they hold.
    model = get_algorithm(algo).load(str(tmp_path / "r" / "model.zip"))
    ends = {record["num_timesteps"] for record in model.iteration_log}
    saved = {int(path.name.split("_")[1]) for path in (tmp_path / "r" / "checkpoints").glob("model_*_steps.zip")}
    assert len(steps) >= 2 and set(steps) <= ends and saved and saved <= ends


class CtrlCAfter(BaseCallback):
    """Send this process a SIGINT (a Ctrl-C: train_run then stops at the next resumable point) once past ``steps``."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps
        self.sent = False

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.steps and not self.sent:
            self.sent = True
            os.kill(os.getpid(), signal.SIGINT)
        return True


def test_a_ctrl_c_after_training_ended_lets_the_run_finish(tmp_path, monkeypatch):
    from robust_options._runs import execute as runs_module  # the execute step saves the final model

    real_save = runs_module.save_model_atomic

    def save_after_a_ctrl_c(model, path):
        if path.name == "model.zip":  # the final save, after learn returned
            os.kill(os.getpid(), signal.SIGINT)
        real_save(model, path)

    monkeypatch.setattr(runs_module, "save_model_atomic", save_after_a_ctrl_c)
    lines: list[str] = []
    run = train_run(config(tmp_path / "run", steps=100), log=lines.append)  # no KeyboardInterrupt (was exit 130)
    assert run["status"] == "finished" and run_status(tmp_path / "run") == "finished"
    assert any("after training had ended" in line for line in lines)


def test_a_run_stopped_in_its_last_iteration_resumes_with_its_own_command(tmp_path):
    # 330 steps in iterations of 40: the last iteration ends past 330, and a Ctrl-C in it
    # checkpoints at that end. "--steps 330 is below the 360 steps trained" refused it before.
    settings = dict(hyperparameters=dict(AROSAC_TINY, n_rollouts=2), steps=330, eval_freq=120, checkpoint_freq=120)
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "r", "arosac", **settings), callbacks=[CtrlCAfter(325)], log=None)
    stopped = json.loads((tmp_path / "r" / "run.json").read_text())
    assert stopped["status"] == "interrupted" and stopped["latest_checkpoint"] > 330
    run = train_run(config(tmp_path / "r", "arosac", **settings), resume=True, log=None)
    assert run["status"] == "finished" and run["num_timesteps"] == stopped["latest_checkpoint"]
    lines: list[str] = []
    reference = train_run(config(tmp_path / "reference", "arosac", **settings), log=lines.append)
    past = reference["num_timesteps"] - 330
    assert f"arosac trained {reference['num_timesteps']} env steps, {past} past --steps 330" in "\n".join(lines)
    assert eval_rows(tmp_path / "r") == eval_rows(tmp_path / "reference")
    assert same_parameters(parameters(tmp_path / "r", "arosac"), parameters(tmp_path / "reference", "arosac"))
    # Lowering --steps below what was trained is still refused.
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "s", "arosac", **settings), callbacks=[CtrlCAfter(325)], log=None)
    with pytest.raises(RunFolderError, match=r"below the .* steps the run has trained already"):
        train_run(config(tmp_path / "s", "arosac", **{**settings, "steps": 200}), resume=True, log=None)


def test_a_model_that_does_not_say_it_saves_all_its_state_resumes_with_a_warning(tmp_path, monkeypatch):
    from robust_options.algos.arosac import AROSAC

    hyperparameters = dict(AROSAC_TINY, n_rollouts=0)
    settings = dict(hyperparameters=hyperparameters, steps=250, eval_freq=0, checkpoint_freq=120)
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "r", "arosac", **settings), callbacks=[InterruptAfter(130)], log=None)
    monkeypatch.setattr(AROSAC, "saves_all_training_state", False)
    with pytest.warns(RuntimeWarning, match="maybe not exactly as an uninterrupted run"):
        run = train_run(config(tmp_path / "r", "arosac", **settings), resume=True, log=None)
    assert run["status"] == "finished" and run["resumed"][0]["exact"] is False


def test_resume_may_raise_steps_keeping_the_run_s_default_frequencies(tmp_path):
    defaults = dict(eval_freq=None, checkpoint_freq=None)  # steps // 20 and steps // 10: 5 and 10 here
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "r", steps=100, **defaults), callbacks=[InterruptAt(57)], log=None)
    with pytest.raises(RunFolderError, match="steps: 40 is below the 50 steps"):
        train_run(config(tmp_path / "r", steps=40, **defaults), resume=True, log=None)
    run = train_run(config(tmp_path / "r", steps=140, **defaults), resume=True, log=None)
    assert run["num_timesteps"] == 140 and run["eval"]["freq"] == 5 and run["checkpoint_freq"] == 10
    assert [int(r["timesteps"]) for r in eval_rows(tmp_path / "r")] == list(range(5, 141, 5))


@pytest.mark.parametrize("algo", ["sac", "rosac"])
def test_a_learning_rate_schedule_written_as_data_trains_resumes_exactly_and_is_recorded(tmp_path, algo):
    schedule = {"schedule": "linear", "start": 1e-3, "end": 1e-4, "end_fraction": 0.5}
    hyperparameters = {**TINY, "learning_rate": schedule}
    train_run(config(tmp_path / "a", algo, hyperparameters=hyperparameters), log=None)
    with pytest.raises(KeyboardInterrupt):
        train_run(config(tmp_path / "b", algo, hyperparameters=hyperparameters), callbacks=[InterruptAt(157)], log=None)
    run = train_run(config(tmp_path / "b", algo, hyperparameters=hyperparameters), resume=True, log=None)
    assert run["hyperparameters"]["learning_rate"] == schedule  # as data, so a resume can compare it
    assert same_parameters(parameters(tmp_path / "a", algo), parameters(tmp_path / "b", algo))
    with open(tmp_path / "b" / "logs" / "progress_from_100.csv", newline="") as handle:
        rates = [float(row["train/learning_rate"]) for row in csv.DictReader(handle) if row["train/learning_rate"]]
    # Past half of the 200 steps the rate is the schedule's end.
    assert rates and rates[-1] == pytest.approx(1e-4)
    model = get_algorithm(algo).load(str(tmp_path / "b" / "model.zip"))
    assert model.lr_schedule(1.0) == pytest.approx(1e-3) and model.lr_schedule(0.75) == pytest.approx(5.5e-4)


def test_a_completion_gated_learning_rate_resumes_mid_decay_exactly(tmp_path):
    """The gate opens at the first update (no completions asked for) and the decay runs 100 steps
    from there: the checkpoint at 100 falls inside it, and the resumed run continues from the step it opened."""
    schedule = {"schedule": "after_completions", "start": 1e-3, "end": 1e-4, "completions": 0, "decay_steps": 100}
    hyperparameters = {**TINY, "learning_rate": schedule}
    train_run(config(tmp_path / "a", "rosac", hyperparameters=hyperparameters), log=None)
    with pytest.raises(KeyboardInterrupt):
        train_run(
            config(tmp_path / "b", "rosac", hyperparameters=hyperparameters), callbacks=[InterruptAt(157)], log=None
        )
    run = train_run(config(tmp_path / "b", "rosac", hyperparameters=hyperparameters), resume=True, log=None)
    assert run["hyperparameters"]["learning_rate"] == schedule and run["resumed"][0]["exact"] is True
    assert same_parameters(parameters(tmp_path / "a", "rosac"), parameters(tmp_path / "b", "rosac"))
    with open(tmp_path / "b" / "logs" / "progress_from_100.csv", newline="") as handle:
        rows = [row for row in csv.DictReader(handle) if row["train/learning_rate"]]
    rates = {int(row["time/total_timesteps"]): float(row["train/learning_rate"]) for row in rows}
    opened = [get_algorithm("rosac").load(str(tmp_path / r / "model.zip")).learning_rate.decay_started_at for r in "ab"]
    assert opened[0] == opened[1] and 50 < opened[0] < 100  # the first update, SB3's first step past learning_starts
    # A row is written at an episode's end, before that step's update: it holds the previous step's rate.
    expected = {step: max(1e-3 - 9e-6 * (step - 1 - opened[0]), 1e-4) for step in rates}
    assert rates and rates == pytest.approx(expected)


def test_a_completion_gated_learning_rate_is_refused_for_an_algorithm_without_options(tmp_path):
    schedule = {"schedule": "after_completions", "start": 1e-3, "end": 1e-4, "completions": 0, "decay_steps": 100}
    with pytest.raises(RunConfigError, match=r"hyperparameters: learning_rate .*SAC does not report"):
        train_run(config(tmp_path / "r", "sac", hyperparameters={**TINY, "learning_rate": schedule}), log=None)
    assert not (tmp_path / "r").exists()


def test_deterministic_rollouts_and_the_mean_action_term_resume_exactly(tmp_path):
    """The per-episode draws of deterministic_rollouts (an episode is in flight at the checkpoint)
    come back with the model, so a resumed run equals an uninterrupted one."""
    hyperparameters = {**TINY, "deterministic_rollouts": 0.5, "mean_action_weight": 1.0}
    train_run(config(tmp_path / "a", "rosac", hyperparameters=hyperparameters), log=None)
    with pytest.raises(KeyboardInterrupt):
        train_run(
            config(tmp_path / "b", "rosac", hyperparameters=hyperparameters), callbacks=[InterruptAt(157)], log=None
        )
    train_run(config(tmp_path / "b", "rosac", hyperparameters=hyperparameters), resume=True, log=None)
    assert eval_rows(tmp_path / "b") == eval_rows(tmp_path / "a")
    assert same_parameters(parameters(tmp_path / "a", "rosac"), parameters(tmp_path / "b", "rosac"))


@pytest.mark.parametrize(
    "value, message",
    [
        ({"schedule": "cosine", "start": 1e-3, "end": 1e-4, "end_fraction": 1.0}, "as a schedule must be"),
        ({"schedule": "linear", "start": 1e-3}, "as a schedule must be"),
        ({"schedule": "linear", "start": 0.0, "end": 1e-4, "end_fraction": 1.0}, "start must be a finite number > 0"),
        ({"schedule": "linear", "start": 1e-3, "end": 1e-4, "end_fraction": 0}, "end_fraction must be a number in"),
    ],
)
def test_a_malformed_learning_rate_schedule_is_refused_naming_the_rule(tmp_path, value, message):
    with pytest.raises(RunConfigError, match=message):
        train_run(config(tmp_path / "r", hyperparameters={**TINY, "learning_rate": value}), log=None)
    assert not (tmp_path / "r").exists()


GAME_TINY = {
    "maddpg": dict(learning_starts=100, batch_size=16, train_freq=10, net_arch=[16, 16], buffer_size=2000),
    "paired": dict(n_steps=64, batch_size=32, net_arch=[8, 8]),
}


def game_state(out: Path, algo: str) -> dict[str, torch.Tensor]:
    model = get_algorithm(algo).load(str(out / "model.zip"))
    return {f"{name}.{key}": value for name, module in model._modules().items() for key, value in _tensors(module)}


def _tensors(module):
    state = module.state_dict()
    if "state" in state:  # an optimizer: its moments, step by step
        return [(f"{i}.{k}", v) for i, s in state["state"].items() for k, v in s.items() if torch.is_tensor(v)]
    return list(state.items())


@pytest.mark.parametrize("algo", ["maddpg", "paired"])
def test_the_game_baselines_train_in_run_folders_and_resume_exactly(tmp_path, algo):
    """MADDPG checkpoints between episodes and PAIRED between iterations, so a resumed run is the
    uninterrupted one, weights, optimizers, replay buffer and evaluations alike."""
    settings = dict(hyperparameters=dict(GAME_TINY[algo]), eval_freq=128, checkpoint_freq=256)
    reference = train_run(config(tmp_path / "a", algo, steps=640, **settings), log=None)
    assert reference["status"] == "finished" and (tmp_path / "a" / "model.zip").is_file()
    with pytest.raises(KeyboardInterrupt):
        train_run(
            config(tmp_path / "b", algo, steps=640, **settings),
            callbacks=[InterruptAt(450 if algo == "maddpg" else 384)],
            log=None,
        )
    run = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run["status"] == "interrupted" and 256 <= run["latest_checkpoint"] < 450
    if algo == "maddpg":
        assert (tmp_path / "b" / "checkpoints" / f"model_replay_buffer_{run['latest_checkpoint']}_steps.pkl").is_file()
    resumed = train_run(config(tmp_path / "b", algo, steps=640, **settings), resume=True, log=None)
    assert resumed["status"] == "finished" and resumed["resumed"][0]["exact"] is True
    assert eval_rows(tmp_path / "b") == eval_rows(tmp_path / "a")
    a, b = game_state(tmp_path / "a", algo), game_state(tmp_path / "b", algo)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # Saved by path, atomically, with the usual permissions (they were -rw------- before).
    get_algorithm(algo).load(str(tmp_path / "a" / "model.zip")).save(tmp_path / "direct.zip")
    assert (tmp_path / "direct.zip").stat().st_mode & 0o777 == 0o666 & ~_umask()
