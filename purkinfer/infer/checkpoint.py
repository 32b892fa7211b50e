"""Checkpoints: the complete sampler state plus every random-number state, written atomically.

A checkpoint is a ``torch.save`` payload of tensors and plain Python values (no pickled objects)
written to ``<path>.tmp`` and moved over ``<path>`` with
``os.replace`` (atomic on POSIX), so a run killed at any moment leaves either the previous or the
new checkpoint, never a torn file. Resuming restores the sampler's private ``torch.Generator``, so
the resumed run draws exactly the numbers the uninterrupted run would have. Checkpoints are read
with ``weights_only=True``: a file carrying a pickled object (which could run code when opened)
is refused.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError, InputFileError, where
from ..writes import load_torch, save_torch

FORMAT = "purkinfer-checkpoint-1"


def save_checkpoint(path: str | Path, payload: dict) -> None:
    """Write ``payload`` (a dict of tensors / plain Python) atomically to ``path``, forced to the
    device before the rename makes it visible.

    Raises:
        OutputError: the disk is full, the folder read-only or not writable; the temporary file is
            removed and the previous checkpoint in ``path`` stays complete.
    """
    save_torch(path, {"format": FORMAT, **payload}, fsync=True)


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{where(str(path), 'checkpoint')}: no checkpoint to resume from")
    payload = load_torch(path, FORMAT, InputFileError, "purkinfer inference checkpoint")
    return payload


def check_identity(payload: dict, identity: dict, path: str | Path) -> None:
    """Refuse to resume a checkpoint written by a different sampler, recipe, seed or layout."""
    saved = payload.get("identity", {})
    for key, value in identity.items():
        if saved.get(key) != value:
            raise ConfigError(
                f"{where(str(path), key)}: checkpoint has {saved.get(key)!r}, this "
                f"run has {value!r}; resume needs the same settings (or start anew)"
            )
