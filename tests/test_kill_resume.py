"""Killed twins resume byte-identically: ``purkinfer twin`` killed with SIGKILL at a random moment
inside a monodomain run, or stopped by SIGTERM (exit 143, one line naming the step and the
checkpoint), then ``--resume``, writes every file the uninterrupted run writes, byte for byte
(wall times and the calibration cache's hit flag aside); the same for an inference and a cohort
stopped by SIGTERM.

The heart is the synthetic biventricle at 4 mm on a 2 mm grid with Mitchell–Schaeffer cells, dt
0.1 ms and one monodomain run (the roots), its calibration cached by the uninterrupted run."""

from __future__ import annotations

import json
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from job_recipes import RESUMABLE_RECIPE

HEART = "synthetic:4"
#: summary and result keys that differ between two runs of the same twin: wall times and whether
#: the calibration came from the cache.
VOLATILE = {"wall_time_s", "cached"}

#: Files that record how the run was started, not what it computed: the command line (a resume has
#: another ``--out`` and ``--resume``) and the report page that shows it with the wall times.
RUN_RECORDS = {"command.json", "report.html", ".purkinfer.lock"}


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "purkinfer.cli", *args], check=False, capture_output=True, text=True, **kw)


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in VOLATILE}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def assert_same_outputs(a: Path, b: Path) -> None:
    """Every file under ``a`` and ``b`` (the :data:`RUN_RECORDS` aside) is the same: JSON files less
    their :data:`VOLATILE` keys, every other file byte for byte."""
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file() and p.name not in RUN_RECORDS)
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file() and p.name not in RUN_RECORDS)
    assert files_a == files_b
    assert any(f.suffix == ".npz" for f in files_a) and any(f.name == "ecg.csv" for f in files_a)
    for rel in files_a:
        if rel.suffix == ".json":
            assert _strip(json.loads((a / rel).read_text())) == _strip(json.loads((b / rel).read_text())), rel
        else:
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def _stop_by_sigterm(proc) -> str:
    """Send SIGTERM to the running command ``proc``; it must exit 143 with exactly one
    ``purkinfer ...`` line on stderr and no traceback. Returns that line."""
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 143, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("purkinfer ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def twin_case(tmp_path_factory):
    """(the twin's command line less ``--out``, the uninterrupted run's folder)."""
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.subjects import load_subject

    root = tmp_path_factory.mktemp("kill")
    heart = load_subject(HEART).heart
    lv, rv = np.flatnonzero(heart.lv_endocardium), np.flatnonzero(heart.rv_endocardium)
    act = Activation(
        {"fibre": 0.65, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0},
        [int(lv[0]), int(lv[len(lv) // 2]), int(rv[0])],
        [0.0, 2.0, 5.0],
    )
    act.write(root / "params.json")
    simulated_qrs(heart, act).to_csv(root / "qrs.csv")
    args = [
        "twin",
        HEART,
        "--params",
        str(root / "params.json"),
        "--target-ecg",
        str(root / "qrs.csv"),
        "--cell-model",
        "ms",
        "--purkinje-model",
        "ms",
        "--dx",
        "2",
        "--dt",
        "0.1",
        "--endo-layer",
        "1",
        "--conduction-system",
        "roots",
        "--max-runs",
        "1",
        "--no-ventricle-balance",
        "--no-transmural-calibration",
        "--calibration-cache",
        str(root / "cache"),
        "--checkpoint-every",
        "0.2",
    ]
    res = _cli(*args, "--out", str(root / "whole"))
    assert res.returncode == 0, res.stderr
    return args, root / "whole"


def _start_and_wait_for_checkpoint(args, out: Path):
    """Start ``purkinfer twin`` into ``out``; return (process, checkpoint) once a monodomain run has
    written its first checkpoint (the process is None if it ended first)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "purkinfer.cli", *args, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        found = sorted(out.glob("*/search/*.ckpt"))
        if found:
            return proc, found[0]
        time.sleep(0.02)
    proc.communicate()
    return None, None


def test_a_twin_killed_with_sigkill_mid_run_resumes_byte_identically(twin_case, tmp_path):
    args, whole = twin_case
    out = tmp_path / "killed"
    proc, ckpt = _start_and_wait_for_checkpoint(args, out)
    if proc is None:
        pytest.skip("the twin finished before a monodomain checkpoint appeared")
    time.sleep(random.uniform(0.0, 1.0))  # a random moment inside the run
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists(), "the run finished before it was killed"
    assert ckpt.is_file()  # (a .tmp beside it may hold the write the kill cut short: the resume replaces it)
    res = _cli(*args, "--out", str(out), "--resume")
    assert res.returncode == 0, res.stderr
    assert not ckpt.exists()
    assert_same_outputs(whole, out)


@pytest.mark.slow
def test_a_twin_stopped_by_sigterm_writes_its_checkpoint_and_resumes_byte_identically(twin_case, tmp_path):
    import torch

    args, whole = twin_case
    out = tmp_path / "terminated"
    proc, ckpt = _start_and_wait_for_checkpoint(args, out)
    if proc is None:
        pytest.skip("the twin finished before a monodomain checkpoint appeared")
    time.sleep(random.uniform(0.0, 1.0))
    line = _stop_by_sigterm(proc)
    m = re.fullmatch(
        r"purkinfer twin: stopped by SIGTERM at MonodomainSolver\.run step (\d+) of (\d+) \(t = [0-9.]+ ms\); "
        rf"the checkpoint in {re.escape(str(ckpt))} is complete: rerun with --resume to continue",
        line,
    )
    assert m, line
    assert torch.load(ckpt, weights_only=True)["k"] + 1 == int(m.group(1))  # written at the step it names
    res = _cli(*args, "--out", str(out), "--resume")
    assert res.returncode == 0, res.stderr
    assert_same_outputs(whole, out)


@pytest.mark.slow
def test_a_twin_on_a_disk_that_fills_mid_run_stops_with_one_line_and_resumes(twin_case, tmp_path):
    from test_machine_faults import _mount, _umount, fill

    args, whole = twin_case
    disk = tmp_path / "disk"
    _mount(disk, "64m")
    try:
        out = disk / "run"
        proc, ckpt = _start_and_wait_for_checkpoint(args, out)
        if proc is None:
            pytest.skip("the twin finished before a monodomain checkpoint appeared")
        filler = fill(disk)
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 2, err
        lines = [ln for ln in err.strip().splitlines() if ln.startswith("purkinfer ")]
        assert len(lines) == 1 and "Traceback" not in err, err
        assert lines[0].startswith(f"purkinfer twin: error: {out}/") and "no space left on device (ENOSPC)" in lines[0], lines
        assert ckpt.is_file() and not list(out.rglob("*.tmp*"))
        filler.unlink()
        res = _cli(*args, "--out", str(out), "--resume")
        assert res.returncode == 0, res.stderr
        assert_same_outputs(whole, out)
    finally:
        _umount(disk)


# ---------------------------------------------------------------- inference and cohort


@pytest.mark.slow
def test_an_inference_stopped_by_sigterm_says_where_and_resumes_to_the_same_posterior(tmp_path):
    from test_machine_faults import _wait_for_iteration

    from purkinfer.infer.checkpoint import load_checkpoint
    from purkinfer.subjects import load_subject

    heart = load_subject(HEART).heart
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.simulate import simulated_qrs

    lv, rv = np.flatnonzero(heart.lv_endocardium), np.flatnonzero(heart.rv_endocardium)
    act = Activation(
        {"fibre": 0.6, "sheet": 0.4, "normal": 0.4, "endo_dense": 1.5, "endo_sparse": 1.0}, [int(lv[5]), int(rv[5])], [0, 3.0]
    )
    simulated_qrs(heart, act).to_csv(tmp_path / "target.csv")
    (tmp_path / "recipe.toml").write_text(RESUMABLE_RECIPE.format(budget=900))
    args = [
        "infer",
        HEART,
        "--recipe",
        str(tmp_path / "recipe.toml"),
        "--target-ecg",
        str(tmp_path / "target.csv"),
        "--progress",
        "off",
    ]
    res = _cli(*args, "--out", str(tmp_path / "whole"))
    assert res.returncode == 0, res.stderr
    out = tmp_path / "terminated"
    proc = subprocess.Popen(
        [sys.executable, "-m", "purkinfer.cli", *args, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    if not _wait_for_iteration(proc, out / "checkpoint.pt"):
        proc.communicate()
        pytest.skip("the inference finished before it could be stopped")
    line = _stop_by_sigterm(proc)
    m = re.fullmatch(
        rf"purkinfer infer: stopped by SIGTERM at inference after iteration (\d+); the checkpoint in "
        rf"{re.escape(str(out / 'checkpoint.pt'))} is complete: rerun with --resume to continue",
        line,
    )
    assert m, line
    assert load_checkpoint(out / "checkpoint.pt")["state"]["iteration"] >= int(m.group(1))
    res = _cli(*args, "--out", str(out), "--resume")
    assert res.returncode == 0 and "resuming" in res.stderr, res.stderr
    assert (out / "posterior.csv").read_bytes() == (tmp_path / "whole" / "posterior.csv").read_bytes()


# ---------------------------------------------------------------- in-process: the flag, the options


def test_sigterm_handling_is_opt_in_and_restored():
    from purkinfer import interrupt

    before = signal.getsignal(signal.SIGTERM)
    assert not interrupt.pending()
    with interrupt.sigterm_handling():
        assert signal.getsignal(signal.SIGTERM) is not before
        with pytest.raises(interrupt.Terminated) as exc, interrupt.context("setup", "/tmp/nowhere"):
            signal.raise_signal(signal.SIGTERM)  # outside a time loop: at once
        assert exc.value.where == "setup" and str(exc.value.checkpoint) == "/tmp/nowhere"
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_sigterm_inside_a_monodomain_run_checkpoints_at_the_step_and_resumes_bit_identically(tmp_path, monkeypatch):
    import torch
    from test_machine_faults import _solver

    from purkinfer import interrupt
    from purkinfer.monodomain import timeloop as loop_module

    kw = {"vm_every": 0.5}
    whole = _solver().run(8.0, **kw)
    ckpt = tmp_path / "run.ckpt"
    save, saves = loop_module._save_checkpoint, []

    def save_then_signal(path, data):
        save(path, data)
        saves.append(data["k"])
        if len(saves) == 1:
            signal.raise_signal(signal.SIGTERM)  # arrives mid-run: deferred to the next step boundary

    monkeypatch.setattr(loop_module, "_save_checkpoint", save_then_signal)
    with interrupt.sigterm_handling(), pytest.raises(interrupt.Terminated) as exc:
        _solver().run(8.0, checkpoint=ckpt, checkpoint_every_s=0.0, **kw)
    assert saves == [0, 1]  # the stop wrote one more checkpoint, at the step after the signal
    assert exc.value.where == "MonodomainSolver.run step 2 of 80 (t = 0.2 ms)" and exc.value.checkpoint == ckpt
    monkeypatch.setattr(loop_module, "_save_checkpoint", save)
    resumed = _solver().run(8.0, checkpoint=ckpt, **kw)
    assert torch.equal(resumed.state, whole.state) and (resumed.vm == whole.vm).all()


@pytest.mark.parametrize("bad", [0, -1.0, float("inf"), float("nan")])
def test_the_checkpoint_interval_is_checked(bad, tmp_path, capsys):
    from purkinfer.cli import main
    from purkinfer.errors import ConfigError
    from purkinfer.pipeline.twin import TwinOptions

    with pytest.raises(ConfigError, match="checkpoint_every_s"):
        TwinOptions(checkpoint_every_s=bad)
    params = tmp_path / "params.json"
    params.write_text(
        json.dumps(
            {
                "speeds": {"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0},
                "roots": [{"node": 1, "time": 0.0}],
            }
        )
    )
    code = main(["twin", HEART, "--params", str(params), "--checkpoint-every", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("purkinfer twin: error: ") and "checkpoint_every_s" in err
