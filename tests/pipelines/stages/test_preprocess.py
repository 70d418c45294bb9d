import json
import sys
import types

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cli.main import app
from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import PreprocessConfig
from pipelines.stages.preprocess import run_preprocess
from sepsis_rl.errors import UserInputError
from tests.features.cohort_fixture import hourly_cohort, hourly_stay

C1, C2 = -0.125, -2.0
ALL_TRAIN = dict(train_fraction=1.0, val_fraction=0.0, test_fraction=0.0)


def hand_made_hourly() -> pd.DataFrame:
    nan = np.nan
    return pd.concat(
        [
            hourly_stay(
                10,
                8,
                died=1,
                HR=[80, 90, 100, 110, 120, 120, 120, 120],
                input_hourly=[100, 0, 0, 0, 0, 0, 200, 100],
                max_dose_vaso=[0, 0, 0, 0, 0, 0.3, 0.1, 0],
                Arterial_lactate=[2, nan, nan, 4, nan, 5, nan, nan],
                MeanBP=[85] * 4 + [60] * 4,
                Platelets_count=120,
            ),
            hourly_stay(
                20,
                [0, 1, 2, 3, 8, 9, 10, 11],
                HR=80,
                GCS=14,
                input_hourly=[0, 0, 0, 400, 0, 0, 0, 500],
                max_dose_vaso=[0, 0, 0, 0.05, 0, 0, 0, 0],
            ),
            hourly_stay(
                30,
                80,
                input_hourly=[200] + [0] * 79,
                max_dose_vaso=[0] * 5 + [0.2] + [0] * 74,
                Arterial_lactate=nan,
            ),
            hourly_stay(40, 1, input_hourly=100),  # one step: too short
            hourly_stay(50, 4, died=nan, input_hourly=100),  # no outcome
            hourly_stay(60, 4, input_hourly=nan, max_dose_vaso=nan),  # no dose charted at all
        ],
        ignore_index=True,
    )


@pytest.fixture()
def hand_run(tmp_path):
    path = tmp_path / "cohort.csv"
    hand_made_hourly().to_csv(path, index=False)
    run = RunFolder(tmp_path / "run")
    summary = run_preprocess(PreprocessConfig(input=path, **ALL_TRAIN), run, quiet=True)
    return run, summary


def test_hand_made_hourly_fixture_gives_the_hand_computed_table(hand_run):
    run, _ = hand_run
    table = pd.read_parquet(run.split("train")).set_index(["icustayid", "step"])
    stay10, stay20, stay30 = table.loc[10], table.loc[20], table.loc[30]
    assert stay10["HR"].tolist() == [95, 120]
    assert stay10["Arterial_lactate"].tolist() == [3, 5]
    assert stay10["iv_fluid"].tolist() == [100, 300] and stay10["vaso_dose"].tolist() == [0, 0.3]
    assert stay20["iv_fluid"].tolist() == [400, 0, 500] and stay20["vaso_dose"].tolist() == [0.05, 0, 0]
    assert len(stay30) == 18  # hours 72-79 are past the window
    # IV doses > 0 in train: 100 200 300 400 500 -> edges 200 300 400; vaso: 0.05 0.2 0.3 -> 0.125 0.2 0.25
    assert stay10["iv_bin"].tolist() == [1, 2] and stay20["iv_bin"].tolist() == [3, 0, 4]
    assert stay10["vaso_bin"].tolist() == [0, 4] and stay20["vaso_bin"].tolist() == [1, 0, 0]
    assert stay10["action"].tolist() == [5, 14] and stay20["action"].tolist() == [16, 0, 20]
    assert stay30["action"].tolist()[:3] == [5, 2, 0]
    transform = json.loads(run.transform.read_text())
    assert transform["iv_bin_edges"] == [200, 300, 400] and transform["iv_bin_median"] == [
        0,
        150,
        300,
        400,
        500,
    ]
    assert transform["vaso_bin_edges"] == pytest.approx([0.125, 0.2, 0.25])
    assert transform["vaso_bin_median"] == pytest.approx([0, 0.05, 0.2, 0.25, 0.3])
    # SOFA: stay 10 platelets 120 (1), then MAP 60 on 0.3 vasopressor (4); stay 20 GCS 14 (1), vaso 0.05 (3)
    assert stay10["sofa"].tolist() == [1, 5] and stay20["sofa"].tolist() == [4, 1, 1]
    assert stay30["sofa"].tolist() == [0, 4] + [0] * 16  # vasopressor 0.2 > 0.1 in step 1
    # lactate of stay 30 never charted: the train median of 3, 5, 1, 1, 1 = 1
    assert stay30["Arterial_lactate"].tolist() == [1.0] * 18
    assert stay10["reward_terminal"].tolist() == [0, -15] and stay20["reward_terminal"].tolist() == [0, 0, 15]
    assert stay10["reward_hand"].tolist() == pytest.approx([C1 * 4 + C2 * np.tanh(2), -15])
    assert stay20["reward_hand"].tolist() == pytest.approx([C1 * -3, -0.025, 15])
    assert stay30["reward_hand"].tolist() == [C1 * 4, C1 * -4] + [0] * 15 + [15]
    assert stay10["done"].tolist() == [False, True] and stay10["died"].tolist() == [1, 1]
    assert table["s_HR"].dtype == np.float32


def test_report_counts_every_row_and_every_dropped_stay(hand_run):
    run, summary = hand_run
    report = json.loads((run.data / "report.json").read_text())
    assert report["stays_read"] == 6 and report["rows_read"] == 8 + 8 + 80 + 1 + 4 + 4
    assert report["rows_beyond_72h"] == 8
    assert report["dropped"] == {
        "no dose charted": {"stays": 1, "steps": 1},
        "no outcome": {"stays": 1, "steps": 1},
        "too short (< 2 steps)": {"stays": 1, "steps": 1},
    }
    assert report["stays_kept"] == 3 and report["steps_kept"] == 2 + 3 + 18
    assert report["missing_fraction_before_imputation"]["Arterial_lactate"] == round(18 / 23, 4)
    assert report["splits"]["train"]["mortality"] == pytest.approx(1 / 3)
    assert sum(report["splits"]["train"]["action_counts"]) == 23
    assert summary["stays kept"] == 3
    manifest = json.loads(run.manifest.read_text())
    assert manifest["stages"][-1]["stage"] == "preprocess"


def test_hand_made_mimictable_fixture_gives_the_hand_computed_table(tmp_path):
    stays = []
    for stay, died, blocs, fluid, vaso, urine, creatinine in [
        (1, 1, [1, 2, 3], [0, 250, 500], [0, 0.1, 0.5], [400, 100, 20], [1.0, 2.0, 3.6]),
        (2, 0, [1, 2], [100, 0], [0, 0.2], [400, 400], [1.0, 1.0]),
    ]:
        frame = hourly_stay(stay, len(blocs), died=died, Creatinine=creatinine).drop(
            columns=["input_hourly", "max_dose_vaso", "output_hourly"]
        )
        frame["charttime"] = [7_000_000 + 14_400 * bloc for bloc in blocs]
        frame = frame.assign(bloc=blocs, input_4hourly=fluid, max_dose_vaso=vaso, output_4hourly=urine)
        stays.append(frame)
    path = tmp_path / "mimictable.parquet"
    pd.concat(stays).to_parquet(path)
    run = RunFolder(tmp_path / "run")
    run_preprocess(PreprocessConfig(input=path, format="mimictable", **ALL_TRAIN), run, quiet=True)
    table = pd.read_parquet(run.split("train"))
    # vaso 0.1 scores 3, 0.2 and 0.5 score 4; creatinine 2.0 -> 2, 3.6 -> 3; urine 20 mL/4 h = 120/day -> 4
    assert table["sofa"].tolist() == [0, 5, 8, 0, 4]
    # IV > 0: 100 250 500 -> edges 175 250 375; vaso > 0: 0.1 0.2 0.5 -> 0.15 0.2 0.35
    assert table["action"].tolist() == [0, 5 * 2 + 1, 5 * 4 + 4, 5 * 1 + 0, 0 * 5 + 2]
    assert table["reward_hand"].tolist() == pytest.approx([C1 * 5, C1 * 3, -15, C1 * 4, 15])
    assert json.loads(run.transform.read_text())["iv_bin_median"] == [0, 100, 250, 375, 500]


def test_same_seed_same_tables_and_splits_are_disjoint(tmp_path):
    path = tmp_path / "cohort.parquet"
    hourly_cohort(30, hours=16).to_parquet(path)
    tables = []
    for name in ("a", "b"):
        run = RunFolder(tmp_path / name)
        run_preprocess(PreprocessConfig(input=path, seed=4), run, quiet=True)
        tables.append({split: pd.read_parquet(run.split(split)) for split in ("train", "val", "test")})
    for split in tables[0]:
        pd.testing.assert_frame_equal(tables[0][split], tables[1][split])
    ids = [set(tables[0][split]["icustayid"]) for split in ("train", "val", "test")]
    assert not (ids[0] & ids[1] or ids[0] & ids[2] or ids[1] & ids[2])
    assert [len(i) for i in ids] == [21, 3, 6]


def test_without_input_the_synthetic_cohort_is_generated_and_saved(tmp_path, monkeypatch):
    calls = []

    def generate_cohort(n_patients, seed, progress=None):
        calls.append((n_patients, seed))
        return hourly_cohort(n_patients, hours=12, seed=seed)

    monkeypatch.setitem(
        sys.modules, "sepsis_rl.cohort.simulator", types.SimpleNamespace(generate_cohort=generate_cohort)
    )
    run = RunFolder(tmp_path / "run")
    summary = run_preprocess(PreprocessConfig(patients=12, seed=5), run, quiet=True)
    assert calls == [(12, 5)] and summary["stays read"] == 12
    assert len(pd.read_parquet(run.data / "cohort_hourly.parquet")["icustayid"].unique()) == 12


def test_without_input_and_without_simulator_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "sepsis_rl.cohort.simulator", None)
    with pytest.raises(UserInputError, match="simulator is not built yet"):
        run_preprocess(PreprocessConfig(), RunFolder(tmp_path), quiet=True)


def cli_case(tmp_path, case):
    """Write the input of one bad-input case; return the extra CLI arguments."""
    frame = pd.concat([hourly_stay(1, 6), hourly_stay(2, 6)], ignore_index=True)
    path = tmp_path / "cohort.csv"
    extra = []
    if case == "missing column":
        frame = frame.drop(columns=["GCS"])
    elif case == "non-numeric":
        frame = frame.astype({"HR": object})
        frame.loc[7, "HR"] = "n/a?"
    elif case == "duplicated":
        frame.loc[8, "charttime"] = frame.loc[7, "charttime"]
    elif case == "negative dose":
        frame.loc[9, "input_hourly"] = -100
    elif case == "out of order":
        frame.loc[[2, 3], "charttime"] = frame.loc[[3, 2], "charttime"].to_numpy()
    elif case == "unknown format":
        extra = ["--format", "wide"]
    elif case == "unknown column-map key":
        (tmp_path / "map.toml").write_text('heart_rate = "HR"\n')
        extra = ["--columns", str(tmp_path / "map.toml")]
    frame.to_csv(path, index=False)
    if case == "empty file":
        path.write_text("")
    return ["--input", str(path), *extra]


@pytest.mark.parametrize(
    "case, expected",
    [
        ("missing column", ["cohort.csv", "'GCS'"]),
        ("non-numeric", ["cohort.csv", "'HR'", "row 8"]),
        ("empty file", ["cohort.csv", "empty file"]),
        ("duplicated", ["cohort.csv", "'charttime'", "row 9", "duplicated"]),
        ("negative dose", ["cohort.csv", "'input_hourly'", "row 10"]),
        ("out of order", ["cohort.csv", "'charttime'", "row 4", "out of order"]),
        ("unknown format", ["format", "hourly"]),
        ("unknown column-map key", ["map.toml", "unknown key 'heart_rate'"]),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, case, expected):
    result = CliRunner().invoke(
        app, ["preprocess", *cli_case(tmp_path, case), "--run", str(tmp_path / "run"), "--quiet"]
    )
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    for fragment in expected:
        assert fragment in lines[0]


def test_cli_writes_the_run_folder(tmp_path):
    path = tmp_path / "cohort.parquet"
    hourly_cohort(20, hours=12).to_parquet(path)
    result = CliRunner().invoke(
        app,
        [
            "preprocess",
            "--input",
            str(path),
            "--outcome",
            "mortality_90d",
            "--run",
            str(tmp_path / "run"),
            "--quiet",
            "--seed",
            "1",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "stays kept: 20" in result.output
    for name in ("train.parquet", "val.parquet", "test.parquet", "transform.json", "report.json"):
        assert (tmp_path / "run" / "data" / name).is_file()


def test_config_file_sets_reward_constants_and_bad_fractions_are_one_line(tmp_path):
    path = tmp_path / "cohort.csv"
    hand_made_hourly().to_csv(path, index=False)
    config = tmp_path / "preprocess.toml"
    config.write_text(
        "[preprocess]\ntrain_fraction = 1.0\nval_fraction = 0.0\ntest_fraction = 0.0\n"
        "[preprocess.hand_reward]\nc1 = 0.0\nterminal = 1.0\n"
    )
    result = CliRunner().invoke(
        app,
        [
            "preprocess",
            "--input",
            str(path),
            "--config",
            str(config),
            "--run",
            str(tmp_path / "run"),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    table = pd.read_parquet(tmp_path / "run" / "data" / "train.parquet").set_index(["icustayid", "step"])
    assert table.loc[20, "reward_hand"].tolist() == pytest.approx([0.0, -0.025, 1.0])
    config.write_text("[preprocess]\ntrain_fraction = 0.9\n")
    result = CliRunner().invoke(
        app,
        [
            "preprocess",
            "--input",
            str(path),
            "--config",
            str(config),
            "--run",
            str(tmp_path / "run"),
            "--quiet",
        ],
    )
    assert (
        result.exit_code == 2 and "must be 1, got 1.2" in result.output and "Traceback" not in result.output
    )


def test_mimictable_without_input_and_unknown_outcome_are_user_errors(tmp_path):
    with pytest.raises(UserInputError, match="--format mimictable needs --input"):
        run_preprocess(PreprocessConfig(format="mimictable"), RunFolder(tmp_path), quiet=True)
    result = CliRunner().invoke(app, ["preprocess", "--outcome", "died_at_home", "--run", str(tmp_path)])
    assert result.exit_code == 2 and "outcome" in result.output and "Traceback" not in result.output


def test_a_run_with_trained_artifacts_is_preprocessed_again_only_with_force(tmp_path):
    hourly_cohort(20, seed=0).to_csv(tmp_path / "cohort.csv", index=False)
    run = RunFolder(tmp_path / "run")
    command = ["preprocess", "--input", str(tmp_path / "cohort.csv"), "--run", str(run.root), "--quiet"]
    assert CliRunner().invoke(app, command).exit_code == 0
    assert CliRunner().invoke(app, command).exit_code == 0  # data alone: nothing trained to lose
    (run.policies / "d3qn-s0").mkdir(parents=True)
    run.relabelled.mkdir()
    (run.split("train", relabelled=True)).write_bytes(b"relabelled")
    transform = run.transform.read_bytes()
    refused = CliRunner().invoke(app, command)
    assert refused.exit_code == 2 and len(refused.output.strip().splitlines()) == 1
    assert "--force" in refused.output and str(run.policies) in refused.output
    assert run.transform.read_bytes() == transform and run.relabelled.is_dir()
    forced = CliRunner().invoke(app, [*command, "--force"])
    assert forced.exit_code == 0, forced.output
    assert f"warning: preprocess --force: {run.policies} stay" in forced.output
    assert not run.relabelled.exists() and (run.policies / "d3qn-s0").is_dir()
