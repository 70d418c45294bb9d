"""Shared test settings: one torch thread (these networks are small; two threads only contend)."""

import torch

torch.set_num_threads(1)
