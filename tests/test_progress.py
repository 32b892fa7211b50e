"""Progress a person can follow: stages with their index, elapsed time and an estimate of the time
left, one log line per stage when not on a terminal."""

from __future__ import annotations

import re

from purkinfer import progress as progress_module
from purkinfer.progress import Progress, _clock


def test_log_mode_writes_one_line_per_stage_with_elapsed_and_eta(capsys, monkeypatch):
    clock = iter([100.0, 100.0, 130.0, 190.0])  # made at 100 s; stages entered at 100, 130, 190 s
    monkeypatch.setattr(progress_module.time, "monotonic", lambda: next(clock))
    bar = Progress("log", desc="twin")
    bar.stage("grid and calibration", 1, 4)
    bar.stage("roots: monodomain run 1 (factor 1.00)", 2, 4)
    bar.stage("minimal: monodomain run 1 (factor 1.00)", 3, 4)
    bar.close()
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [
        "twin: stage 1/4 grid and calibration (elapsed 0s)",
        # one stage took 30 s: three left (this one included) -> 90 s
        "twin: stage 2/4 roots: monodomain run 1 (factor 1.00) (elapsed 30s, ETA 1m30s)",
        # two stages took 90 s: two left -> 90 s
        "twin: stage 3/4 minimal: monodomain run 1 (factor 1.00) (elapsed 1m30s, ETA 1m30s)",
    ]


def test_stage_without_a_total_and_off_mode(capsys):
    bar = Progress("log", desc="cohort")
    text = bar.stage("outputs")
    assert re.fullmatch(r"stage outputs \(elapsed \d+s\)", text)
    Progress("off", desc="quiet").stage("nothing shown", 1, 2)
    assert capsys.readouterr().err.strip().splitlines() == [f"cohort: {text}"]


def test_clock_format():
    assert [_clock(s) for s in (0.4, 59.6, 187, 7500)] == ["0s", "1m00s", "3m07s", "2h05m"]
