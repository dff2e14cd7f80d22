"""Test-wide settings."""

import os

import pytest
import torch

# Small networks on two contended threads run many times slower than on one (CI has 2 cores); the
# variable reaches train_run (default_threads) and the CLI's subprocesses too.
os.environ["OMP_NUM_THREADS"] = "1"
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Each test leaves torch on the threads it found (train_run takes every core the process may use)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
