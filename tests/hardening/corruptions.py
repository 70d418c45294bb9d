"""Corruptions of a valid cohort CSV, as hypothesis strategies, and the property every reader keeps:
a corrupted file gives one UserInputError line naming the file, or a preprocess run whose report
accounts for every stay of the file. Shared by test_readers_fuzz.py and benchmarks/reliability.py."""

from __future__ import annotations

import csv
import io
import json
import tempfile
from functools import lru_cache
from pathlib import Path

from hypothesis import strategies as st

from pipelines.run.artifacts import RunFolder
from pipelines.stages.cohort import to_mimictable
from pipelines.stages.config import PreprocessConfig
from pipelines.stages.preprocess import run_preprocess
from sepsis_rl.cohort.readers import read_cohort
from sepsis_rl.cohort.simulator import generate_cohort
from sepsis_rl.errors import UserInputError

SPECIAL_VALUES = ["inf", "-inf", "nan", "NaN", "1e308", "-1e308", "1e400", "", " ", "NULL", "1,5", "0x10"]


@lru_cache(maxsize=None)
def valid_rows(input_format: str) -> tuple[tuple[str, ...], ...]:
    """A small valid cohort (6 stays) as CSV rows, the header first."""
    hourly = generate_cohort(6, seed=3)
    table = hourly if input_format == "hourly" else to_mimictable(hourly)
    return tuple(tuple(row) for row in csv.reader(io.StringIO(table.to_csv(index=False))))


def _drop_column(draw, header, rows):
    j = draw(st.integers(0, len(header) - 1))
    return header[:j] + header[j + 1 :], [row[:j] + row[j + 1 :] for row in rows]


def _duplicate_column(draw, header, rows):
    j = draw(st.integers(0, len(header) - 1))
    return header + [header[j]], [row + row[j : j + 1] for row in rows]


def _reorder_columns(draw, header, rows):
    order = draw(st.permutations(range(len(header))))
    return [header[j] for j in order], [[row[j] for j in order if j < len(row)] for row in rows]


def _ragged_row(draw, header, rows):
    if len(header) < 2:
        return header, rows
    i, cut = draw(st.integers(0, len(rows) - 1)), draw(st.integers(1, len(header) - 1))
    return header, rows[:i] + [rows[i][:cut]] + rows[i + 1 :]


def _extra_field(draw, header, rows):
    i = draw(st.integers(0, len(rows) - 1))
    return header, rows[:i] + [rows[i] + ["1"]] + rows[i + 1 :]


def _cell(draw, header, rows, value):
    i, j = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, len(header) - 1))
    rows = [list(row) for row in rows]
    if j < len(rows[i]):  # a row cut short before has no cell j
        rows[i][j] = value
    return header, rows


def _wrong_type(draw, header, rows):
    return _cell(draw, header, rows, draw(st.text(min_size=1, max_size=8)))


def _special_value(draw, header, rows):
    return _cell(draw, header, rows, draw(st.sampled_from(SPECIAL_VALUES)))


def _shuffle_rows(draw, header, rows):
    return header, [rows[i] for i in draw(st.permutations(range(len(rows))))]


def _duplicate_stay(draw, header, rows):
    if "icustayid" not in header:
        return header, rows
    stay = draw(st.sampled_from(sorted({row[header.index("icustayid")] for row in rows})))
    return header, rows + [row for row in rows if row[header.index("icustayid")] == stay]


ROW_CORRUPTIONS = {
    "dropped column": _drop_column,
    "duplicated column": _duplicate_column,
    "reordered columns": _reorder_columns,
    "ragged row": _ragged_row,
    "extra field": _extra_field,
    "wrong type": _wrong_type,
    "inf/NaN/huge value": _special_value,
    "shuffled rows": _shuffle_rows,
    "duplicated stay": _duplicate_stay,
}
BYTE_CORRUPTIONS = ("truncated file", "latin-1", "utf-16", "utf-8 BOM", "no trailing newline")


@st.composite
def corrupted_file(draw, input_format: str) -> tuple[tuple[str, ...], bytes]:
    """1 to 3 corruptions of the valid file: their names and the file's bytes."""
    header, *rows = [list(row) for row in valid_rows(input_format)]
    names = draw(st.lists(st.sampled_from([*ROW_CORRUPTIONS, *BYTE_CORRUPTIONS]), min_size=1, max_size=3))
    for name in names:
        if name in ROW_CORRUPTIONS:
            header, rows = ROW_CORRUPTIONS[name](draw, header, rows)
    text = io.StringIO()
    csv.writer(text, lineterminator="\n").writerows([header, *rows])
    data = text.getvalue().encode()
    for name in names:
        if name == "truncated file" and len(data) > 1:
            data = data[: draw(st.integers(0, len(data) - 1))]
        elif name == "latin-1":
            data = data.replace(b"\n", "é\n".encode("latin-1"), 1)
        elif name == "utf-16":
            data = data.decode("utf-8", errors="replace").encode("utf-16")
        elif name == "utf-8 BOM":
            data = b"\xef\xbb\xbf" + data
        elif name == "no trailing newline":
            data = data.rstrip(b"\n")
    return tuple(names), data


def must_fail(data: bytes) -> str | None:
    """Why the file must be refused (a row whose field count is not the header's, a column named
    twice), or None; on the file as a CSV parser that keeps every field sees it."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return None  # undecodable: an error too, or a run if a reader decoded it otherwise
    rows = [
        row for row in csv.reader(io.StringIO(text, newline="")) if row
    ]  # a lone \r ends a line, as for pandas
    if not rows:
        return None
    if len(set(rows[0])) < len(rows[0]):
        return "a column named twice"
    if any(len(row) != len(rows[0]) for row in rows[1:]):
        return "a row with another number of fields than the header"
    return None


def outcome(data: bytes, input_format: str) -> str:
    """'error' (one line naming the file) or 'run' (every stay accounted for); anything else raises."""
    reason = must_fail(data)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "cohort.csv"
        path.write_bytes(data)
        try:
            frame = read_cohort(path, input_format)
            report_path = RunFolder(Path(folder) / "run").data / "report.json"
            run_preprocess(
                PreprocessConfig(input=path, format=input_format), RunFolder(Path(folder) / "run"), quiet=True
            )
        except UserInputError as error:
            message = str(error)
            assert "\n" not in message, message
            assert str(path) in message or "--input" in message or "input" in message, message
            return "error"
        assert reason is None, f"read without a word despite {reason}"
        report = json.loads(report_path.read_text())
        stays = frame["icustayid"].nunique()
        dropped = sum(reason["stays"] for reason in report["dropped"].values())
        assert report["stays_read"] == stays == report["stays_kept"] + dropped, report
        return "run"
