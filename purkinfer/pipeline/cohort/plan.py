"""What a (re-)run of a cohort does with each job: skip it (finished, same identity and stop
rule), run it (new, checkpointed, or finished under another stop rule: resumed and extended), or
refuse the folder (it holds a finished result of another job)."""

from __future__ import annotations

import json
from pathlib import Path

from ...errors import OutputError

__all__ = ["plan_job", "read_json"]


def read_json(path: Path):
    """The JSON in ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def plan_job(job, out: Path):
    """("skip", row) for a finished :class:`~.schema.Job` of the same identity and stop rule,
    ("run", None) otherwise (a changed stop rule resumes and extends it); a finished result of a
    *different* job in its folder ``out/<job.id>`` is an error (nothing is overwritten)."""
    folder = out / job.id
    meta = read_json(folder / "job.json")
    finished = (folder / "summary.json").is_file()
    if meta is None:
        if finished:
            raise OutputError(
                f"{folder}: field 'job.json': the folder holds a finished result "
                "but no job.json saying which job it is; remove it or choose "
                "another output folder"
            )
        return "run", None
    identity = job.identity()
    if meta.get("identity") != identity:
        if finished:
            saved = meta.get("identity") or {}
            diff = next((k for k in identity if saved.get(k) != identity[k]), "identity")
            raise OutputError(
                f"{folder / 'job.json'}: field {diff!r}: the folder holds a "
                f"finished job with {diff} {saved.get(diff)!r}, not "
                f"{identity[diff]!r}; remove the folder or choose another output "
                "folder"
            )
        return "run", None
    row = read_json(folder / "row.json")
    if finished and row is not None and meta.get("status") == "done" and meta.get("stop") == job.stop():
        row = dict(row, status="done", reused=True)
        return "skip", row
    return "run", None
