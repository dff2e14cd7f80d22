"""Learning curves from evaluation CSV logs: mean and std over seeds, and the three-panel figure."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from robust_options.eval import PAPER_PANELS, learning_curves, load_eval_csv, plot_learning_curves

COLUMNS = ("random_success_rate", "mcts_success_rate", "mcts_mean_subtasks_completed")


def write_csv(path, steps, values: dict[str, list[float]], extra_text_column=True):
    columns = ["timesteps", *values]
    if extra_text_column:
        columns.append("mcts_worst_task")
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for i, step in enumerate(steps):
            row = [step, *(values[c][i] for c in values)]
            if extra_text_column:
                row.append("left-right-up")
            writer.writerow(row)
    return path


@pytest.fixture
def logs(tmp_path):
    """Two methods x three seeds, with known values: method b is method a + 0.1 * seed."""
    steps = [0, 1000, 2000, 3000]
    runs = {"rosac": [], "sac": []}
    for seed in range(3):
        base = np.array([0.0, 0.3, 0.6, 0.9])
        runs["rosac"].append(
            write_csv(
                tmp_path / f"rosac_{seed}.csv",
                steps,
                {
                    "random_success_rate": list(base),
                    "mcts_success_rate": list(base * 0.5 + 0.05 * seed),
                    "mcts_mean_subtasks_completed": list(base * 5),
                },
            )
        )
        runs["sac"].append(
            write_csv(
                tmp_path / f"sac_{seed}.csv",
                steps,
                {
                    "random_success_rate": list(base * 0 + 0.1 * seed),
                    "mcts_success_rate": [0.0] * 4,
                    "mcts_mean_subtasks_completed": [1.0, 1.0, 2.0, 2.0],
                },
            )
        )
    return runs


def test_load_eval_csv_sorts_by_steps_and_keeps_text(tmp_path):
    path = write_csv(tmp_path / "log.csv", [200, 100], {"random_success_rate": [0.5, 0.25]})
    table = load_eval_csv(path)
    assert table["timesteps"].tolist() == [100.0, 200.0]
    assert table["random_success_rate"].tolist() == [0.25, 0.5]
    assert table["mcts_worst_task"].tolist() == ["left-right-up"] * 2


def test_mean_and_std_over_seeds(logs):
    curves = learning_curves(logs, "mcts_success_rate")
    per_seed = np.array([[0.0, 0.15, 0.3, 0.45]]) + 0.05 * np.arange(3)[:, None]
    np.testing.assert_allclose(curves["rosac"].mean, per_seed.mean(axis=0))
    np.testing.assert_allclose(curves["rosac"].std, per_seed.std(axis=0))
    assert curves["rosac"].n_runs == 3
    np.testing.assert_array_equal(curves["rosac"].steps, [0, 1000, 2000, 3000])
    sac = learning_curves(logs, "random_success_rate")["sac"]
    np.testing.assert_allclose(sac.mean, [0.1] * 4)
    np.testing.assert_allclose(sac.std, [np.std([0.0, 0.1, 0.2])] * 4)


def test_runs_at_different_steps_are_interpolated_on_their_common_range(tmp_path):
    a = write_csv(tmp_path / "a.csv", [0, 100, 200], {"random_success_rate": [0.0, 1.0, 1.0]})
    b = write_csv(tmp_path / "b.csv", [50, 150, 250], {"random_success_rate": [0.0, 0.0, 1.0]})
    curve = learning_curves({"m": [a, b]}, "random_success_rate")["m"]
    np.testing.assert_array_equal(curve.steps, [50, 100, 150, 200])
    # Interpolated at 50, 100, 150, 200: a = 0.5, 1, 1, 1 and b = 0, 0, 0, 0.5.
    np.testing.assert_allclose(curve.mean, [0.25, 0.5, 0.5, 0.75])
    np.testing.assert_allclose(curve.std, [0.25, 0.5, 0.5, 0.25])
    c = write_csv(tmp_path / "c.csv", [500, 600], {"random_success_rate": [0.0, 0.0]})
    with pytest.raises(ValueError, match="do not overlap"):
        learning_curves({"m": [a, c]}, "random_success_rate")


@pytest.mark.parametrize("suffix", [".png", ".pdf", ".svg"])
def test_three_panel_figure_from_csv_logs(logs, tmp_path, suffix):
    out = plot_learning_curves(logs, tmp_path / "figures" / f"curves{suffix}", title="Rooms")
    data = out.read_bytes()
    magic = {".png": b"\x89PNG", ".pdf": b"%PDF", ".svg": b"<?xml"}[suffix]
    assert data.startswith(magic) and len(data) > 5_000
    assert [p.column for p in PAPER_PANELS] == list(COLUMNS)


def test_missing_columns_and_bad_input(logs, tmp_path):
    only_random = write_csv(tmp_path / "r.csv", [0, 10], {"random_success_rate": [0.0, 1.0]}, False)
    out = plot_learning_curves({"random only": [only_random]}, tmp_path / "partial.png")
    assert out.stat().st_size > 5_000
    assert learning_curves({"random only": [only_random]}, "mcts_success_rate") == {}
    nothing = write_csv(tmp_path / "n.csv", [0], {"other": [1.0]}, False)
    with pytest.raises(ValueError, match="none of the runs has any of the columns"):
        plot_learning_curves({"x": [nothing]}, tmp_path / "none.png")
    with pytest.raises(ValueError, match=r"must end in one of"):
        plot_learning_curves(logs, tmp_path / "curves.jpg")
    with pytest.raises(ValueError, match="at least one method"):
        plot_learning_curves({}, tmp_path / "curves.png")
    with pytest.raises(ValueError, match="non-empty sequence"):
        learning_curves({"a": []}, "random_success_rate")
    no_steps = tmp_path / "bad.csv"
    no_steps.write_text("step,random_success_rate\n0,1\n")
    with pytest.raises(ValueError, match="'timesteps' column"):
        load_eval_csv(no_steps)
    with pytest.raises(ValueError, match="no such evaluation CSV"):
        load_eval_csv(tmp_path / "missing.csv")


def test_the_subtasks_panel_runs_to_the_task_length(logs, tmp_path):
    from robust_options.eval.plots import learning_curve_figure

    subtasks_axis = learning_curve_figure(logs).axes[2]
    # The worst task in the CSVs ("left-right-up") has 3 subtasks.
    assert subtasks_axis.get_ylim() == pytest.approx((-0.12, 3.12))
    assert list(subtasks_axis.get_yticks()) == [0, 1, 2, 3]
    assert learning_curve_figure(logs, task_length=5).axes[2].get_ylim() == pytest.approx((-0.2, 5.2))
    # A flat curve at zero, with the length read from the run.json that 'train' writes beside eval.csv.
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    flat = write_csv(run_dir / "eval.csv", [0, 10], {"mcts_mean_subtasks_completed": [0.0, 0.0]}, False)
    (run_dir / "run.json").write_text('{"eval": {"length": 25}}')
    assert learning_curve_figure({"m": [flat]}).axes[2].get_ylim() == pytest.approx((-1.0, 26.0))
    with pytest.raises(ValueError, match="task_length must be a positive integer"):
        learning_curve_figure(logs, task_length=0)


def test_coinciding_curves_stay_visible(tmp_path):
    from robust_options.eval.plots import learning_curve_figure

    same = {"random_success_rate": [1.0, 1.0]}
    runs = {"a": [write_csv(tmp_path / "a.csv", [0, 10], same)], "b": [write_csv(tmp_path / "b.csv", [0, 10], same)]}
    first, second = learning_curve_figure(runs).axes[0].lines
    np.testing.assert_array_equal(first.get_ydata(), second.get_ydata())
    assert first.get_linewidth() > second.get_linewidth()  # the one beneath shows around the one on top
    assert first.get_linestyle() != second.get_linestyle() and first.get_marker() != second.get_marker()
    assert learning_curve_figure(runs).axes[0].get_ylim()[1] > 1.0  # a curve at 1 is not cut by the frame


def test_the_iqm_figure_draws_the_interquartile_mean_and_its_bootstrap_band(tmp_path):
    from robust_options.eval.plots import learning_curve_figure
    from robust_options.eval.stats import iqm_intervals

    # Five seeds, one far below the rest at 10: the IQM drops it, the mean does not.
    values = [[0.0, 1.0], [0.0, 1.0], [0.0, 0.9], [0.0, 1.0], [0.0, 0.0]]
    runs = {"m": [write_csv(tmp_path / f"s{k}.csv", [0, 10], {"random_success_rate": v}) for k, v in enumerate(values)]}
    mean_axis = learning_curve_figure(runs, panels=PAPER_PANELS[:1]).axes[0]
    iqm_axis = learning_curve_figure(runs, panels=PAPER_PANELS[:1], statistic="iqm", seed_lines=True).axes[0]
    assert mean_axis.lines[0].get_ydata()[1] == pytest.approx(0.78)
    assert iqm_axis.lines[0].get_ydata()[1] == pytest.approx((1.0 + 0.9 + 1.0) / 3)  # one cut at each end
    assert len(iqm_axis.lines) == 1 + 5  # the IQM and every seed thinly
    iqm, low, high = iqm_intervals(np.array(values))
    band = iqm_axis.collections[0].get_paths()[0].vertices[:, 1]
    assert band.min() == pytest.approx(min(low)) and band.max() == pytest.approx(max(high))
    figure = learning_curve_figure(runs, panels=PAPER_PANELS[:1], statistic="iqm", seed_lines=True)
    assert "interquartile mean" in figure.legends[0].get_title().get_text()
    with pytest.raises(ValueError, match="statistic must be one of"):
        learning_curve_figure(runs, statistic="median")
