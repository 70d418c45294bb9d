"""Seeding, device selection and saving tensors, shared by every torch-using module."""

from __future__ import annotations

import os
import random
from pathlib import Path

import numpy as np
import torch

from sepsis_rl.errors import ParameterError
from sepsis_rl.files import atomic_path


def seed_everything(seed: int) -> np.random.Generator:
    """Seed python, numpy and torch; return a numpy Generator for code that takes one.

    Same seed, same machine: same numbers. Deterministic torch kernels are requested where they
    exist (warn_only, since a few CUDA kernels have no deterministic variant).
    """
    if seed < 0:
        raise ParameterError("seed", f"must be >= 0, got {seed}")
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    return np.random.default_rng(seed)


def resolve_device(name: str = "auto") -> torch.device:
    """`auto` picks CUDA when present; `cpu`, `cuda` and `cuda:N` are taken as asked."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ParameterError("device", f"unknown device {name!r} (use auto, cpu or cuda)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ParameterError("device", "cuda asked for but no CUDA device is available")
    if device.type not in {"cpu", "cuda"}:
        raise ParameterError("device", f"unsupported device {name!r} (use auto, cpu or cuda)")
    return device


def save_tensors(tensors: dict, path: Path | str) -> None:
    """torch.save of a dict of tensors to `path`, atomically. torch.save is given a file this function
    opened, not the path: given a path, torch reports a full disk as a RuntimeError without an error
    number, given a file it raises the OSError that `atomic_path` turns into one line naming the file."""
    with atomic_path(path) as temporary, open(temporary, "wb") as file:
        torch.save(tensors, file)
