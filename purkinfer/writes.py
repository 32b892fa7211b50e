"""Writes that fail cleanly: a full disk, a read-only folder or a missing permission becomes one
:class:`~purkinfer.errors.OutputError` naming the file and the reason, the partial temporary file
is removed, and the file being replaced keeps its previous, complete content.

The job layer's :func:`purkinfer.pipeline.outputs.atomic` and the checkpoint writers of the
inference (:mod:`purkinfer.infer.checkpoint`) and of the monodomain time loop
(:mod:`purkinfer.monodomain.timeloop`) all go through this module, and both checkpoints are read
back by :func:`load_torch`, which refuses a file carrying pickled objects.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from .errors import OutputError, PurkinferError, where

__all__ = ["MACHINE_FAULTS", "discard", "is_machine_fault", "save_torch", "write_failure"]

#: errno -> reason: the faults of the machine a write meets (not mistakes of the code writing).
MACHINE_FAULTS = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EFBIG: "file too large for the file system",
    errno.EIO: "input/output error of the device",
}


def is_machine_fault(exc: BaseException) -> bool:
    """True when ``exc`` is an :class:`OSError` of :data:`MACHINE_FAULTS`."""
    return isinstance(exc, OSError) and exc.errno in MACHINE_FAULTS


def write_failure(path, exc: OSError) -> OutputError:
    """The :class:`OutputError` for a failed write of ``path``: the path, the reason and what to do
    (the previous version of the file, if any, is intact)."""
    reason = MACHINE_FAULTS.get(exc.errno, exc.strerror or str(exc))
    code = errno.errorcode.get(exc.errno, "")
    return OutputError(
        f"{path}: {reason}{f' ({code})' if code else ''}: cannot write this file; its previous "
        "version, if any, is intact: free space or make the folder writable, then rerun (with --resume to continue)"
    )


def discard(tmp) -> None:
    """Remove the temporary file ``tmp`` if it exists (a failure to remove it is ignored: the
    original error is the one to report)."""
    try:
        Path(tmp).unlink(missing_ok=True)
    except OSError:
        pass


class _Recording:
    """A file wrapper that keeps the :class:`OSError` of a failed write (``torch.save`` turns it
    into a ``RuntimeError`` without the errno)."""

    def __init__(self, fh):
        self.fh, self.error = fh, None

    def write(self, data):
        try:
            return self.fh.write(data)
        except OSError as exc:
            self.error = exc
            raise

    def flush(self):
        return self.fh.flush()


def save_torch(path, data, *, fsync: bool = False) -> None:
    """``torch.save`` ``data`` to ``path`` atomically: into ``<path>.tmp``, flushed (and with
    ``fsync`` forced to the device), then renamed over ``path``.

    Raises:
        OutputError: a fault of :data:`MACHINE_FAULTS` (full disk, read-only folder, ...); the
            temporary file is removed and ``path`` keeps its previous content.
    """
    import torch

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    rec = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            rec = _Recording(fh)
            try:
                torch.save(data, rec)
            except RuntimeError:
                if rec.error is None:
                    raise
                raise rec.error from None
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        discard(tmp)
        first = rec.error if rec is not None and rec.error is not None else exc  # closing after a failed write fails too
        if is_machine_fault(first):
            raise write_failure(path, first) from None
        raise
    except BaseException:
        discard(tmp)
        raise


def load_torch(path, fmt: str, error: type[PurkinferError], what: str) -> dict:
    """Read a :func:`save_torch` payload of tensors and plain data written with ``{"format": fmt}``.

    It is read with ``weights_only=True``: a file that carries any pickled object (which could run
    code when loaded, e.g. one received in a shared run folder) is refused. Every failure is one
    ``error`` naming ``path``: refused, unreadable, or not a ``what`` (its ``format`` is not ``fmt``).
    """
    import pickle

    import torch

    def first_line(exc: BaseException) -> str:
        text = str(exc).strip()
        return text.splitlines()[0] if text else type(exc).__name__

    try:
        data = torch.load(path, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise error(
            f"{where(str(path), 'checkpoint')}: refused: it holds objects other than tensors and plain data, "
            f"which could run code when loaded ({first_line(exc)}); delete it to start afresh"
        ) from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same error to the user
        reason = first_line(exc)
        raise error(f"{where(str(path), 'checkpoint')}: cannot read the {what} ({reason}); delete it to start afresh") from None
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise error(f"{where(str(path), 'format')}: not a {what} (expected {fmt!r}); delete it to start afresh")
    return data
