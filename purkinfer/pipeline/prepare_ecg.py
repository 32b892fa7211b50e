"""``purkinfer prepare-ecg RECORD --out qrs.csv``: raw clinical ECG record -> target QRS on disk.

The job around :func:`purkinfer.signals.prepare.prepare_ecg`: it writes the QRS (``ECG.to_csv``
layout: ``time_ms`` then one column per lead, at the simulation rate), a PNG of the median beat
with the detected window on every lead, and a JSON report next to the CSV, and returns a summary
dict (the report plus the paths).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..errors import InputFileError
from ..signals.prepare import prepare_ecg
from .outputs import write_json

__all__ = ["prepare_ecg_to_file"]


def prepare_ecg_to_file(
    record: str | Path,
    out: str | Path,
    leads: Sequence[str] | None = None,
    *,
    target_hz: float = 1000.0,
    figure: str | Path | None | bool = True,
    report: str | Path | None | bool = True,
    **options,
) -> dict:
    """Prepare the target QRS of a raw record and write it.

    Args:
        record: WFDB record (``.hea`` or record path) or CSV with a time column (see
            :func:`purkinfer.signals.readers.read_ecg_record`).
        out: the QRS CSV to write (its folder is created).
        leads: leads to keep, in order (default: every standard lead in the record).
        target_hz: rate of the written QRS, Hz (the simulation's).
        figure: PNG path, ``True`` for ``<out stem>_median_beat.png``, ``None``/``False`` for none.
        report: JSON path, ``True`` for ``<out stem>_report.json``, ``None``/``False`` for none.
        options: passed to :func:`~purkinfer.signals.prepare.prepare_ecg` (``baseline_hz``,
            ``pad_ms``, ``threshold``, ``min_correlation``, ``start_s``, ``duration_s`` ...).

    Returns:
        The report of ``prepare_ecg`` (``source_rate_hz``, ``beats_averaged``, ``qrs_onset_ms``,
        ``qrs_offset_ms``, ``resampled_from_hz``, ...) plus ``out``, ``figure`` and ``report``
        paths (str or None), JSON-ready.
    """
    out = Path(out)
    if out.suffix.lower() != ".csv":
        raise InputFileError(f"{out}: field 'out': expected a .csv path for the target QRS")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig_path = out.with_name(out.stem + "_median_beat.png") if figure is True else (Path(figure) if figure else None)
    rep_path = out.with_name(out.stem + "_report.json") if report is True else (Path(report) if report else None)
    qrs, summary = prepare_ecg(record, leads, target_hz, figure=fig_path, **options)
    qrs.to_csv(out)
    summary = {
        **summary,
        "out": str(out),
        "figure": str(fig_path) if fig_path else None,
        "report": str(rep_path) if rep_path else None,
    }
    if rep_path is not None:
        write_json(rep_path, summary)
    return summary
