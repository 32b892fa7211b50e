"""Output folders and files of the jobs: checked once before any work, written atomically."""

from __future__ import annotations

import json
import math
import os
import socket
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

from ..errors import OutputError
from ..writes import discard, is_machine_fault, write_failure


def _check_writable(folder: Path, field: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".purkinfer-write-test-")
    except OSError as exc:
        raise OutputError(f"{folder}: field {field!r}: cannot write into this folder ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def output_folder(
    path, *, field: str = "--out", finished: str | None = None, overwrite: bool = False, resume: bool = False
) -> Path:
    """Create (if needed) and check the output folder ``path`` before any work.

    ``finished``: a file whose presence marks a finished result (e.g. ``summary.json``); such a
    folder is refused unless ``overwrite`` or ``resume`` is asked for.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{path}: field {field!r}: exists and is a file; expected a folder (give a new or existing folder)")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: field {field!r}: cannot create this folder ({exc.strerror or exc})") from None
    _check_writable(path, field)
    if finished and (path / finished).exists() and not (overwrite or resume):
        raise OutputError(
            f"{path}: field {field!r}: holds a finished result ({finished}); pass "
            "--overwrite to replace it, --resume to continue it, or choose "
            "another folder"
        )
    return path


def output_file(path, *, field: str = "OUT", suffixes: tuple[str, ...] = ()) -> Path:
    """Check that the file ``path`` can be written (its folder exists or can be made, it is not
    a folder, and its suffix is one of ``suffixes`` when given)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: field {field!r}: is a folder; expected a file name")
    if suffixes and path.suffix.lower() not in suffixes:
        raise OutputError(f"{path}: field {field!r}: expected a file ending in {' or '.join(suffixes)}")
    output_folder(path.parent if str(path.parent) else Path("."), field=field)
    return path


def _process_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: The process's umask, read once: the mode a result file gets is what ``open()`` would give it.
_UMASK = _process_umask()


@contextmanager
def atomic(path):
    """Yield a temporary path beside ``path``; rename it over ``path`` when the block ends
    without error (so a crash never leaves a half-written or mixed result).

    The temporary name is unique (it keeps ``path``'s suffix, which writers such as matplotlib
    read the format from), so two processes writing the same file never share one; the file gets
    the permissions a plain ``open()`` would give it (0o666 less the umask; a temporary file's own
    0o600 would hide results from the collaborators a run folder is shared with). A fault of the
    machine while the block writes or renames (a full disk, a read-only folder, a missing
    permission: :data:`~purkinfer.writes.MACHINE_FAULTS`) becomes an :class:`OutputError` naming
    ``path`` and the reason; the temporary file is removed and ``path`` keeps its previous content.
    """
    path = Path(path)
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
    except OSError as exc:
        if is_machine_fault(exc):
            raise write_failure(path, exc) from None
        raise
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except OSError as exc:
        if is_machine_fault(exc):
            raise write_failure(path, exc) from None
        raise
    finally:
        discard(tmp)


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def json_safe(x):
    """A JSON-ready copy of ``x``: numpy scalars and arrays become Python numbers and lists,
    non-finite floats become ``None`` (JSON has no NaN), other unknown objects their ``str``."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (str, bool, int)) or x is None:
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if hasattr(x, "tolist"):  # numpy and torch scalars and arrays
        return json_safe(x.tolist())
    return str(x)


def write_json(path, data, *, indent: int | None = 2) -> Path:
    """Write ``data`` as JSON to ``path`` atomically (through :func:`json_safe`), creating the
    folder if needed. Every result file of the jobs is written by this function."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text(path, json.dumps(json_safe(data), indent=indent) + "\n")


#: The lock file a running job holds in its output folder (see :func:`run_lock`).
LOCK_NAME = ".purkinfer.lock"
#: The folders (real paths) whose run lock this process holds.
_HELD: set[str] = set()


@contextmanager
def run_lock(folder, *, field: str = "--out"):
    """Hold ``folder``'s run lock inside the block, so that a second job started on the same
    output folder is refused instead of racing the first one's checkpoints and result files.

    The lock is an exclusive ``flock`` on ``folder/.purkinfer.lock``, which the kernel releases when
    its process ends in any way (also ``kill -9``), so a crashed run never leaves it stuck. The file
    records the holder's pid, host and command line for the message a refused job prints; it stays
    in the folder after the run (removing a locked file would let two processes lock two inodes).
    The lock is re-entrant within a process: a job that calls another on the same folder holds it once.

    Raises:
        OutputError: another process holds the lock (the message names its pid, host and command).
    """
    import fcntl

    folder = Path(folder)
    path = folder / LOCK_NAME
    key = os.path.realpath(folder)
    if key in _HELD:  # this process holds it already (a job inside a job on the same folder)
        yield path
        return
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputError(f"{path}: field {field!r}: cannot create the run lock ({exc.strerror or exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip() or "an unknown process"
        os.close(fd)
        raise OutputError(
            f"{folder}: field {field!r}: another purkinfer job is writing this folder ({holder}); wait for it to "
            "finish, stop it, or choose another folder"
        ) from None
    try:
        record = f"pid {os.getpid()} on {socket.gethostname()}: {' '.join(sys.argv)}"
        os.ftruncate(fd, 0)
        os.pwrite(fd, record.encode(), 0)
        _HELD.add(key)
        yield path
    finally:
        _HELD.discard(key)
        os.close(fd)  # closing the descriptor releases the flock
