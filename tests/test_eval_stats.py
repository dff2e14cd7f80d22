"""Wilson score intervals against closed forms, published values and SciPy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from robust_options.eval import wilson_interval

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
