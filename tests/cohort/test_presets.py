"""Column presets on small hand-made files in the AI Clinician and MIMIC-IV-port layouts."""

import pandas as pd
import pytest

from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import PreprocessConfig
from pipelines.stages.preprocess import run_preprocess
from sepsis_rl.cohort.presets import COLUMN_PRESETS
from sepsis_rl.cohort.readers import read_cohort
from sepsis_rl.errors import UserInputError
from tests.features.cohort_fixture import hourly_stay


def design_mimictable() -> pd.DataFrame:
    """Two stays in the design's mimictable layout (age in years), extra columns of the extraction."""
    stays = []
    for stay, died, blocs, fluid, vaso in [
        (1, 1, [1, 2, 3], [0, 250, 500], [0, 0.1, 0.5]),
        (2, 0, [1, 2], [100, 0], [0, 0.2]),
    ]:
        frame = hourly_stay(stay, len(blocs), died=died, age=[70, 70, 70][: len(blocs)]).drop(
            columns=["input_hourly", "output_hourly"]
        )
        frame["charttime"] = [7_000_000 + 14_400 * bloc for bloc in blocs]
        frame = frame.assign(bloc=blocs, input_4hourly=fluid, max_dose_vaso=vaso, output_4hourly=400.0)
        frame["median_dose_vaso"] = frame["max_dose_vaso"]
        frame["SOFA"] = 3  # columns of the extraction that the reader ignores
        frame["input_total"] = frame["input_4hourly"].cumsum()
        stays.append(frame)
    return pd.concat(stays, ignore_index=True)


def aiclinician_file(tmp_path) -> pd.DataFrame:
    frame = design_mimictable()
    frame["age"] = frame["age"] * 365.25  # the AI Clinician's age is in days
    frame.to_csv(tmp_path / "MIMICtable.csv", index=False)
    return frame


def mimic4_file(tmp_path) -> pd.DataFrame:
    frame = design_mimictable().rename(
        columns={
            "charttime": "timestep",
            "input_4hourly": "input_step",
            "output_4hourly": "output_step",
            "mortality_90d": "morta_90",
        }
    )
    frame.to_csv(tmp_path / "MIMICtable.csv", index=False)
    return frame


@pytest.mark.parametrize("preset, write", [("aiclinician", aiclinician_file), ("mimic4", mimic4_file)])
def test_a_preset_reads_its_layout_as_the_design_table(tmp_path, preset, write):
    write(tmp_path)
    read = read_cohort(tmp_path / "MIMICtable.csv", "mimictable", preset)
    expected = design_mimictable()
    for column in ("age", "charttime", "input_4hourly", "output_4hourly", "mortality_90d", "max_dose_vaso"):
        assert read[column].tolist() == pytest.approx(expected[column].tolist()), column


def test_the_preset_preprocesses_like_the_design_layout(tmp_path):
    """`--columns aiclinician` on an AI Clinician file gives the table the design layout gives."""
    aiclinician_file(tmp_path)
    design_mimictable().to_csv(tmp_path / "design.csv", index=False)
    tables = {}
    for name, path, columns in [("preset", "MIMICtable.csv", "aiclinician"), ("design", "design.csv", None)]:
        run = RunFolder(tmp_path / name)
        settings = dict(train_fraction=1.0, val_fraction=0.0, test_fraction=0.0, outcome="mortality_90d")
        config = PreprocessConfig(input=tmp_path / path, format="mimictable", columns=columns, **settings)
        run_preprocess(config, run, quiet=True)
        tables[name] = pd.read_parquet(run.split("train"))
    pd.testing.assert_frame_equal(tables["preset"], tables["design"])
    assert tables["preset"]["age"].tolist() == pytest.approx([70.0] * 5)


def test_age_in_the_wrong_unit_is_an_error_not_a_silent_conversion(tmp_path):
    design_mimictable().to_csv(tmp_path / "years.csv", index=False)  # years, not the preset's days
    with pytest.raises(
        UserInputError, match=r"years.csv: column 'age': median 70 is not in days .*aiclinician"
    ):
        read_cohort(tmp_path / "years.csv", "mimictable", "aiclinician")


def test_a_missing_column_is_named_as_the_file_calls_it(tmp_path):
    mimic4_file(tmp_path).drop(columns=["input_step"]).to_csv(tmp_path / "MIMICtable.csv", index=False)
    with pytest.raises(UserInputError, match=r"column 'input_step' \(for input_4hourly\) not in"):
        read_cohort(tmp_path / "MIMICtable.csv", "mimictable", "mimic4")


def test_an_absent_outcome_column_is_left_to_the_outcome_check(tmp_path):
    mimic4_file(tmp_path).drop(columns=["morta_90"]).to_csv(tmp_path / "MIMICtable.csv", index=False)
    read = read_cohort(tmp_path / "MIMICtable.csv", "mimictable", "mimic4")
    assert "mortality_90d" not in read and "died_in_hosp" in read


def test_a_preset_names_its_format(tmp_path):
    aiclinician_file(tmp_path)
    with pytest.raises(
        UserInputError, match="--columns aiclinician: a mimictable layout; pass --format mimictable"
    ):
        read_cohort(tmp_path / "MIMICtable.csv", "hourly", "aiclinician")


def test_preprocess_help_lists_the_presets():
    from typer.testing import CliRunner

    from cli.main import app

    result = CliRunner().invoke(app, ["preprocess", "--help"], terminal_width=200)
    assert result.exit_code == 0 and all(name in result.output for name in COLUMN_PRESETS)
