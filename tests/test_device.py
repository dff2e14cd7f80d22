"""What the machine offers a training process (``robust_options.algos.common.device``)."""

from __future__ import annotations

import os

import pytest

from robust_options.algos import default_threads


def test_default_threads_is_the_process_s_cpus_capped_by_a_set_omp_num_threads(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    every = default_threads()
    assert 1 <= every <= (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count())
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert default_threads() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", str(every + 5))
    assert default_threads() == every  # a larger request does not add CPUs


@pytest.mark.parametrize("value", ["", "0", "two", "-3", " "])
def test_an_unset_or_meaningless_omp_num_threads_is_ignored(monkeypatch, value):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    every = default_threads()
    monkeypatch.setenv("OMP_NUM_THREADS", value)
    assert default_threads() == every
