"""ECG readers: headerless lead rows, CSV tables with a time column, WFDB records.

Every reader returns an :class:`~purkinfer.signals.ecg.ECG` (one batch item, leads in the standard
names, amplitudes in the file's unit: mV for WFDB after the header's gain) and raises
:class:`~purkinfer.errors.InputFileError` / :class:`~purkinfer.errors.ECGError` naming the file and
the field on bad input.

* :func:`read_ecg_rows` — headerless CSV, one row per lead, one column per sample, rate given.
* :func:`read_ecg_table` — CSV with a header: a time column (ms, or s with ``time_unit="s"``) and
  one column per lead; the rate comes from the time column, any rate.
* :func:`read_wfdb` — a WFDB record (``.hea`` + signal files) through the ``wfdb`` package; a
  header whose signal-file name does not match the record's files (LUDB as redistributed names
  ``1.dat`` in ``ludb-ecg.hea``) is read from a temporary copy with the names fixed, and the
  reader says so in the returned ECG's ``source``.
* :func:`read_ecg_record` — dispatch on the path: ``.hea`` (or a record name next to one) ->
  WFDB; ``.csv`` -> table (``time_ms``/``t_ms``/``time`` column). XML exports (HL7 aECG, GE MUSE,
  Philips) are refused with a clear error: no maintained Python reader is installed.
"""

from __future__ import annotations

import csv
import shutil
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..config import is_file
from ..errors import ECGError, InputFileError, where
from .ecg import ECG, canonical_lead

__all__ = ["read_ecg_record", "read_ecg_rows", "read_ecg_table", "read_wfdb"]

#: Time-column names :func:`read_ecg_record` recognises in a CSV header, with their unit.
TIME_COLUMNS = {"time_ms": "ms", "t_ms": "ms", "time": "ms", "t": "ms", "time_s": "s", "t_s": "s"}
#: Lead names WFDB records use that are not the standard spelling.
_WFDB_ALIASES = {"mlii": "II", "mli": "I", "mliii": "III", "d1": "I", "d2": "II", "d3": "III"}


def _require_file(path: Path, field: str) -> Path:
    path = Path(path)
    if not is_file(path):
        raise InputFileError(f"{where(str(path), field)}: file not found")
    return path


def _text_lines(path: Path, field: str) -> list[str]:
    """The lines of a UTF-8 text file (a BOM is dropped); :class:`InputFileError` naming ``path`` and
    ``field`` for a file in another encoding, binary or unreadable."""
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{where(str(path), field)}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise InputFileError(f"{where(str(path), field)}: cannot read ({exc.strerror or exc})") from None
    if "\x00" in text:
        raise InputFileError(f"{where(str(path), field)}: not a text file (it holds NUL bytes)")
    return text.splitlines()


def read_ecg_rows(path: Path, leads: Sequence[str], sampling_hz: float) -> ECG:
    """Headerless CSV with one row per lead (in the order ``leads``) and one column per sample.

    Returns an :class:`ECG` of shape (1, L, T) at ``sampling_hz`` (Hz).
    """
    path = _require_file(path, "ecg")
    try:
        with warnings.catch_warnings():  # an empty file: the error below says so, not a warning
            warnings.simplefilter("ignore", UserWarning)
            data = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except (ValueError, OSError) as exc:
        raise InputFileError(f"{path}: field 'ecg': not a table of numbers ({exc})") from None
    if data.size == 0:
        raise ECGError(f"{path}: field 'ecg': empty file; expected one row of samples per lead")
    if data.shape[0] != len(leads):
        raise ECGError(
            f"{path}: field 'leads': the file has {data.shape[0]} lead rows but {len(leads)} leads were declared ({list(leads)})"
        )
    return ECG(data, tuple(leads), float(sampling_hz), str(path))


def read_ecg_table(
    path: Path,
    time_column: str,
    leads: Sequence[str] | None = None,
    rename: Mapping[str, str] | None = None,
    time_unit: str = "ms",
) -> ECG:
    """CSV with a header (``time_column`` then one column per lead) -> :class:`ECG` (1, L, T).

    ``rename`` maps header names to standard lead names (e.g. ``{"E1": "I"}``); ``leads``, if
    given, selects and orders the leads and every one of them must be in the file. The sampling
    rate is taken from the (uniform) time column, in ``time_unit`` (``"ms"`` or ``"s"``); columns
    that are neither the time nor a lead are an error unless ``leads`` leaves them out.
    """
    path = _require_file(path, "ecg")
    if time_unit not in ("ms", "s"):
        raise ECGError(f"{path}: field 'time_unit': expected 'ms' or 's', got {time_unit!r}")
    rows = [row for row in csv.reader(_text_lines(path, "ecg")) if row]
    if not rows:
        raise ECGError(f"{path}: field 'ecg': empty file")
    header = [name.strip() for name in rows[0]]
    if time_column not in header:
        raise ECGError(f"{path}: field '{time_column}': time column not in header {header}")
    rename = dict(rename or {})
    names = [rename.get(name, name) for name in header]
    try:
        values = np.array([[float(v) for v in row] for row in rows[1:]], dtype=np.float64)
    except ValueError as exc:
        raise ECGError(f"{path}: field 'ecg': non-numeric value ({exc})") from None
    if values.ndim != 2 or values.shape[1] != len(header) or len(values) < 2:
        raise ECGError(f"{path}: field 'ecg': expected at least 2 rows of {len(header)} numbers")
    t = values[:, header.index(time_column)] * (1000.0 if time_unit == "s" else 1.0)
    dt = np.diff(t)
    if dt[0] <= 0 or not np.allclose(dt, dt[0], rtol=1e-4):
        raise ECGError(f"{path}: field '{time_column}': expected uniform increasing times ({time_unit})")
    wanted_raw = None if leads is None else [canonical_lead(name, str(path)) for name in leads]
    lead_cols = {}
    for k, name in enumerate(names):
        if header[k] == time_column:
            continue
        try:
            lead_cols[canonical_lead(name, str(path))] = k
        except ECGError:
            if wanted_raw is None:
                raise
    wanted = list(lead_cols) if wanted_raw is None else wanted_raw
    missing = [name for name in wanted if name not in lead_cols]
    if missing:
        raise ECGError(f"{path}: field 'leads': missing {missing}; the file has {list(lead_cols)}")
    data = values[:, [lead_cols[name] for name in wanted]].T.copy()
    return ECG(data, tuple(wanted), 1000.0 / float(np.mean(dt)), str(path))


def _wfdb_lead(name: str, path: Path) -> str | None:
    """Standard lead name of a WFDB signal name, or None for non-ECG / non-standard signals."""
    key = str(name).strip().lower()
    if key in _WFDB_ALIASES:
        return _WFDB_ALIASES[key]
    try:
        return canonical_lead(key, str(path))
    except ECGError:
        return None


def read_wfdb(record: str | Path, leads: Sequence[str] | None = None) -> ECG:
    """A WFDB record -> :class:`ECG` (1, L, T) in mV (physical units after the header's gains).

    Args:
        record: the ``.hea`` file or the record path without extension.
        leads: standard leads to keep, in this order (default: every signal with a standard
            12-lead name; others such as Frank leads vx/vy/vz are dropped).

    Uses ``wfdb.rdrecord``. If the header names signal files that do not exist next to it but the
    record's own ``<record>.dat`` does (LUDB record 1 as redistributed), the header and that file
    are copied to a temporary folder under the names the header expects.
    """
    try:
        import wfdb
    except ImportError:
        raise InputFileError(f"{record}: field 'ecg': reading WFDB needs the 'wfdb' package (pip install wfdb)") from None
    path = Path(record)
    if path.suffix.lower() in (".hea", ".dat"):
        path = path.with_suffix("")
    header = path.with_suffix(".hea")
    _require_file(header, "ecg")
    note = ""
    try:
        head = wfdb.rdheader(str(path))
    except Exception as exc:  # noqa: BLE001 -- wfdb raises many types on bad headers
        raise InputFileError(f"{header}: field 'header': not a WFDB header ({type(exc).__name__}: {exc})") from None
    files = sorted(set(head.file_name or []))
    absent = [name for name in files if not (path.parent / name).is_file()]
    try:
        if absent:
            own = path.with_suffix(".dat")
            if len(files) != 1 or not own.is_file():
                raise InputFileError(f"{header}: field 'file_name': signal file(s) {absent} not found next to the header")
            with tempfile.TemporaryDirectory() as tmp:
                shutil.copy(header, Path(tmp) / header.name)
                shutil.copy(own, Path(tmp) / files[0])
                rec = wfdb.rdrecord(str(Path(tmp) / path.name))
            note = f" (header names {files[0]}; read from {own.name})"
        else:
            rec = wfdb.rdrecord(str(path))
    except InputFileError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise InputFileError(f"{header}: field 'ecg': wfdb cannot read the record ({type(exc).__name__}: {exc})") from None
    signal = rec.p_signal
    if signal is None:
        raise ECGError(f"{header}: field 'p_signal': the record has no physical signals")
    units = [str(u).lower() for u in (rec.units or [])]
    scale = np.array(
        [1000.0 if u in ("v", "volt") else 0.001 if u in ("uv", "µv") else 1.0 for u in units] or [1.0] * signal.shape[1]
    )
    available = {}
    for k, name in enumerate(rec.sig_name):
        lead = _wfdb_lead(name, header)
        if lead is not None and lead not in available:
            available[lead] = k
    wanted = list(available) if leads is None else [canonical_lead(n, str(header)) for n in leads]
    missing = [name for name in wanted if name not in available]
    if missing or not wanted:
        raise ECGError(f"{header}: field 'leads': missing {missing or 'all leads'}; the record has {list(rec.sig_name)}")
    cols = [available[name] for name in wanted]
    data = (signal[:, cols] * scale[cols]).T
    if not np.isfinite(data).all():
        bad = int(np.argwhere(~np.isfinite(data))[0][1])
        raise ECGError(f"{header}: field 'p_signal': NaN samples (first at sample {bad}); the record has gaps")
    return ECG(np.ascontiguousarray(data), tuple(wanted), float(rec.fs), str(header) + note)


def read_ecg_record(path: str | Path, leads: Sequence[str] | None = None) -> ECG:
    """Any supported raw ECG file -> :class:`ECG` (see the module docstring for the formats)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".hea", ".dat") or (suffix == "" and path.with_suffix(".hea").is_file()):
        return read_wfdb(path, leads)
    if suffix == ".csv":
        _require_file(path, "ecg")
        header = [name.strip() for name in next(csv.reader(_text_lines(path, "header")), [])]
        time = [name for name in header if name.lower() in TIME_COLUMNS]
        if not time:
            raise ECGError(
                f"{path}: field 'header': no time column; expected one of "
                f"{sorted(TIME_COLUMNS)} (times in ms, or s for *_s) before the lead columns"
            )
        return read_ecg_table(path, time[0], leads, time_unit=TIME_COLUMNS[time[0].lower()])
    if suffix == ".xml":
        raise ECGError(
            f"{path}: field 'ecg': XML ECG exports (HL7 aECG, GE MUSE, Philips) are not "
            "supported: no maintained Python reader is available; export WFDB or CSV"
        )
    raise ECGError(
        f"{path}: field 'ecg': unknown ECG file type {suffix!r}; expected a WFDB record (.hea) or a CSV with a time column"
    )
