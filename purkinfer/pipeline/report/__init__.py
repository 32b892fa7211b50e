"""The run report: ``report.html`` in a run folder, one self-contained page that opens offline in
any browser (plotly.js embedded): an interactive 3D heart with a field selector (activation maps,
posterior LAT mean and std, root-node probability, twin LATs and their difference from the
Eikonal's, Purkinje networks with PMJs), the 12-lead ECG overlay, the run's figures, its
settings and summary numbers and the command that produced it; for a cohort its sortable table
linking to each job's report.

:func:`write_report` (re)builds it from a folder's files; the jobs call :func:`report_after_job`
once their results are written, so a report failure costs a warning line, never a result."""

from __future__ import annotations

import contextvars
import sys
from pathlib import Path

from ...errors import PurkinferError
from .folder import KINDS, Content, folder_kind
from .surface import MAX_TRIANGLES, DisplaySurface, display_surface

__all__ = [
    "KINDS",
    "MAX_TRIANGLES",
    "DisplaySurface",
    "display_surface",
    "folder_kind",
    "read_report_content",
    "record_command",
    "report_after_job",
    "write_report",
]

#: The command line of this process's purkinfer command (set by the CLI), stored in run folders.
_COMMAND: contextvars.ContextVar[list | None] = contextvars.ContextVar("purkinfer_command", default=None)

#: The file in a run folder that holds the command which produced it.
COMMAND_FILE = "command.json"


def record_command(argv) -> None:
    """Remember ``argv`` (``["purkinfer", sub-command, ...]``) as the command of the jobs this
    process runs: :func:`report_after_job` stores it in each run folder as ``command.json``."""
    _COMMAND.set([str(a) for a in argv])


def _command(folder: Path) -> list | None:
    from .folder import read_json

    path = folder / COMMAND_FILE
    if not path.is_file():
        return None
    argv = read_json(path).get("argv")
    return [str(a) for a in argv] if isinstance(argv, list) else None


def read_report_content(folder, *, subject=None, problem=None, max_triangles: int | None = None) -> Content:
    """What the report of ``folder`` shows (a :class:`~.folder.Content`); see :func:`write_report`."""
    from . import kinds

    folder = Path(folder)
    kind = folder_kind(folder)
    content = Content(folder, kind, command=_command(folder))
    if kind == "inference":
        kinds.inference(content, subject, problem)
    else:
        getattr(kinds, kind)(content)
    if max_triangles is not None and content.surface is not None and len(content.surface.triangles) > max_triangles:
        raise PurkinferError(f"{folder}: display surface of {len(content.surface.triangles)} triangles over {max_triangles}")
    return content


def write_report(folder, *, subject=None, problem=None) -> Path:
    """Build ``folder/report.html`` from the run folder's files and return its path.

    Args:
        folder: a run folder of ``purkinfer infer`` / ``demo``, ``predict``, ``twin``, ``cohort``
            or a virtual patient (the kind is recognised from its files, see
            :func:`~.folder.folder_kind`).
        subject: for an inference folder, the heart it ran on (a Heart, Subject or subject spec);
            None: the synthetic heart of a demo, else the subject ``summary.json`` names.
        problem: the inference's :class:`~purkinfer.pipeline.heart_problem.HeartProblem` when the
            job itself writes the report (its simulator draws the best particle's ECG).
    """
    from ..outputs import write_text
    from .page import render

    folder = Path(folder)
    content = read_report_content(folder, subject=subject, problem=problem)
    return write_text(folder / "report.html", render(content))


def report_after_job(folder, **kwargs) -> Path | None:
    """What the jobs call once their results are written: store the recorded command (if any)
    in ``command.json``, then :func:`write_report`. A failure prints one warning line on stderr
    and returns None: the run's results are already on disk and stay valid."""
    from ..outputs import write_json

    folder = Path(folder)
    try:
        argv = _COMMAND.get()
        if argv is not None:
            write_json(folder / COMMAND_FILE, {"argv": argv})
        return write_report(folder, **kwargs)
    except (PurkinferError, OSError, ValueError, KeyError, IndexError, TypeError, RuntimeError) as exc:
        print(f"purkinfer: warning: {folder}/report.html not written ({type(exc).__name__}: {exc})", file=sys.stderr)
        return None
