"""Wilson score intervals against closed forms, published values and SciPy; IQM intervals against rliable."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binomtest

from robust_options.eval import iqm_interval, wilson_interval
from robust_options.eval.stats import iqm_intervals

Z = 1.959963984540054


@pytest.mark.parametrize("n", [1, 2, 10, 100, 1000])
def test_closed_forms_at_the_edges(n):
    # With no success the interval is [0, z^2 / (n + z^2)]; with all successes, its mirror image.
    assert wilson_interval(0, n) == pytest.approx((0.0, Z**2 / (n + Z**2)), abs=1e-12)
    assert wilson_interval(n, n) == pytest.approx((n / (n + Z**2), 1.0), abs=1e-12)


def test_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(1, 10) == pytest.approx((0.0179, 0.4042), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(50, 100) == pytest.approx((0.4038, 0.5962), abs=1e-4)
    assert wilson_interval(95, 100) == pytest.approx((0.8882, 0.9785), abs=1e-4)


@pytest.mark.parametrize(("successes", "n"), [(0, 7), (3, 7), (7, 7), (13, 40), (63, 243), (999, 1000)])
@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_matches_scipy(successes, n, confidence):
    expected = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    assert wilson_interval(successes, n, confidence) == pytest.approx((expected.low, expected.high), abs=1e-12)


def test_interval_contains_the_estimate_and_narrows_with_n():
    widths = []
    for n in (10, 100, 1000):
        low, high = wilson_interval(3 * n // 10, n)
        assert low < 0.3 < high
        widths.append(high - low)
    assert widths[0] > widths[1] > widths[2]
    assert wilson_interval(np.int64(2), np.int64(4)) == wilson_interval(2, 4)


def test_bad_input():
    with pytest.raises(ValueError, match="n must be at least 1"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes must lie in"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError, match="successes must lie in"):
        wilson_interval(-1, 10)
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(1, 10, confidence=1.0)
    with pytest.raises(TypeError, match="successes must be an integer"):
        wilson_interval(0.5, 10)
    with pytest.raises(TypeError, match="n must be an integer"):
        wilson_interval(1, True)


# ---------------------------------------------------------------------------------- IQM over seeds
@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=12), st.integers(0, 2**31 - 1))
def test_iqm_interval_is_rliable_s(scores, seed):
    from rliable import library, metrics

    values = np.array(scores)
    np.random.seed(seed)  # noqa: NPY002
    points, intervals = library.get_interval_estimates(
        {"s": values[:, None]}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=300
    )
    iqm, low, high = iqm_interval(values, reps=300, seed=seed)
    assert iqm == pytest.approx(float(points["s"][0]), abs=1e-12)
    assert (low, high) == pytest.approx(tuple(np.asarray(intervals["s"]).ravel()), abs=1e-12)
    assert values.min() - 1e-12 <= low <= high <= values.max() + 1e-12  # a mean of equal values may round


def test_iqm_interval_is_reproducible_and_leaves_numpy_s_generator_alone():
    np.random.seed(11)  # noqa: NPY002
    expected = np.random.random(3)  # noqa: NPY002
    np.random.seed(11)  # noqa: NPY002
    first = iqm_interval([0.1, 0.5, 0.9, 1.0, 0.0, 0.7])
    # As if the interval had not been computed:
    assert np.array_equal(np.random.random(3), expected)  # noqa: NPY002
    assert iqm_interval([0.1, 0.5, 0.9, 1.0, 0.0, 0.7]) == first
    assert first[0] == pytest.approx(np.mean([0.1, 0.5, 0.7, 0.9]))  # 6 seeds: one cut at each end


def test_iqm_intervals_resample_each_column_and_match_the_single_column_form():
    scores = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    iqm, low, high = iqm_intervals(scores)
    assert iqm.tolist() == [1.0, 1.0] and low.shape == high.shape == (2,)
    assert iqm_intervals(scores[:, :1])[1][0] == iqm_interval(scores[:, 0])[1]


@pytest.mark.parametrize(
    ("args", "kwargs", "error", "match"),
    [
        (([],), {}, ValueError, "scores must be a finite"),
        (([0.5, float("nan")],), {}, ValueError, "scores must be a finite"),
        ((["a", "b"],), {}, TypeError, "scores must be real numbers"),
        (([0.5], 1.0), {}, ValueError, "confidence"),
        (([0.5],), {"reps": 0}, ValueError, "reps must be a positive integer"),
    ],
)
def test_iqm_interval_refuses_bad_input_naming_it(args, kwargs, error, match):
    with pytest.raises(error, match=match):
        iqm_interval(*args, **kwargs)
