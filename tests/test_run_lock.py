"""A run folder has one writer: a second job started on a folder that another process is writing
is refused with a message naming that process, and a holder that dies (even by ``kill -9``) leaves
no stuck lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from purkinfer.errors import OutputError
from purkinfer.pipeline.outputs import LOCK_NAME, run_lock

HOLD = textwrap.dedent(
    """
    import sys, time
    from purkinfer.pipeline.outputs import run_lock
    with run_lock(sys.argv[1]):
        print("held", flush=True)
        time.sleep(120)
    """
)


@pytest.fixture
def holder(tmp_path):
    """A separate process that holds ``tmp_path / "run"``'s lock until it is killed."""
    folder = tmp_path / "run"
    folder.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    yield folder, proc
    proc.kill()
    proc.wait()


def test_a_second_writer_is_refused_naming_the_holder(holder):
    folder, proc = holder
    with pytest.raises(OutputError) as err, run_lock(folder):
        pass
    message = str(err.value)
    assert f"pid {proc.pid}" in message and "another purkinfer job is writing this folder" in message
    assert str(folder) in message and "'--out'" in message


def test_a_killed_holder_leaves_no_stuck_lock(holder):
    folder, proc = holder
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (folder / LOCK_NAME).is_file()  # the file stays; the kernel released its lock
    with run_lock(folder) as path:
        assert f"pid {os.getpid()} " in path.read_text()
    with run_lock(folder):  # released again at the end of the block
        pass


def test_infer_on_a_folder_being_written_is_refused(holder, tiny_recipe, synthetic_truth, capsys):
    """`purkinfer infer` started on a folder another process writes: exit 2, one error line
    naming the other process, and nothing written into the folder."""
    from purkinfer.cli import main
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.subjects import load_subject

    folder, proc = holder
    target = folder.parent / "qrs.csv"
    simulated_qrs(load_subject("synthetic:4").heart, synthetic_truth).to_csv(target)
    recipe = folder.parent / "tiny.toml"
    recipe.write_text(tiny_recipe())
    argv = ["infer", "synthetic:4", "--recipe", str(recipe), "--target-ecg", str(target), "--out", str(folder)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("purkinfer infer: error: ") and f"pid {proc.pid}" in err[0]
    assert sorted(p.name for p in folder.iterdir()) == [LOCK_NAME]


def test_the_lock_is_reentrant_within_a_process_only(tmp_path):
    with run_lock(tmp_path):
        with run_lock(tmp_path):  # a job inside a job on the same folder
            pass
        probe = subprocess.run(
            [
                sys.executable,
                "-c",
                "import sys; from purkinfer.pipeline.outputs import run_lock\nwith run_lock(sys.argv[1]): pass",
                str(tmp_path),
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        assert probe.returncode != 0 and "another purkinfer job is writing this folder" in probe.stderr
