"""Confidence intervals: for success rates, and for scores aggregated over seeds.

A success rate estimated from ``n`` episodes is a binomial proportion. The Wilson score interval
keeps its coverage close to nominal for small ``n`` and for rates near 0 or 1 (where the robust
options of the paper live), unlike the normal-approximation interval, which collapses to a point
at 0 and 1. The interval is SciPy's (``binomtest(...).proportion_ci(method="wilson")``); this
module only checks the arguments, so that bad input names the argument.

Over seeds, :func:`iqm_interval` gives the interquartile mean and its stratified-bootstrap
interval as the field reports them (Agarwal et al., "Deep RL at the Edge of the Statistical
Precipice", NeurIPS 2021), computed by their library, ``rliable``.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Sequence

import numpy as np
from scipy.stats import binomtest

from robust_options._validation import probability, real_array

__all__ = ["BOOTSTRAP_REPS", "iqm_interval", "iqm_intervals", "wilson_interval"]

#: bootstrap resamples per interval: 2,000 keeps a sweep's summary to seconds, with the 2.5% and
#: 97.5% percentiles resting on 50 resamples each.
BOOTSTRAP_REPS = 2_000


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval ``(low, high)`` for ``successes`` out of ``n`` Bernoulli trials.

    Args:
        successes: number of successes, ``0 <= successes <= n``.
        n: number of trials, ``n >= 1``.
        confidence: two-sided coverage, in ``(0, 1)`` (default 0.95).
    """
    for name, value in (("successes", successes), ("n", n)):
        if isinstance(value, bool) or not hasattr(value, "__index__"):
            raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    successes, n = successes.__index__(), n.__index__()
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, n] = [0, {n}], got {successes}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    interval = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(interval.low), float(interval.high)


def _iqm(scores: np.ndarray) -> np.ndarray:
    """Per column (axis 2 of rliable's runs x tasks x columns array, one task), rliable's
    ``aggregate_iqm`` (SciPy's ``trim_mean(..., 0.25)``) by sorting: the same trimmed values at a
    cost the thousands of resamples can afford."""
    ordered = np.sort(scores[:, 0, :], axis=0)
    cut = int(0.25 * ordered.shape[0])
    return ordered[cut : ordered.shape[0] - cut].mean(axis=0)


@contextlib.contextmanager
def _numpy_global_seed(seed: int) -> Iterator[None]:
    """NumPy's global generator seeded with ``seed``, and put back as it was afterwards.

    rliable 1.2 draws its resamples from ``np.random.choice`` (its ``random_state`` argument reaches
    arch, whose bootstrap it does not draw from), so only the global generator makes the interval
    reproducible; the caller's own use of it is left undisturbed.
    """
    # The legacy global generator is the one rliable draws from.
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def iqm_intervals(
    scores: Sequence[Sequence[float]] | np.ndarray,
    confidence: float = 0.95,
    *,
    reps: int = BOOTSTRAP_REPS,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column of ``scores`` (seeds x columns), the interquartile mean and its bootstrap interval.

    ``(iqm, low, high)``, each with one value per column: the mean of the middle half of the
    column's values (a quarter cut at each end; none for fewer than four seeds) and the percentile
    interval of ``confidence`` from ``reps`` resamples of the seeds, drawn by rliable's
    ``StratifiedBootstrap`` (one task, so the strata are the seeds; each column resampled on its
    own) from NumPy's global generator seeded with ``seed``: the same scores give the same interval.
    """
    from rliable import library

    try:
        values = real_array(scores)
    except TypeError as error:
        raise TypeError(f"scores must be real numbers, seeds x columns: {error}") from None
    if values.ndim != 2 or values.shape[0] == 0 or not np.isfinite(values).all():
        raise ValueError(f"scores must be a finite seeds x columns array with a seed or more, got {values.tolist()}")
    probability(confidence, "confidence", open_low=True, open_high=True)
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    with _numpy_global_seed(seed), warnings.catch_warnings():
        # arch warns that rliable's random_state argument is deprecated; the seed above is what counts.
        warnings.simplefilter("ignore", FutureWarning)
        points, intervals = library.get_interval_estimates(
            {"scores": values[:, None, :]}, _iqm, reps=reps, confidence_interval_size=confidence
        )
    low, high = np.asarray(intervals["scores"], dtype=float).reshape(2, -1)
    return np.asarray(points["scores"], dtype=float), low, high


def iqm_interval(
    scores: Sequence[float] | np.ndarray, confidence: float = 0.95, *, reps: int = BOOTSTRAP_REPS, seed: int = 0
) -> tuple[float, float, float]:
    """The interquartile mean of ``scores`` (one per seed) and its bootstrap interval (``iqm, low,
    high``): :func:`iqm_intervals` of one column."""
    try:
        column = real_array(scores).reshape(-1, 1)
    except TypeError as error:
        raise TypeError(f"scores must be real numbers, one per seed: {error}") from None
    iqm, low, high = iqm_intervals(column, confidence, reps=reps, seed=seed)
    return float(iqm[0]), float(low[0]), float(high[0])
