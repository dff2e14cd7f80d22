"""The experiment layer: spec validation, sweep planning and resumption, aggregation, end to end."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robust_options import runs as run_layer
from robust_options.envs.registry import SHORT_ENV_NAMES, get_env_info, resolve_env_id
from robust_options.eval import default_task_length
from robust_options.experiments import (
    EXPERIMENTS,
    SpecError,
    aggregate,
    check_finished,
    execute_run,
    load_spec,
    plan,
    reproduce,
    summarise,
)
from robust_options.experiments.aggregate import _figure_groups, metric_at, read_curve
from robust_options.experiments.spec import _key_lines
from run_helpers import InterruptAt

TINY = """\
[experiment]
name = "tiny"
env = "rooms"
seeds = 1
steps = 200

[evaluation]
freq = 100
episodes = 2
length = 2
mcts_simulations = 4
checkpoint_freq = 100

[summary]
budgets = [100]

[methods.rosac]
label = "ROSAC"
hyperparameters = { learning_starts = 50, batch_size = 8 }

[methods.naive]
hyperparameters = { backend = "sequential", steps_per_iteration = 40, learning_starts = 10, batch_size = 8 }
"""


def write_spec(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def line_of(text: str, fragment: str) -> int:
    """The 1-based line of ``text`` that contains ``fragment`` (once)."""
    numbers = [i for i, line in enumerate(text.splitlines(), start=1) if fragment in line]
    assert len(numbers) == 1, (fragment, numbers)
    return numbers[0]


# ---------------------------------------------------------------------------------- specs
def test_shipped_specs_load_and_list_the_papers_methods():
    six = {"rosac", "arosac", "dagger", "naive", "maddpg", "paired"}
    rooms, f110, ablation = (load_spec(name) for name in ("rooms", "f110", "rooms-ablation"))
    assert set(EXPERIMENTS) == {"rooms", "f110", "rooms-ablation"}
    assert set(rooms.methods) == six and set(f110.methods) == six
    assert (rooms.env_id, rooms.seeds, rooms.steps, rooms.evaluation.length) == ("RobustRooms-v0", 10, 350_000, 5)
    assert (f110.env_id, f110.seeds, f110.steps, f110.evaluation.length) == ("RobustF110-v0", 5, 1_000_000, 25)
    assert ablation.seeds == 10 and {m.algo for m in ablation.methods.values()} == {"rosac", "rosac_a"}
    assert rooms.evaluation.adversaries == ("random", "mcts") and rooms.evaluation.mcts_simulations == 1000
    # The methods registered today pass the registry check under the library's settings.
    assert [m.name for m in rooms.check_methods(["rosac", "arosac", "dagger", "naive"])] == [
        "rosac",
        "arosac",
        "dagger",
        "naive",
    ]


@pytest.mark.parametrize(
    ("text", "fragment", "words"),
    [
        (TINY.replace("seeds = 1", "seeds = 1\nsteppes = 3"), "steppes = 3", ["unknown key 'steppes'", "[experiment]"]),
        (TINY.replace('env = "rooms"', 'env = "kitchen"'), 'env = "kitchen"', ["unknown environment 'kitchen'"]),
        (TINY + "\n[plots]\nx = 1\n", "[plots]", ["unknown table [plots]"]),
        (
            TINY.replace('label = "ROSAC"', 'label = "ROSAC"\nlr = 0.1'),
            "lr = 0.1",
            ["unknown key 'lr'", "methods.rosac"],
        ),
        (TINY.replace("episodes = 2", "episodes = 0"), "episodes = 0", ["evaluation.episodes", "at least 1"]),
        (TINY.replace("episodes = 2", 'episodes = "many"'), 'episodes = "many"', ["evaluation.episodes must be int"]),
        (TINY.replace("length = 2", 'length = 2\nadversaries = ["mcts", "oracle"]'), "oracle", ["'oracle'"]),
        (TINY.replace("[methods.naive]", "[methods.Naive-2]"), "[methods.Naive-2]", ["method name"]),
        # A name is a folder name (runs/reproduce-<name>): it must not lead out of the working directory.
        (TINY.replace('name = "tiny"', 'name = "../../../x"'), 'name = "../../../x"', ["experiment.name"]),
        (TINY.replace('name = "tiny"', 'name = "/tmp/x"'), 'name = "/tmp/x"', ["experiment.name"]),
        (TINY.replace('name = "tiny"', 'name = ".."'), 'name = ".."', ["experiment.name"]),
    ],
)
def test_spec_errors_name_the_line(tmp_path, text, fragment, words):
    path = write_spec(tmp_path, text)
    with pytest.raises(SpecError) as error:
        load_spec(path)
    message = str(error.value)
    assert message.startswith(f"{path}:{line_of(text, fragment)}: "), message
    for word in words:
        assert word in message


def test_unknown_algorithm_and_hyperparameters_name_the_line(tmp_path):
    text = TINY + '\n[methods.gail]\nlabel = "GAIL"\n'
    spec = load_spec(write_spec(tmp_path, text))  # the registry is read when the methods are checked
    with pytest.raises(SpecError, match=rf":{line_of(text, '[methods.gail]')}: method 'gail': unknown algorithm"):
        spec.check_methods()
    assert [m.name for m in spec.check_methods(["rosac", "naive"])] == ["rosac", "naive"]
    with pytest.raises(ValueError, match="not methods of the 'tiny' spec"):
        spec.check_methods(["sac"])

    text = TINY.replace("batch_size = 8 }\n\n[methods.naive]", "batch_size = 8, lerning_rate = 1 }\n\n[methods.naive]")
    spec = load_spec(write_spec(tmp_path, text))
    with pytest.raises(
        SpecError, match=rf":{line_of(text, 'lerning_rate')}: .*rosac takes no hyperparameter 'lerning_rate'"
    ):
        spec.check_methods()
    # NAIVE forwards **kwargs to AROSAC: the names are read up the constructors.
    text = TINY.replace('backend = "sequential",', 'backend = "sequential", n_rollout = 3,')
    with pytest.raises(SpecError, match="naive takes no hyperparameter 'n_rollout'"):
        load_spec(write_spec(tmp_path, text)).check_methods()


def test_paper_tables_are_checked_only_when_used(tmp_path):
    text = TINY.replace("[methods.naive]", "[methods.rosac.paper]\nrelabel = false\nschedule_x = 1\n\n[methods.naive]")
    spec = load_spec(write_spec(tmp_path, text))
    spec.check_methods(settings="library")
    with pytest.raises(SpecError, match=rf":{line_of(text, 'schedule_x')}: \[methods.rosac.paper\]"):
        spec.check_methods(settings="paper")
    with pytest.raises(SpecError, match="schedule_x"):
        spec.check_methods(settings="both")


def test_key_lines_follow_tables_dotted_and_inline_keys():
    text = '[a]\nx = 1\ny = { p = 1, "q" = 2 }\n\n[a.b]\nz.w = 3\ns = """\n[not.a.table]\n"""\n[c]\n'
    lines = _key_lines(text)
    assert lines[("a",)] == 1 and lines[("a", "x")] == 2
    assert lines[("a", "y", "p")] == 3 and lines[("a", "y", "q")] == 3
    assert lines[("a", "b")] == 5 and lines[("a", "b", "z", "w")] == 6 and lines[("a", "b", "z")] == 6
    assert ("not", "a", "table") not in lines and lines[("c",)] == 10


# ---------------------------------------------------------------------------------- planning
@pytest.mark.parametrize("short", sorted(SHORT_ENV_NAMES))
def test_a_spec_takes_every_registered_env_with_its_evaluation_defaults(tmp_path, short):
    """Issue 31's suite in ``reproduce``: each env by its short name, the evaluation budget left to
    the env's registry entry (Ant-Rooms' and pick-and-place's smaller ones included)."""
    text = TINY.replace('env = "rooms"', f'env = "{short}"').replace("episodes = 2\n", "")
    text = text.replace("length = 2\n", "").replace("mcts_simulations = 4\n", "")
    spec = load_spec(write_spec(tmp_path, text))
    info = get_env_info(SHORT_ENV_NAMES[short])
    for run in plan(spec, tmp_path, seeds=1, methods=["rosac"]):
        assert resolve_env_id(run.config["env"]) == info.id
        assert (run.config["eval_episodes"], run.config["mcts_simulations"]) == (
            info.evaluation_episodes,
            info.mcts_simulations,
        )
        assert default_task_length(info.id) == info.evaluation_task_length and run.config["eval_length"] is None


def test_scale_scales_the_budget_and_leaves_the_hyperparameters_as_they_are(tmp_path):
    spec = load_spec("rooms")
    for settings in ("library", "paper"):
        unscaled = plan(spec, tmp_path, seeds=1, settings=settings)
        scaled = plan(spec, tmp_path, seeds=1, settings=settings, scale=0.6)
        assert [run.config["hyperparameters"] for run in scaled] == [r.config["hyperparameters"] for r in unscaled]
        assert [run.config["steps"] for run in scaled] == [round(r.config["steps"] * 0.6) for r in unscaled]
        assert {run.config["eval_freq"] for run in scaled} == {12_000}  # 20k x 0.6
    # The paper settings keep the authors' warm-up and AROSAC's iteration length at any scale.
    paper = plan(spec, tmp_path, seeds=1, settings="paper", scale=0.3)
    arosac = next(run for run in paper if run.key == "arosac-paper")
    assert not {"steps_per_iteration", "learning_starts"} & arosac.config["hyperparameters"].keys()  # the defaults


def test_threads_set_every_run_s_cpus(tmp_path):
    spec = load_spec("rooms")
    runs = plan(spec, tmp_path, seeds=1, threads=2)
    assert {(run.cpus, run.config["threads"]) for run in runs} == {(2, 2)}
    assert {run.cpus for run in plan(spec, tmp_path, seeds=1)} == {1}
    with pytest.raises(ValueError, match="threads must be a positive integer or None"):
        plan(spec, tmp_path, seeds=1, threads=0)


def test_scale_step_hyperparameters_also_scales_the_warm_ups_and_iterations(tmp_path):
    spec = load_spec("rooms")
    runs = plan(spec, tmp_path, methods=["rosac", "naive"], seeds=2, scale=0.01, scale_step_hyperparameters=True)
    assert [(run.key, run.seed) for run in runs] == [("rosac", 0), ("naive", 0), ("rosac", 1), ("naive", 1)]
    rosac = runs[0].config
    assert rosac["steps"] == 3500 and rosac["eval_freq"] == 200 and rosac["seed"] == 0
    # ROSAC's learning_starts is the registry's paper default (10k); NAIVE's step counts are its
    # constructor's defaults (learning_starts 1000, steps_per_iteration 10k), read up to AROSAC.
    assert rosac["hyperparameters"] == {"learning_starts": 100}
    assert runs[1].config["hyperparameters"] == {
        "backend": "sequential",
        "steps_per_iteration": 100,
        "learning_starts": 10,
    }
    assert rosac["out"] == str(tmp_path / "runs" / "rosac" / "seed0") and rosac["threads"] == 1
    assert (
        plan(spec, tmp_path, methods=["rosac"], seeds=1, scale_step_hyperparameters=True)[0].config["hyperparameters"]
        == {}
    )
    with pytest.raises(ValueError, match="scale must be a finite number > 0"):
        plan(spec, tmp_path, methods=["rosac"], scale=0)


def test_sweeps_have_upper_bounds_on_seeds_scale_and_steps(tmp_path):
    spec = load_spec("rooms")
    # Each was a MemoryError, an OverflowError traceback, or a run that trained until stopped.
    with pytest.raises(ValueError, match="seeds must be a positive integer of at most 10,000"):
        plan(spec, tmp_path, methods=["rosac"], seeds=300_000_000)
    for scale in (1e308, 1e7):
        with pytest.raises(ValueError, match=r"scale: .* above the 1,000,000,000,000 steps a run may take"):
            plan(spec, tmp_path, methods=["rosac"], scale=scale)
    text = TINY.replace("steps = 200", "steps = 100000000000000000000000")
    with pytest.raises(SpecError, match=r"experiment\.steps must be at most 1,000,000,000,000"):
        load_spec(write_spec(tmp_path, text))
    with pytest.raises(ValueError, match="steps must be a positive integer of at most"):
        run_layer.RunConfig(env="rooms", algo="sac", steps=10**23, out=tmp_path / "run").check()
    done = subprocess.run(
        [sys.executable, "-m", "robust_options.cli", "reproduce", "rooms", "--methods", "rosac", "--scale", "1e308",
         "--out", str(tmp_path / "sweep")],
        capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")},
    )  # fmt: skip
    assert done.returncode == 2 and "above the" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "sweep").exists()


def test_plan_settings_both_runs_paper_tables_beside_the_library(tmp_path):
    text = TINY.replace("[methods.naive]", "[methods.rosac.paper]\nrelabel = false\n\n[methods.naive]")
    spec = load_spec(write_spec(tmp_path, text))
    runs = plan(spec, tmp_path, settings="both")
    assert [(r.key, r.settings, r.label) for r in runs] == [
        ("rosac", "library", "ROSAC"),
        ("rosac-paper", "paper", "ROSAC (paper settings)"),
        ("naive", "library", "NAIVE"),  # no paper table: one run serves both
    ]
    assert runs[1].config["hyperparameters"] == {"learning_starts": 50, "batch_size": 8, "relabel": False}
    assert "relabel" not in runs[0].config["hyperparameters"]
    paper = plan(spec, tmp_path, settings="paper")
    assert [r.key for r in paper] == ["rosac-paper", "naive"]


# ---------------------------------------------------------------------------------- resumption
def _fake_run_layer(monkeypatch):
    calls = []

    def train_run(config, *, resume=False, overwrite=False, log=None):
        calls.append((Path(config.out).name, resume, overwrite))
        record = {"status": "finished", "algo": config.algo, "seed": config.seed, "steps": config.steps}
        Path(config.out).mkdir(parents=True, exist_ok=True)
        (Path(config.out) / "run.json").write_text(json.dumps(record))
        return record

    monkeypatch.setattr(run_layer, "train_run", train_run)
    return calls


def test_execute_run_skips_finished_resumes_interrupted_and_trains_absent(tmp_path, monkeypatch):
    calls = _fake_run_layer(monkeypatch)
    spec = load_spec(write_spec(tmp_path, TINY))
    config = dict(plan(spec, tmp_path / "sweep", seeds=1)[0].config)
    # "running" with no process holding the run's lock: a killed sweep's run, read as interrupted.
    states = [
        ("finished", True, "skipped"),
        ("interrupted", True, "resumed"),
        ("running", True, "resumed"),
        ("interrupted", False, "restarted"),  # died before its first checkpoint: nothing to resume from
        (None, False, "trained"),
    ]
    for index, (state, checkpoint, outcome) in enumerate(states):
        folder = tmp_path / "sweep" / f"run{index}"
        if state is not None:
            folder.mkdir(parents=True)
            (folder / "run.json").write_text(json.dumps({"status": state}))
        if checkpoint:
            (folder / "checkpoints").mkdir()
            for name in ("model_100_steps.zip", "model_state_100_steps.pkl"):
                (folder / "checkpoints" / name).write_bytes(b"")
        assert execute_run({**config, "out": str(folder)})["outcome"] == outcome
    assert calls == [("run1", True, False), ("run2", True, False), ("run3", False, True), ("run4", False, False)]


def test_a_finished_run_of_another_plan_is_refused(tmp_path, monkeypatch):
    _fake_run_layer(monkeypatch)
    spec_path = write_spec(tmp_path, TINY)
    run = plan(load_spec(spec_path), tmp_path / "sweep", methods=["rosac"])[0]
    execute_run(run.config)
    with pytest.raises(ValueError, match=r"differs from this sweep's: steps 200 \(the plan: 2000\)"):
        reproduce(spec_path, tmp_path / "sweep", methods=["rosac"], scale=10, echo=None)
    assert not (tmp_path / "sweep" / "sweep.json").exists()  # the refused call wrote nothing


def test_a_finished_run_with_scaled_warm_ups_is_refused_by_a_budget_only_plan(tmp_path, monkeypatch):
    # A run trained by --scale 0.6 with the step hyperparameters scaled (as every sweep before the
    # option was) records learning_starts 6000; the plan leaves it to the registry's 10000.
    _fake_run_layer(monkeypatch)
    run = plan(load_spec("rooms"), tmp_path / "sweep", methods=["rosac"], seeds=1, scale=0.6)[0]
    run.out.mkdir(parents=True)
    record = {"status": "finished", "algo": "rosac", "seed": 0, "steps": run.config["steps"]}
    (run.out / "run.json").write_text(json.dumps({**record, "hyperparameters": {"learning_starts": 6000}}))
    with pytest.raises(ValueError, match=r"learning_starts=6000 \(the plan: 10000\)"):
        check_finished(run)
    (run.out / "run.json").write_text(json.dumps({**record, "hyperparameters": {"learning_starts": 10_000}}))
    check_finished(run)  # the same run: accepted


def test_a_folder_of_the_user_s_is_no_sweep_folder(tmp_path, monkeypatch):
    _fake_run_layer(monkeypatch)
    spec_path = write_spec(tmp_path, TINY)
    mine = tmp_path / "mine"
    mine.mkdir()
    files = {"figure.png": b"my picture", "summary.md": b"my notes", "notes.txt": b"keep"}
    for name, content in files.items():
        (mine / name).write_bytes(content)
    with pytest.raises(ValueError, match=r"out: .*no sweep\.json, so it is not a sweep's folder"):
        reproduce(spec_path, mine, methods=["rosac"], echo=None)
    assert {path.name: path.read_bytes() for path in mine.iterdir()} == files
    done = subprocess.run(
        [sys.executable, "-m", "robust_options.cli", "reproduce", str(spec_path), "--out", str(mine)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")},
    )
    assert done.returncode == 2 and "not a sweep's folder" in done.stderr and "Traceback" not in done.stderr
    assert {path.name: path.read_bytes() for path in mine.iterdir()} == files


def test_the_manifest_lists_a_sweep_s_runs_when_it_ends_whatever_another_sweep_wrote(tmp_path, monkeypatch):
    import robust_options.experiments as experiments
    from robust_options.experiments.sweep import SweepResult, write_manifest

    _fake_run_layer(monkeypatch)
    spec_path = write_spec(tmp_path, TINY)
    spec, out = load_spec(spec_path), tmp_path / "sweep"

    def with_a_second_sweep(runs, out_, **kwargs):
        # A sweep of another method writes sweep.json before this one's run folders exist.
        write_manifest(spec, plan(spec, out_, methods=["naive"]), out_)
        for run in runs:
            execute_run(run.config)
        return SweepResult()

    monkeypatch.setattr(experiments, "run_sweep", with_a_second_sweep)
    _, summary = reproduce(spec_path, out, methods=["rosac"], echo=None)
    assert [run["key"] for run in json.loads((out / "sweep.json").read_text())["runs"]] == ["rosac"]
    assert summary["methods"]["rosac"]["runs"] == {"0": "finished"}


def test_a_worker_interrupts_its_run_when_the_sweep_dies():
    from robust_options.experiments._worker import watch_parent

    parents = iter([100, 100, 1])  # the sweep (pid 100) dies; the worker is re-parented to init
    interrupts = []
    watch_parent(100, interval=0.0, getppid=lambda: next(parents), interrupt=lambda: interrupts.append(True))
    assert interrupts == [True]


# ---------------------------------------------------------------------------------- aggregation
COLUMNS = ["timesteps", "random_success_rate", "mcts_success_rate", "mcts_mean_subtasks_completed"]


def write_eval(folder: Path, rows: list[list[object]], status: str = "finished") -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / "eval.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(COLUMNS)
        writer.writerows(rows)
    (folder / "run.json").write_text(json.dumps({"status": status}))


def hand_made_sweep(out: Path) -> None:
    write_eval(out / "runs/a/seed0", [[100, 0.2, 0.0, 1.0], [200, 0.4, 0.2, 2.0]])
    # A resumed run wrote step 200 twice: the last row wins. Its MCTS value at 100 was not evaluated.
    write_eval(out / "runs/a/seed1", [[100, 0.6, "", 3.0], [200, 0.1, 0.1, 0.0], [200, 0.8, 0.6, 4.0]])
    # Interrupted before its second evaluation: missing at budget 200 and its end is step 100.
    write_eval(out / "runs/a/seed2", [[100, 1.0, 0.5, 5.0]], status="interrupted")
    write_eval(out / "runs/b/seed0", [[100, 0.5, 0.5, 2.5], [200, 0.7, 0.7, 3.5]])  # b's seed 1 never ran
    runs = [("a", seed) for seed in range(3)] + [("b", 0), ("b", 1)]
    manifest = {
        "experiment": "hand",
        "title": "hand-made",
        "env_id": "RobustRooms-v0",
        "settings": "library",
        "scale": 1.0,
        "budgets": [150, 200],
        "runs": [
            {
                "method": k,
                "settings": "library",
                "key": k,
                "label": k.upper(),
                "algo": "rosac",
                "seed": s,
                "folder": f"runs/{k}/seed{s}",
            }
            for k, s in runs
        ],
    }
    (out / "sweep.json").write_text(json.dumps(manifest))


def test_aggregation_of_hand_made_eval_files(tmp_path):
    hand_made_sweep(tmp_path)
    report = aggregate(tmp_path)
    a, b = report["methods"]["a"], report["methods"]["b"]
    # Budget 150: seed0 (0.2+0.4)/2 = 0.3, seed1 (0.6+0.8)/2 = 0.7; seed2 stops at 100.
    stats = a["budgets"]["150"]["random_success_rate"]
    assert stats["mean"] == pytest.approx(0.5) and stats["std"] == pytest.approx(0.2)
    assert stats["n"] == 2 and stats["seeds"] == [0, 1] and stats["missing_seeds"] == [2]
    # MCTS at 150: seed0 0.1; seed1's only finite point is at 200, so 150 is outside its curve.
    stats = a["budgets"]["150"]["mcts_success_rate"]
    assert (stats["mean"], stats["n"], stats["missing_seeds"]) == (pytest.approx(0.1), 1, [1, 2])
    # End: the last rows 0.4, 0.8 (not the repeated 0.1) and 1.0.
    final = a["final"]["random_success_rate"]
    assert final["mean"] == pytest.approx(np.mean([0.4, 0.8, 1.0])) and final["std"] == pytest.approx(
        np.std([0.4, 0.8, 1.0])
    )
    assert a["final"]["timesteps"]["mean"] == pytest.approx(500 / 3)
    assert a["final"]["mcts_mean_subtasks_completed"]["mean"] == pytest.approx(np.mean([2.0, 4.0, 5.0]))
    assert b["final"]["random_success_rate"] == {
        "mean": pytest.approx(0.7),
        "std": 0.0,
        "iqm": pytest.approx(0.7),
        "iqm_ci": [pytest.approx(0.7), pytest.approx(0.7)],  # one seed: nothing to resample
        "n": 1,
        "seeds": [0],
        "missing_seeds": [1],
    }
    assert b["runs"] == {"0": "finished", "1": "absent"}
    assert report["figure_left_out"] == {"A": [2]}  # interrupted behind the others: not drawn
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["methods"]["a"]["budgets"]["150"]["random_success_rate"]["n"] == 2
    markdown = (tmp_path / "summary.md").read_text()
    assert "| A | 0.50 ± 0.20 (n=2) | " in markdown and "- B: seeds [1] have no value at the end" in markdown
    assert (tmp_path / "figure.png").stat().st_size > 0 and (tmp_path / "figure.pdf").stat().st_size > 0
    assert report["settings"] == ["library"] and "settings `library`, scale" in markdown


def test_the_summary_names_the_settings_of_its_runs_not_of_the_last_sweep(tmp_path):
    """A directory swept with --settings library, then --settings paper, holds runs of both."""
    hand_made_sweep(tmp_path)
    manifest = json.loads((tmp_path / "sweep.json").read_text())
    manifest["settings"] = "paper"  # what the last call into the directory asked for
    for run in manifest["runs"]:
        if run["key"] == "b":
            run["settings"] = "paper"
    (tmp_path / "sweep.json").write_text(json.dumps(manifest))
    report = aggregate(tmp_path, figure=False)
    assert report["settings"] == ["library", "paper"]
    assert "settings `library` and `paper` (" in (tmp_path / "summary.md").read_text()


def test_the_figure_draws_finished_runs_ending_at_different_steps_and_leaves_out_runs_behind():
    """AROSAC-family runs end at their last iteration's end, not at one step for every seed."""

    def curve(end):
        return {"timesteps": np.array([100.0, end])}

    groups, left_out = _figure_groups(
        {"AROSAC": {0: curve(301), 1: curve(312), 2: curve(307)}, "ROSAC": {0: curve(300), 1: curve(150), 2: None}},
        finished={"AROSAC": {0, 1, 2}, "ROSAC": {0}},
    )
    assert len(groups["AROSAC"]) == 3 and len(groups["ROSAC"]) == 1
    assert left_out == {"ROSAC": [1]}


def test_metric_at_and_read_curve_edge_cases(tmp_path):
    assert read_curve(tmp_path / "absent.csv") is None
    (tmp_path / "empty.csv").write_text(",".join(COLUMNS) + "\n")
    assert read_curve(tmp_path / "empty.csv") is None
    curve = {"timesteps": np.array([10.0, 20.0]), "x": np.array([np.nan, np.nan])}
    assert metric_at(curve, "x", None) is None and metric_at(curve, "y", 10) is None
    summary = summarise({"m": {0: None}}, budgets=[10], metrics=["x"])
    assert summary["m"]["final"]["x"] == {
        "mean": None,
        "std": None,
        "iqm": None,
        "iqm_ci": None,
        "n": 0,
        "seeds": [],
        "missing_seeds": [0],
    }


def test_the_iqm_columns_are_rliable_s_on_a_fixed_set_of_curves():
    from rliable import library, metrics

    rng = np.random.default_rng(4)
    steps = np.array([0.0, 100.0, 200.0])
    curves = {"m": {seed: {"timesteps": steps, "x": rng.random(3)} for seed in range(8)}}
    curves["m"][7] = {"timesteps": np.array([0.0, 160.0]), "x": np.array([0.5, 0.9])}  # stopped before 200
    summary = summarise(curves, budgets=[150, 200], metrics=["x"])["m"]
    for cell, budget in ((summary["budgets"]["150"]["x"], 150), (summary["budgets"]["200"]["x"], 200)):
        values = np.array([metric_at(curves["m"][seed], "x", budget) for seed in cell["seeds"]])
        np.random.seed(0)  # noqa: NPY002 (rliable draws its resamples from NumPy's global generator)
        points, intervals = library.get_interval_estimates(
            {"x": values[:, None]}, lambda scores: np.array([metrics.aggregate_iqm(scores)]), reps=2000
        )
        assert cell["iqm"] == pytest.approx(float(points["x"][0]), abs=1e-12)
        assert cell["iqm_ci"] == pytest.approx(np.asarray(intervals["x"]).ravel().tolist(), abs=1e-12)
        # The middle half of the seeds: 8 seeds keep 4, 7 seeds keep 5 (a quarter, rounded down, cut).
        kept = np.sort(values)[len(values) // 4 : len(values) - len(values) // 4]
        assert cell["iqm"] == pytest.approx(kept.mean()) and cell["iqm_ci"][0] <= cell["iqm"] <= cell["iqm_ci"][1]
    assert summary["budgets"]["200"]["x"]["n"] == 7 and summary["budgets"]["150"]["x"]["n"] == 8


# ---------------------------------------------------------------------------------- end to end
def _metrics(folder: Path) -> list[dict[str, str]]:
    with (folder / "eval.csv").open() as handle:
        return [{k: v for k, v in row.items() if not k.endswith("time_s")} for row in csv.DictReader(handle)]


def _parameters(folder: Path, algo: str) -> dict[str, np.ndarray]:
    from robust_options.algos.registry import get_algorithm

    model = get_algorithm(algo).load(str(folder / "model.zip"))
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


@pytest.fixture(scope="module")
def process_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    spec = write_spec(root, TINY)
    result, summary = reproduce(spec, root / "process", workers=2, echo=None)
    return spec, root, result, summary


def test_sweep_on_processes_end_to_end_and_a_second_call_trains_nothing(process_sweep):
    spec, root, result, summary = process_sweep
    out = root / "process"
    assert result.outcomes == {"rosac/seed0": "trained", "naive/seed0": "trained"}, result.errors
    for key, algo in (("rosac", "rosac"), ("naive", "naive")):
        folder = out / "runs" / key / "seed0"
        record = json.loads((folder / "run.json").read_text())
        assert (record["status"], record["algo"], record["seed"]) == ("finished", algo, 0)
    # Both evaluate every 100 steps, as SB3's callbacks count them; NAIVE's networks exist only at the
    # end of its iterations (3 subtasks x 40 steps), so an evaluation due at 100 or 200 waits for 120 or 240.
    assert [row["timesteps"] for row in _metrics(out / "runs" / "rosac" / "seed0")] == ["100", "200"]
    assert [row["timesteps"] for row in _metrics(out / "runs" / "naive" / "seed0")] == ["120", "240"]
    assert summary["methods"]["rosac"]["final"]["timesteps"]["mean"] == 200
    assert (out / "summary.md").is_file() and (out / "figure.png").is_file()
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/seed0/model.zip")}
    again, _ = reproduce(spec, out, workers=2, echo=None)
    assert again.outcomes == {"rosac/seed0": "skipped", "naive/seed0": "skipped"}
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/seed0/model.zip")} == stamps


@pytest.mark.slow
def test_ray_backend_gives_the_process_backends_results(process_sweep):
    pytest.importorskip("ray")
    spec, root, _, _ = process_sweep
    result, _ = reproduce(spec, root / "ray", backend="ray", workers=2, echo=None)
    assert result.outcomes == {"rosac/seed0": "trained", "naive/seed0": "trained"}, result.errors
    for key in ("rosac", "naive"):
        process_run, ray_run = root / "process" / "runs" / key / "seed0", root / "ray" / "runs" / key / "seed0"
        assert _metrics(process_run) == _metrics(ray_run)
        expected, found = _parameters(process_run, key), _parameters(ray_run, key)
        assert expected.keys() == found.keys()
        for name in expected:
            np.testing.assert_array_equal(expected[name], found[name], err_msg=name)


def test_an_interrupted_sweep_resumes_to_the_uninterrupted_result(process_sweep, tmp_path):
    spec, root, _, _ = process_sweep
    out = tmp_path / "sweep"
    run = plan(load_spec(spec), out, methods=["rosac"])[0]
    with pytest.raises(KeyboardInterrupt):
        run_layer.train_run(
            run_layer.RunConfig(**{**run.config, "out": run.out}), callbacks=[InterruptAt(150)], log=None
        )
    assert run_layer.run_status(run.out) == "interrupted" and run_layer.latest_checkpoint(run.out)[0] == 100
    result, _ = reproduce(spec, out, workers=2, echo=None)
    assert result.outcomes == {"rosac/seed0": "resumed", "naive/seed0": "trained"}, result.errors
    uninterrupted = root / "process" / "runs" / "rosac" / "seed0"
    assert _metrics(run.out) == _metrics(uninterrupted)
    expected, found = _parameters(uninterrupted, "rosac"), _parameters(run.out, "rosac")
    for name in expected:
        np.testing.assert_array_equal(expected[name], found[name], err_msg=name)


@pytest.mark.slow
def test_ctrl_c_on_a_sweep_interrupts_its_runs_and_the_next_call_resumes_them(tmp_path):
    text = (
        TINY.replace("steps = 200", "steps = 3000")
        .replace("\nfreq = 100\n", "\nfreq = 1000\n")
        .replace("checkpoint_freq = 100", "checkpoint_freq = 500")
    )
    assert "checkpoint_freq = 500\n" in text and "\nfreq = 1000\n" in text
    spec = write_spec(tmp_path, text)
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "robust_options.cli", "reproduce", str(spec), "--out", str(out), "--workers", "1"]
    driver = subprocess.Popen(command, env=dict(os.environ, OMP_NUM_THREADS="1"))
    checkpoints = out / "runs" / "rosac" / "seed0" / "checkpoints"
    deadline = time.monotonic() + 120
    while not any(checkpoints.glob("model_state_*.pkl")) and time.monotonic() < deadline and driver.poll() is None:
        time.sleep(0.2)
    driver.send_signal(signal.SIGINT)
    assert driver.wait(timeout=120) == 130
    assert run_layer.run_status(out / "runs" / "rosac" / "seed0") == "interrupted"
    assert run_layer.run_status(out / "runs" / "naive" / "seed0") == "absent"
    result, _ = reproduce(spec, out, workers=1, echo=None)
    assert result.outcomes == {"rosac/seed0": "resumed", "naive/seed0": "trained"}, result.errors
    timesteps = [int(row["timesteps"]) for row in _metrics(out / "runs" / "rosac" / "seed0")]
    assert timesteps == [1000, 2000, 3000]


def test_cli_reproduce_refuses_a_bad_spec_with_its_line_and_aggregates_a_sweep(tmp_path):
    text = TINY.replace("seeds = 1", "seeds = 1\nsteppes = 3")
    spec = write_spec(tmp_path, text)
    command = [sys.executable, "-m", "robust_options.cli", "reproduce"]
    refused = subprocess.run([*command, str(spec), "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert refused.returncode == 2 and f"{spec}:{line_of(text, 'steppes')}: unknown key 'steppes'" in refused.stderr
    assert "Traceback" not in refused.stderr and not (tmp_path / "x").exists()
    hand_made_sweep(tmp_path / "sweep")
    done = subprocess.run(
        [*command, str(write_spec(tmp_path, TINY, "ok.toml")), "--out", str(tmp_path / "sweep"), "--aggregate-only"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "sweep" / "summary.md").is_file() and "summary.md" in done.stdout


RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results"
# The paper's figures and diagnoses (reproduce/), and the benchmark suite beyond the paper (suite/).
COMMITTED_SWEEPS = sorted(
    str(p.parent.relative_to(RESULTS))
    for folder in ("reproduce", "suite")
    for p in (RESULTS / folder).glob("*/summary.json")
)


@pytest.mark.parametrize("sweep", COMMITTED_SWEEPS or ["<none>"], ids=str)
def test_committed_sweeps_hold_the_runs_their_summaries_count(sweep, tmp_path):
    """Each committed sweep's summary is what its committed runs aggregate to, so a finished run
    whose run.json or eval.csv was left out of the repository (where `reproduce` could not skip it)
    shows here."""
    if sweep == "<none>":
        pytest.skip("no committed sweep")
    committed = json.loads((RESULTS / sweep / "summary.json").read_text())
    manifest = json.loads((RESULTS / sweep / "sweep.json").read_text())
    copy = tmp_path / "sweep"
    copy.mkdir()
    (copy / "sweep.json").write_text(json.dumps(manifest))
    for run in manifest["runs"]:
        folder, target = RESULTS / sweep / run["folder"], copy / run["folder"]
        if committed["methods"][run["key"]]["runs"][str(run["seed"])] == "finished":
            assert (folder / "run.json").is_file() and (folder / "eval.csv").is_file(), f"{folder} is not committed"
        for name in ("run.json", "eval.csv"):
            if (folder / name).is_file():
                target.mkdir(parents=True, exist_ok=True)
                (target / name).write_text((folder / name).read_text())
    aggregate(copy, figure=False)
    assert json.loads((copy / "summary.json").read_text())["methods"] == committed["methods"]


def test_robustness_statistics_by_hand():
    from robust_options.experiments.aggregate import robustness

    steps = np.array([50, 100, 150, 200, 250, 300])
    curve = {"timesteps": steps, "mcts_success_rate": np.array([0.1, 0.95, 0.4, 0.92, np.nan, 1.0])}
    result = robustness(curve, budget=300)
    # Reached 0.9 at 100; after it 0.95, 0.4, 0.92, 1.0 (the missing value left out): worst 0.4, 3 of 4 at 0.9+.
    assert result == {
        "first_reaching": 100,
        "worst_after_reaching": 0.4,
        "share_after_reaching": 0.75,
        "late_mean": pytest.approx((0.4 + 0.92 + 1.0) / 3),  # the window [150, 300]
        "late_evaluations": 3,
    }
    never = robustness({"timesteps": steps, "mcts_success_rate": np.full(6, 0.5)}, budget=300)
    assert never["first_reaching"] is None and never["worst_after_reaching"] is None
    assert never["late_mean"] == 0.5
    assert robustness(None, budget=300) is None


def test_the_summary_counts_the_code_that_trained_its_runs(tmp_path):
    hand_made_sweep(tmp_path)
    manifest = json.loads((tmp_path / "sweep.json").read_text())
    folders = [tmp_path / run["folder"] for run in manifest["runs"]]
    folders = [folder for folder in folders if (folder / "run.json").is_file()]
    for folder, code in zip(folders, [{"commit": "a" * 40, "dirty": False}, {"commit": "a" * 40, "dirty": True}]):
        record = json.loads((folder / "run.json").read_text())
        (folder / "run.json").write_text(json.dumps({**record, "code": code}))
    report = aggregate(tmp_path, figure=False)
    unrecorded = len(manifest["runs"]) - 2
    assert report["code"] == {"a" * 12: 1, "a" * 12 + "+changes": 1, "unrecorded": unrecorded}
    assert f"`{'a' * 12}+changes` (1 runs)" in (tmp_path / "summary.md").read_text()


def test_the_sweep_lock_refuses_a_second_sweep_and_is_free_once_its_holder_dies(tmp_path):
    from robust_options.experiments.sweep import _sweep_lock

    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; from robust_options.experiments.sweep import _sweep_lock\n"
            "with _sweep_lock(Path(sys.argv[1])):\n    print('held', flush=True); time.sleep(60)",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")},
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(RuntimeError, match="another sweep is training into this directory"):
            with _sweep_lock(tmp_path):
                pass
    finally:
        holder.kill()  # no clean-up runs: the operating system drops the lock
        holder.wait()
    with _sweep_lock(tmp_path):  # free again, with the dead holder's lock file still there
        assert (tmp_path / ".sweep.lock").exists()
