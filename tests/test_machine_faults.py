"""Faults of the machine: a disk that fills during a run and a folder made read-only mid-run end
with one line naming the path (exit 2), the last complete checkpoint intact, and a resume after the
fault is cleared gives the uninterrupted result.

The disks are small tmpfs mounts (``mount -t tmpfs -o size=...``; skipped with the reason where
mounting is not permitted); read-only is ``mount -o remount,ro`` of such a mount, or, for a
subprocess that holds files open for writing (the run lock), a child run as ``nobody`` whose folder
loses its write permission (root ignores permissions)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import torch
from job_recipes import RESUMABLE_RECIPE

from purkinfer.errors import OutputError
from purkinfer.infer.checkpoint import load_checkpoint, save_checkpoint
from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, box, get_cell_model
from purkinfer.monodomain import timeloop as loop_module
from purkinfer.pipeline.outputs import write_json

HEART = "synthetic:4"


def _mount(folder: Path, size: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    cmd = ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)]
    res = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.strip() or 'mount failed'}): the full-disk tests need root")


def _umount(folder: Path) -> None:
    subprocess.run(["umount", "-l", str(folder)], check=False, capture_output=True)


def _remount(folder: Path, options: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{options}", str(folder)], check=True, capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs at ``tmp_path / "disk"``, unmounted after the test."""
    disk = tmp_path / "disk"
    _mount(disk, "1m")
    try:
        yield disk
    finally:
        _umount(disk)


def fill(disk: Path, leave: int = 0) -> Path:
    """Fill ``disk`` (write a filler file until ENOSPC, then give back ``leave`` bytes); returns the filler."""
    filler = disk / f"filler-{uuid.uuid4().hex}"
    with open(filler, "wb", buffering=0) as fh:
        try:
            while True:
                fh.write(b"\0" * 4096)
        except OSError:
            pass
    if leave:
        os.truncate(filler, max(0, filler.stat().st_size - leave))
    return filler


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def test_a_json_result_on_a_full_disk_is_one_error_and_the_old_file_stays(small_disk):
    path = small_disk / "summary.json"
    write_json(path, {"ok": 1})
    before = path.read_bytes()
    filler = fill(small_disk)
    with pytest.raises(OutputError) as exc:
        write_json(path, {"values": list(range(100_000))})
    assert str(exc.value).startswith(f"{path}: no space left on device (ENOSPC)")
    assert path.read_bytes() == before and leftovers(small_disk) == []
    filler.unlink()
    write_json(path, {"values": [1, 2]})  # space freed: the write goes through
    assert json.loads(path.read_text()) == {"values": [1, 2]}


def test_an_inference_checkpoint_on_a_full_disk_keeps_the_last_complete_one(small_disk):
    path = small_disk / "checkpoint.pt"
    save_checkpoint(path, {"state": {"iteration": 3, "theta": torch.arange(10.0)}})
    fill(small_disk)
    with pytest.raises(OutputError, match="no space left on device") as exc:
        save_checkpoint(path, {"state": {"iteration": 4, "theta": torch.zeros(200_000)}})
    assert str(path) in str(exc.value)
    assert leftovers(small_disk) == []
    kept = load_checkpoint(path)
    assert kept["state"]["iteration"] == 3 and torch.equal(kept["state"]["theta"], torch.arange(10.0))


def test_writes_into_a_read_only_folder_are_one_error(small_disk):
    path = small_disk / "summary.json"
    write_json(path, {"ok": 1})
    save_checkpoint(small_disk / "checkpoint.pt", {"state": {"iteration": 1}})
    _remount(small_disk, "ro")
    try:
        with pytest.raises(OutputError, match=r"read-only file system \(EROFS\)"):
            write_json(path, {"ok": 2})
        with pytest.raises(OutputError, match=r"checkpoint\.pt: read-only file system"):
            save_checkpoint(small_disk / "checkpoint.pt", {"state": {"iteration": 2}})
    finally:
        _remount(small_disk, "rw")
    assert json.loads(path.read_text()) == {"ok": 1}
    assert load_checkpoint(small_disk / "checkpoint.pt")["state"]["iteration"] == 1


def _solver():
    grid = VoxelGrid.box((4.0, 2.0, 1.0), 0.5)
    stim = box(grid, (0, 0, 0), (1.0, 1.0, 1.0), start=0.5, duration=1.0, amplitude=50.0)
    return MonodomainSolver(grid, get_cell_model("ms"), Conductivity(0.3, 0.15, 0.15), [stim], dt=0.1)


@pytest.mark.parametrize("fault", ["full", pytest.param("read-only", marks=pytest.mark.slow)])
def test_a_monodomain_checkpoint_fault_stops_the_run_and_the_resume_is_bit_identical(small_disk, monkeypatch, fault):
    kw = {"vm_every": 0.5}
    whole = _solver().run(8.0, **kw)
    ckpt = small_disk / "run.ckpt"
    save = loop_module._save_checkpoint
    saves = []

    def save_then_fault(path, data):
        save(path, data)
        saves.append(data["k"])
        if len(saves) == 30:  # the disk fills, or the folder turns read-only, after the 30th checkpoint
            if fault == "full":
                fill(small_disk)
            else:
                _remount(small_disk, "ro")

    monkeypatch.setattr(loop_module, "_save_checkpoint", save_then_fault)
    try:
        with pytest.raises(OutputError) as exc:
            _solver().run(8.0, checkpoint=ckpt, checkpoint_every_s=0.0, **kw)
    finally:
        if fault == "read-only":
            _remount(small_disk, "rw")
    reason = "no space left on device" if fault == "full" else "read-only file system"
    assert str(exc.value).startswith(f"{ckpt}: {reason}")
    assert leftovers(small_disk) == []
    assert torch.load(ckpt, weights_only=False)["k"] == saves[-1]  # the last complete checkpoint
    for p in small_disk.glob("filler-*"):
        p.unlink()
    monkeypatch.setattr(loop_module, "_save_checkpoint", save)
    resumed = _solver().run(8.0, checkpoint=ckpt, checkpoint_every_s=3600.0, **kw)
    assert not ckpt.exists()
    assert resumed.steps == whole.steps
    assert torch.equal(torch.as_tensor(resumed.activation_times), torch.as_tensor(whole.activation_times))
    assert torch.equal(resumed.state, whole.state) and (resumed.vm == whole.vm).all()


# ---------------------------------------------------------------- the command line, end to end


@pytest.fixture(scope="module")
def inference(tmp_path_factory):
    """A target simulated from known parameters, a small recipe and the uninterrupted run of it."""
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.subjects import load_subject

    root = tmp_path_factory.mktemp("faults")
    heart = load_subject(HEART).heart
    lv, rv = np.flatnonzero(heart.lv_endocardium), np.flatnonzero(heart.rv_endocardium)
    act = Activation(
        {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05},
        [int(lv[len(lv) // 3]), int(rv[len(rv) // 2])],
        [0.0, 4.0],
    )
    simulated_qrs(heart, act).to_csv(root / "target.csv")
    (root / "recipe.toml").write_text(RESUMABLE_RECIPE.format(budget=900))
    args = ["infer", HEART, "--recipe", str(root / "recipe.toml"), "--target-ecg", str(root / "target.csv"), "--progress", "off"]
    cmd = [sys.executable, "-m", "purkinfer.cli", *args, "--out", str(root / "whole")]
    res = subprocess.run(cmd, check=False, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return root, args


def _wait_for_iteration(proc, ckpt: Path, iteration: int = 1) -> bool:
    """Wait until ``ckpt`` holds ``iteration`` (True) or the process ended (False)."""
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        with contextlib.suppress(Exception):  # caught mid-rename, or not yet readable: look again
            if ckpt.is_file() and load_checkpoint(ckpt)["state"]["iteration"] >= iteration:
                return True
        time.sleep(0.02)
    return proc.poll() is None


def _one_line(err: str, prefix: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("purkinfer ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(prefix), (prefix, lines[0])
    return lines[0]


@pytest.mark.slow
def test_infer_on_a_disk_that_fills_mid_run_stops_with_one_line_and_resumes_to_the_same_result(inference, tmp_path):
    root, args = inference
    disk = tmp_path / "disk"
    _mount(disk, "8m")
    try:
        out = disk / "run"
        cmd = [sys.executable, "-m", "purkinfer.cli", *args, "--out", str(out)]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if not _wait_for_iteration(proc, out / "checkpoint.pt"):
            proc.wait()
            pytest.skip("the inference finished before the disk could be filled")
        filler = fill(disk)
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 2, err
        line = _one_line(err, f"purkinfer infer: error: {out}/")
        assert "no space left on device (ENOSPC)" in line
        assert leftovers(out) == []
        iteration = load_checkpoint(out / "checkpoint.pt")["state"]["iteration"]  # the last complete one
        assert iteration >= 1
        filler.unlink()
        res = subprocess.run([*cmd, "--resume"], check=False, capture_output=True, text=True)
        assert res.returncode == 0 and "resuming" in res.stderr, res.stderr
        assert (out / "posterior.csv").read_bytes() == (root / "whole" / "posterior.csv").read_bytes()
    finally:
        _umount(disk)


def _as_nobody() -> list[str]:
    setpriv = shutil.which("setpriv")
    if os.geteuid() != 0 or setpriv is None:
        pytest.skip("a read-only folder needs a child run as another user (root ignores permissions; no setpriv here)")
    prefix = [setpriv, "--reuid", "nobody", "--regid", "nogroup", "--clear-groups", "--"]
    repo = Path(__file__).resolve().parents[1]
    probe = subprocess.run(
        [*prefix, sys.executable, "-m", "purkinfer.cli", "--version"],
        check=False,
        capture_output=True,
        text=True,
        cwd="/",
        env={**os.environ, "PYTHONPATH": str(repo)},
    )
    if probe.returncode != 0:
        reason = (probe.stderr.strip().splitlines() or ["failed"])[-1]
        pytest.skip(f"a read-only folder needs a child run as nobody, which cannot run purkinfer here ({reason})")
    return prefix


@pytest.mark.slow
def test_infer_in_a_folder_made_read_only_mid_run_stops_with_one_line_and_resumes(inference, tmp_path):
    """The child runs as ``nobody`` (root writes anywhere): its folder loses write permission once
    it has checkpointed an iteration."""
    root, args = inference
    prefix = _as_nobody()
    base = tmp_path / "ro"
    base.mkdir()
    home = base / "home"
    home.mkdir()
    out = base / "run"
    out.mkdir()
    for p in (tmp_path, base, home, out):
        os.chmod(p, 0o777 if p in (home, out) else 0o755)
    shutil.chown(out, "nobody", "nogroup")
    shutil.chown(home, "nobody", "nogroup")
    for p in (root, root / "target.csv", root / "recipe.toml"):
        os.chmod(p, 0o755 if p.is_dir() else 0o644)
    repo = Path(__file__).resolve().parents[1]
    env = {**os.environ, "HOME": str(home), "NUMBA_CACHE_DIR": str(home / "numba"), "PYTHONPATH": str(repo)}
    cmd = [*prefix, sys.executable, "-m", "purkinfer.cli", *args, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=str(home))
    if not _wait_for_iteration(proc, out / "checkpoint.pt"):
        _, err = proc.communicate()
        assert proc.returncode == 0, err
        pytest.skip("the inference finished before its folder could be made read-only")
    os.chmod(out, 0o555)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2, err
    line = _one_line(err, f"purkinfer infer: error: {out}/")
    assert "permission denied (EACCES)" in line
    assert leftovers(out) == []
    assert load_checkpoint(out / "checkpoint.pt")["state"]["iteration"] >= 1
    os.chmod(out, 0o777)
    res = subprocess.run([*cmd, "--resume"], check=False, capture_output=True, text=True, env=env, cwd=str(home))
    assert res.returncode == 0 and "resuming" in res.stderr, res.stderr
    assert (out / "posterior.csv").read_bytes() == (root / "whole" / "posterior.csv").read_bytes()
