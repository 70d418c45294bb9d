import pytest
import torch

from sepsis_rl.errors import UserInputError
from sepsis_rl.runtime import resolve_device, seed_everything


def test_same_seed_same_numbers():
    seed_everything(3)
    first = torch.rand(4), seed_everything(3).random()
    seed_everything(3)
    second = torch.rand(4), seed_everything(3).random()
    assert torch.equal(first[0], second[0]) and first[1] == second[1]


def test_devices():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(UserInputError, match="^device: "):
        resolve_device("tpu")
    with pytest.raises(UserInputError, match="^seed: "):
        seed_everything(-1)
    if not torch.cuda.is_available():
        with pytest.raises(UserInputError, match="no CUDA"):
            resolve_device("cuda")
