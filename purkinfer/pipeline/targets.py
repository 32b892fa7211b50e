"""The target ECG an inference fits: one QRS complex from its first sample, at the simulation
rate. :func:`prepare_target` makes it so or refuses, and reports what it did."""

from __future__ import annotations

import numpy as np

from ..errors import ECGError, where
from ..signals import ECG

#: A trailing segment where every lead stays within this fraction of the signal's peak of its
#: final value is a flat tail (no activity), not QRS.
FLAT_TOLERANCE = 1e-3
#: A target longer than this is a beat or a record, not a QRS: its QRS is detected.
MAX_QRS_MS = 300.0
#: How a target's end is cropped (``[target] crop`` of a recipe): "qrs" cuts a flat tail, else
#: the segment after the detected J point (the Eikonal's pseudo-ECG holds no ST segment to fit);
#: "flat" cuts only a flat tail and keeps an ST segment.
CROP_MODES = ("qrs", "flat")


def flat_tail_start(data: np.ndarray, tolerance: float = FLAT_TOLERANCE) -> int:
    """Index of the first sample of the trailing flat segment of ``data`` (L, T) (T if none)."""
    peak = float(np.abs(data).max())
    if peak == 0:
        return 0
    active = (np.abs(data - data[:, -1:]) > tolerance * peak).any(axis=0)
    hits = np.flatnonzero(active)
    return int(hits[-1]) + 2 if hits.size else 0


def prepare_target(ecg: ECG, sampling_hz: float = 1000.0, crop: str = "flat") -> tuple[ECG, dict]:
    """Crop ``ecg`` (batch item 0) to its QRS and bring it to ``sampling_hz`` Hz.

    * a flat tail (e.g. the window ``purkinfer simulate`` writes after the QRS) is cut off;
    * with ``crop="qrs"``, a tail that is not flat (an ST segment: a virtual patient's ``ecg.csv``,
      a recording cut past its J point) is cut at the J point
      :func:`~purkinfer.signals.qrs.detect_qrs_end` finds, and the report says so
      (``qrs_end_detected_ms``, ``qrs_end_method``); a target without an ST segment of at least
      :data:`~purkinfer.signals.qrs.MIN_SEGMENT_MS` is kept whole. ``crop="flat"`` (the default of
      this function, so callers that do not ask keep their targets) keeps the ST segment; an
      inference takes ``crop`` from its recipe (``[target] crop``, default "qrs");
    * a target longer than :data:`MAX_QRS_MS` is searched for its QRS (the clinical detector);
      none found is an error;
    * another sampling rate is resampled with an anti-aliasing filter.
    Returns (target, report) with ``target_samples_given``, ``target_cropped_to_ms``,
    ``source_rate_hz``, ``resampled_from_hz`` (None if not resampled), ``qrs_duration_target_ms``,
    ``crop`` and, where the J point was searched, ``qrs_end_detected_ms`` (None: no ST segment) and
    ``qrs_end_method``.
    """
    from ..signals.qrs import detect_qrs_end, extract_qrs
    from ..signals.resample import resample_ecg

    data = np.asarray(ecg.data[:1].detach().cpu() if hasattr(ecg.data, "detach") else ecg.data[:1], dtype=np.float64)
    if not np.isfinite(data).all():
        raise ECGError(f"{where(ecg.source, 'data')}: the target ECG holds NaN or inf values")
    if crop not in CROP_MODES:
        raise ECGError(f"{where(ecg.source, 'crop')}: expected one of {list(CROP_MODES)}, got {crop!r}")
    report = {"target_samples_given": int(data.shape[2]), "source_rate_hz": float(ecg.sampling_hz), "crop": crop}
    out = ECG(data, ecg.leads, ecg.sampling_hz, ecg.source)
    if out.duration_ms > MAX_QRS_MS:
        try:
            out = extract_qrs(out)
        except ECGError:
            raise ECGError(
                f"{where(ecg.source, 'data')}: the target lasts {out.duration_ms:.0f} "
                f"ms, longer than one QRS ({MAX_QRS_MS:.0f} ms), and no QRS complex "
                "was found in it; crop it to its QRS (purkinfer prepare-ecg does)"
            ) from None
        report["qrs_detected"] = True
    end = flat_tail_start(np.asarray(out.data[0], dtype=np.float64))
    if end < 3:
        raise ECGError(f"{where(ecg.source, 'data')}: the target ECG is flat: no QRS to fit")
    if end == out.samples and crop == "qrs" and not report.get("qrs_detected"):
        found = detect_qrs_end(out)
        report["qrs_end_detected_ms"] = found["end_ms"] if found["st_found"] else None
        report["qrs_end_method"] = found["method"]
        if found["st_found"]:
            end = found["end_sample"]
    if end < out.samples:
        out = ECG(np.asarray(out.data)[:, :, :end], out.leads, out.sampling_hz, out.source)
    report["target_cropped_to_ms"] = float(out.duration_ms)
    report["resampled_from_hz"] = None
    if abs(out.sampling_hz - sampling_hz) > 1e-9 * sampling_hz:
        report["resampled_from_hz"] = float(out.sampling_hz)
        out = resample_ecg(out, sampling_hz)
    report["qrs_duration_target_ms"] = float(out.duration_ms)
    return out, report
