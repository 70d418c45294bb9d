import tempfile
from pathlib import Path

import pytest
import torch

from sepsis_rl import files
from sepsis_rl.errors import UserInputError
from sepsis_rl.runtime import resolve_device, save_tensors, seed_everything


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


def test_a_full_disk_while_saving_tensors_is_one_line_naming_the_file(tmp_path, monkeypatch):
    """The temporary file is a link to /dev/full, whose every write fails with ENOSPC, as a full disk's."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    make_folder = tempfile.mkdtemp

    def folder_on_a_full_disk(**kwargs):
        folder = make_folder(**kwargs)
        (Path(folder) / "weights.pt").symlink_to("/dev/full")
        return folder

    monkeypatch.setattr(files.tempfile, "mkdtemp", folder_on_a_full_disk)
    target = tmp_path / "weights.pt"
    with pytest.raises(UserInputError, match=rf"^{target}: cannot write it \(No space left on device\)$"):
        save_tensors({"weights": torch.zeros(100_000)}, target)
    assert list(tmp_path.iterdir()) == []
