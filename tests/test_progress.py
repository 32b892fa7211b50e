"""Progress a person can follow: stages with their index, elapsed time and an estimate of the time
left, one log line per stage when not on a terminal."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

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


# ---------------------------------------------------------------------- a settable clock
class Clock:
    """``time.monotonic`` replaced by a clock the test sets (s)."""

    def __init__(self, monkeypatch):
        self.now = 0.0
        monkeypatch.setattr(progress_module.time, "monotonic", lambda: self.now)


def test_update_lines_carry_elapsed_and_an_eta_from_the_rate_or_the_caller(capsys, monkeypatch):
    clock = Clock(monkeypatch)
    bar = Progress("log", desc="cohort", total=4, unit="job", initial=1)  # one job finished before
    clock.now = 10.0
    bar.update(1, done=2, failed=0)  # one job made in 10 s, two left -> 20 s
    clock.now = 12.0
    bar.update(1, eta=5.0)  # the caller's estimate wins
    bar.close()
    assert capsys.readouterr().err.strip().splitlines() == [
        "cohort: job 2/4 done=2 failed=0 (elapsed 10s, ETA 20s)",
        "cohort: job 3/4 (elapsed 12s, ETA 5s)",
    ]


def test_twin_stages_estimate_runs_left_times_the_mean_run_time(capsys, monkeypatch):
    from purkinfer.pipeline.twin.progress import TwinStages

    clock = Clock(monkeypatch)
    stages = TwinStages("log", "twin s", ["roots", "minimal"])
    stages.stage("grid and calibration")
    stages.configuration("roots")
    clock.now = 10.0
    stages.run(2.0)  # no run has a time yet: no estimate
    clock.now = 40.0
    stages.run_done()  # 30 s
    # no configuration finished: its runs so far + 1 = 2 stand in for the mean (a lower bound):
    # 1 left here + 2 for minimal, 30 s each
    stages.run(3.0)
    clock.now = 60.0
    stages.run_done()  # 20 s
    stages.configuration_done(2)
    stages.configuration("minimal")
    stages.run(3.0, rv_ratio=1.5)  # 2 runs expected (the mean of roots'), 25 s each
    clock.now = 100.0
    stages.run_done()  # 40 s: mean 30 s
    stages.run(4.0)  # 1 run left
    clock.now = 130.0
    stages.run_done()
    stages.configuration_done(2)
    stages.stage("outputs and figures")  # no run left: no estimate
    assert capsys.readouterr().err.strip().splitlines() == [
        "twin s: stage grid and calibration (elapsed 0s)",
        "twin s: stage roots 1/2: monodomain run 1, endocardial factor 2 (elapsed 10s)",
        "twin s: stage roots 1/2: monodomain run 2, endocardial factor 3 (elapsed 40s, ETA >=1m30s)",
        "twin s: stage minimal 2/2: monodomain run 1, endocardial factor 3, RV ratio 1.5 (elapsed 1m00s, ETA 50s)",
        "twin s: stage minimal 2/2: monodomain run 2, endocardial factor 4 (elapsed 1m40s, ETA 30s)",
        "twin s: stage outputs and figures (elapsed 2m10s)",
    ]
    # a configuration read back finished counts its recorded run times
    again = TwinStages("off", "twin s", ["roots", "minimal"])
    again.configuration("roots")
    again.configuration_done(3, [10.0, 20.0, 30.0])
    assert again.eta() == (60.0, False)  # minimal left: 3 runs of 20 s


def test_twin_progress_modes():
    from purkinfer.pipeline.twin.progress import progress_modes

    assert [progress_modes(p) for p in (False, True, "log", "steps", "off")] == [
        ("off", False),
        ("auto", True),
        ("log", False),
        ("auto", True),
        ("off", False),
    ]
    with pytest.raises(ValueError, match="twin progress 'loud'"):
        progress_modes("loud")


def test_inference_eta_follows_the_rule_nearest_to_firing():
    from purkinfer.infer.samplers.base import StopRule, remaining_time

    start = {"iteration": 0, "simulations": 10, "elapsed_s": 4.0}  # after the initial population
    state = {"iteration": 5, "simulations": 25, "elapsed_s": 10.0}  # 15 simulations in 6 s
    assert remaining_time(StopRule(max_simulations=100), state, start) == pytest.approx(30.0)  # 75 left
    both = StopRule(max_simulations=100, max_iterations=10)
    assert remaining_time(both, state, start) == pytest.approx(6.0)  # 5 iterations of 1.2 s fire first
    assert remaining_time(StopRule(max_time_s=40.0), state, start) == pytest.approx(30.0)
    assert remaining_time(StopRule(target_discrepancy=0.1), state, start) is None  # no known end
    assert remaining_time(StopRule(max_simulations=100), start, start) is None  # nothing made yet


# ---------------------------------------------------------------------- tiny real runs
WARNING = re.compile(r"\b\w*Warning\b|warnings\.warn")
STAGE = re.compile(r"(?P<desc>.+?): stage (?P<name>.+) \(elapsed (?P<elapsed>[0-9hms]+)(?:, ETA (?P<eta>>=)?[0-9hms]+)?\)")


@pytest.fixture(scope="module")
def activation_files(tmp_path_factory):
    """An activation JSON (one LV and one RV root on ``synthetic:4``) and its Eikonal QRS as the target."""
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.subjects import load_subject

    root = tmp_path_factory.mktemp("activation")
    heart = load_subject("synthetic:4").heart
    roots = [int(np.flatnonzero(heart.lv_endocardium)[0]), int(np.flatnonzero(heart.rv_endocardium)[0])]
    act = Activation({"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}, roots, [0.0, 5.0])
    act.write(root / "params.json")
    simulated_qrs(heart, act).to_csv(root / "qrs.csv")
    return root / "params.json", root / "qrs.csv"


@pytest.mark.slow  # a calibration, two monodomain runs, figures and the report: about 20 s of CPU
def test_twin_cli_prints_one_line_per_stage_and_no_warning(activation_files, tmp_path, capfd):
    from purkinfer.cli import main

    params, target = activation_files
    out = tmp_path / "twin"
    argv = ["twin", "synthetic:4", "--params", str(params), "--target-ecg", str(target), "--out", str(out)]
    argv += ["--cell-model", "ms", "--purkinje-model", "ms", "--dx", "2", "--dt", "0.1", "--endo-layer", "1"]
    argv += ["--conduction-system", "roots", "--max-runs", "2", "--qrs-tolerance", "0.5"]
    assert main([*argv, "--calibration-cache", str(tmp_path / "cache")]) == 0
    err = capfd.readouterr().err
    assert not WARNING.search(err), err
    lines = err.strip().splitlines()
    stages = [STAGE.fullmatch(line) for line in lines]
    assert all(stages), lines  # every line is a stage line
    assert {m["desc"] for m in stages} == {"twin synthetic:4"}
    search = json.loads((out / "summary.json").read_text())["configurations"]["roots"]["search"]
    assert len(search) == 2  # the tolerance is not met at once: two runs
    runs = [f"roots 1/1: monodomain run {i}, endocardial factor {r['factor']:.3g}" for i, r in enumerate(search, 1)]
    assert [m["name"] for m in stages] == ["grid and calibration", *runs, "outputs and figures", "report", "done"]
    # the second run has an estimate: a lower bound, since no configuration has finished
    assert [m["eta"] for m in stages] == [None, None, ">=", None, None, None]


def test_infer_cli_reports_iterations_with_eps_acceptance_and_eta(activation_files, tmp_path, tiny_recipe, capfd):
    from purkinfer.cli import main
    from purkinfer.infer import Posterior

    _, target = activation_files
    recipe = tmp_path / "tiny.toml"
    recipe.write_text(tiny_recipe(30))
    out = tmp_path / "infer"
    assert main(["infer", "synthetic:4", "--recipe", str(recipe), "--target-ecg", str(target), "--out", str(out)]) == 0
    err = capfd.readouterr().err
    assert not WARNING.search(err), err
    lines = err.strip().splitlines()
    assert lines[0] == f"purkinfer: starting a fresh run in {out}"
    assert [STAGE.fullmatch(line)["name"] for line in lines[1:3]] == ["initial population", "iterations"]
    history = Posterior.load(out).history
    expected = [
        rf"smc-abc: iteration {h['iteration']} eps={h['tolerance']:.4g} acc={h['acceptance']:.2f} "
        rf"uniq={h['unique_fraction']:.2f} sims={h['simulations']}/30 \(elapsed [0-9hms]+, ETA [0-9hms]+\)"
        for h in history
    ]
    assert len(lines[3:]) == len(expected) > 0
    for line, pattern in zip(lines[3:], expected):
        assert re.fullmatch(pattern, line), (line, pattern)


def test_cohort_lines_count_jobs_done_and_failed_with_an_eta(activation_files, tmp_path, tiny_recipe, capfd):
    distributed = pytest.importorskip("distributed", reason="cohort runs need distributed (pip install -e '.[dist]')")
    from purkinfer.pipeline import cohort

    _, target = activation_files
    (tmp_path / "tiny.toml").write_text(tiny_recipe(30))
    (tmp_path / "broken.csv").write_text("not,an\necg\n")
    path = tmp_path / "cohort.toml"
    path.write_text(
        f'subjects = [{{subject = "synthetic:4", name = "syn", target = "{target}"}}]\n'
        'recipe = "tiny.toml"\n'
        '[[jobs]]\nsubject = "syn"\nconduction = "pk200"\nseed = 1\nid = "good"\n'
        '[[jobs]]\nsubject = "syn"\nconduction = "pk200"\nseed = 1\nid = "broken"\ntarget = "broken.csv"\n'
    )
    jobs = cohort.load_cohort(path)
    with (
        distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        table = cohort.run(jobs, tmp_path / "runs", client=client, progress="log")
    assert sorted(table["status"]) == ["done", "failed"]
    lines = [line for line in capfd.readouterr().err.splitlines() if line.startswith("cohort: ")]
    pattern = r"cohort: job (\d)/2 done=(\d) failed=(\d) running=-?\d \(elapsed [0-9hms]+, ETA [0-9hms]+\)"
    counts = [tuple(int(g) for g in re.fullmatch(pattern, line).groups()) for line in lines]
    assert [c[0] for c in counts] == [1, 2] and counts[-1][1:] == (1, 1)
    assert all(c[0] == c[1] + c[2] for c in counts)  # each line: jobs so far = done + failed
