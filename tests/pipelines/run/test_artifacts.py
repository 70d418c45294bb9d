import json

import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder, atomic_path, record_stage, write_json, write_table
from sepsis_rl.config import StrictConfig
from sepsis_rl.errors import UserInputError


def test_atomic_path_leaves_nothing_when_the_block_fails(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as temporary:
            temporary.write_text("half written")
            raise RuntimeError("crash")
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]


def test_write_table_by_suffix(tmp_path):
    frame = pd.DataFrame({"a": [1, 2]})
    write_table(tmp_path / "t.csv", frame)
    write_table(tmp_path / "t.parquet", frame)
    assert pd.read_csv(tmp_path / "t.csv").equals(pd.read_parquet(tmp_path / "t.parquet"))
    with pytest.raises(UserInputError, match="suffix"):
        write_table(tmp_path / "t.xlsx", frame)


def test_manifest_appends_one_entry_per_stage_with_hashes(tmp_path):
    class StageConfig(StrictConfig):
        steps: int = 5

    run = RunFolder(tmp_path / "run")
    data = tmp_path / "input.json"
    write_json(data, {"x": 1})
    record_stage(run, "first", StageConfig(), seed=1, inputs=[data])
    record_stage(run, "second", StageConfig(steps=6), seed=2)
    stages = json.loads(run.manifest.read_text())["stages"]
    assert [stage["stage"] for stage in stages] == ["first", "second"]
    assert stages[0]["config"] == {"steps": 5} and stages[1]["seed"] == 2
    assert len(stages[0]["inputs"][str(data)]) == 64
    assert "torch" in stages[0]["versions"]


def test_require_names_the_command_that_makes_the_file(tmp_path):
    run = RunFolder(tmp_path)
    with pytest.raises(UserInputError, match="sepsis-rl preprocess"):
        run.require(run.split("train"), "preprocess")


def test_written_files_get_the_usual_mode_not_mkstemps_0600(tmp_path):
    import os

    path = write_json(tmp_path / "a.json", {})
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
