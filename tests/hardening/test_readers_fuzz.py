"""Random corruptions of a valid hourly and MIMICtable CSV never give a traceback (property-based).

A modest number of examples here; `benchmarks/reliability.py` runs many more for the report."""

import pytest
from hypothesis import HealthCheck, given, settings

from sepsis_rl.cohort.readers import read_hourly
from sepsis_rl.errors import UserInputError
from tests.hardening.corruptions import corrupted_file, outcome, valid_rows

FAST = settings(
    max_examples=10, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)


@pytest.mark.parametrize("input_format", ["hourly", "mimictable"])
def test_a_corrupted_file_is_one_line_error_or_a_run_that_accounts_for_every_stay(input_format):
    @FAST
    @given(corrupted_file(input_format))
    def check(corruption):
        names, data = corruption
        assert outcome(data, input_format) in ("error", "run")

    check()


def write(tmp_path, text):
    path = tmp_path / "cohort.csv"
    path.write_text(text)
    return path


def test_a_file_cut_in_its_last_row_names_that_row(tmp_path):
    header, *rows = valid_rows("hourly")
    lines = [",".join(row) for row in (header, *rows)]
    cut = "\n".join(lines)[: -len(lines[-1]) // 2]  # half of the last row
    with pytest.raises(
        UserInputError, match=rf"row {len(rows)}: \d+ fields where the header has {len(header)}"
    ):
        read_hourly(write(tmp_path, cut))


def test_a_short_row_in_a_quoted_file_and_a_column_named_twice_are_errors(tmp_path):
    header, *rows = valid_rows("hourly")
    quoted = [",".join(f'"{cell}"' for cell in row) for row in (header, *rows)]
    quoted[3] = quoted[3].rsplit(",", 2)[0]
    with pytest.raises(UserInputError, match="row 3: .* ends after column"):
        read_hourly(write(tmp_path, "\n".join(quoted) + "\n"))
    twice = [",".join([*row, row[8]]) for row in (header, *rows)]
    with pytest.raises(UserInputError, match="column 'HR' is named twice"):
        read_hourly(write(tmp_path, "\n".join(twice) + "\n"))


def test_a_stay_id_too_large_for_an_exact_integer_is_an_error(tmp_path):
    header, *rows = [list(row) for row in valid_rows("hourly")]
    rows[4][0] = "1e20"
    text = "\n".join(",".join(row) for row in (header, *rows)) + "\n"
    with pytest.raises(UserInputError, match="'icustayid' row 5: 1e\\+20 is not an integer id"):
        read_hourly(write(tmp_path, text))
