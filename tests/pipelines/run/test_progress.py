"""Progress when stderr is not a terminal: a line every 30 s or every tenth of the work."""

from pipelines.run import progress as progress_module
from pipelines.run.progress import ProgressLog, progress_bar


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def lines_of(capsys):
    return capsys.readouterr().err.strip().splitlines()


def test_fast_work_writes_a_line_at_each_tenth_with_the_time_left(capsys):
    clock = Clock()
    log = ProgressLog("train d3qn-ec", 1000, clock)
    for done in range(1, 1001):
        clock.now = done * 0.01  # 10 s in all: the 30 s interval never comes
        log(done, loss=0.5)
    log.finish()
    lines = lines_of(capsys)
    assert len(lines) == 10
    assert lines[0] == "train d3qn-ec: 100/1000 (10%), 0:01 elapsed, about 0:09 left  loss 0.5"
    assert lines[-1] == "train d3qn-ec: 1000/1000 (100%), 0:10 elapsed  loss 0.5"


def test_slow_work_writes_a_line_every_30_seconds_between_tenths(capsys):
    clock = Clock()
    log = ProgressLog("FQE fit 1 of 2: a", 100, clock)
    for done in range(1, 11):
        clock.now = done * 20.0  # a tenth of the work takes 200 s
        log(done)
    lines = lines_of(capsys)
    # at 40 s, 80 s, 120 s, 160 s and at the tenth (200 s)
    assert [line.removeprefix("FQE fit 1 of 2: a: ").split(" ")[0] for line in lines[:-1]] == [
        "2/100",
        "4/100",
        "6/100",
        "8/100",
    ]
    assert lines[-1].startswith("FQE fit 1 of 2: a: 10/100 (10%), 3:20 elapsed, about 30:00 left")


def test_a_total_given_later_counts_the_tenths_of_it(capsys):
    clock = Clock()
    log = ProgressLog("fqi-rf seed 0", 1, clock)
    log(0, total=20)
    log(1)
    assert lines_of(capsys) == []  # 5% and no time passed
    clock.now = 31.0
    log(2)
    assert lines_of(capsys) == ["fqi-rf seed 0: 2/20 (10%), 0:31 elapsed, about 4:39 left"]


def test_progress_bar_writes_lines_when_stderr_is_no_terminal_and_no_last_one_on_failure(capsys):
    assert not progress_module.console.is_terminal  # pytest captures stderr
    with progress_bar("relabel", total=2) as update:
        update(1)
        update(2)
    assert [line.split(",")[0] for line in lines_of(capsys)] == ["relabel: 1/2 (50%)", "relabel: 2/2 (100%)"]
    with progress_bar("relabel", total=2, quiet=True) as update:
        update(2)
    assert lines_of(capsys) == []
    try:
        with progress_bar("relabel", total=4) as update:
            update(1)
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    assert [line.split(",")[0] for line in lines_of(capsys)] == ["relabel: 1/4 (25%)"]
