"""Test-wide settings."""

import torch

# Small networks on two contended threads run many times slower than on one (CI has 2 cores).
torch.set_num_threads(1)
