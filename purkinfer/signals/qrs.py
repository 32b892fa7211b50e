"""Clinical QRS onset/offset detection and QRS-window extraction (numpy/scipy only).

These live in the signals layer (:mod:`purkinfer.forward.qrs` re-exports them) so that raw-record
preparation (:mod:`purkinfer.signals.prepare`) needs nothing above it. Times in ms.
"""

from __future__ import annotations

import numpy as np

from ..errors import ECGError, where
from .ecg import ECG

__all__ = ["detect_qrs", "extract_qrs"]


# --------------------------------------------------------------------------- clinical detection
def _as_lt(ecg, sampling_hz, item):
    if isinstance(ecg, ECG):
        x, fs = ecg.data[item], ecg.sampling_hz
        x = x.detach().cpu().numpy() if hasattr(x, "detach") else x
    else:
        x, fs = np.asarray(ecg), sampling_hz
        if x.ndim == 3:
            x = x[item]
    if fs is None or not fs > 0:
        raise ECGError(f"{where(None, 'sampling_hz')}: needed for a raw array (got {fs})")
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] < 8:
        raise ECGError(f"{where(None, 'data')}: expected (leads, T) with T >= 8, got {x.shape}")
    if not np.isfinite(x).all():
        raise ECGError(f"{where(None, 'data')}: contains NaN or inf")
    return x, float(fs)


def detect_qrs(
    ecg,
    sampling_hz: float | None = None,
    *,
    item: int = 0,
    threshold: float = 0.05,
    band_hz: tuple[float, float] = (0.5, 40.0),
    smooth_ms: float = 4.0,
    min_rr_ms: float = 300.0,
) -> np.ndarray:
    """Global (all-lead) QRS onsets and offsets of a clinical recording.

    Method: zero-phase band-pass (2nd-order Butterworth, ``band_hz``) of every lead; spatial
    velocity ``SV(t) = sqrt(Σ_leads (dx/dt)²)`` smoothed over ``smooth_ms``; beats are SV peaks
    (≥ 30 % of the 99.5th percentile, ≥ ``min_rr_ms`` apart); onset/offset are where SV, walking
    out from the peak, falls below ``base + threshold · (peak - base)`` with ``base`` the 10th
    percentile of SV from 250 ms before to 350 ms after the peak. Beats that do not return below
    the threshold inside that window (e.g. cut by the recording's start) are dropped.

    Args:
        ecg: an :class:`ECG` (batch item ``item``) or an (L, T) array with ``sampling_hz``.
        sampling_hz: sampling rate of a raw array, Hz (an ECG brings its own).
        item: the batch item of an ECG (or of a (B, L, T) array).
        threshold: onset/offset level as a fraction of the SV peak above its base.
        band_hz: (low, high) band-pass corners, Hz (high capped at 0.45 × the sampling rate).
        smooth_ms: width of the moving average over SV, ms.
        min_rr_ms: shortest distance between two beats' SV peaks, ms.

    Returns:
        (n_beats, 2) float array of [onset, offset] in ms from the first sample.
    """
    from scipy.signal import butter, filtfilt, find_peaks

    x, fs = _as_lt(ecg, sampling_hz, item)
    lo, hi = band_hz
    hi = min(hi, 0.45 * fs)
    b, a = butter(2, [lo / (fs / 2), hi / (fs / 2)], btype="band")
    if x.shape[1] <= 3 * max(len(a), len(b)):
        raise ECGError(f"{where(None, 'data')}: {x.shape[1]} samples is too short to detect a QRS")
    y = filtfilt(b, a, x, axis=1)
    sv = np.sqrt((np.gradient(y, axis=1) ** 2).sum(axis=0)) * fs / 1000.0
    k = max(1, round(smooth_ms * fs / 1000.0))
    sv = np.convolve(sv, np.ones(k) / k, mode="same")
    if not sv.max() > 0:
        return np.zeros((0, 2))
    peaks, _ = find_peaks(sv, height=0.3 * np.percentile(sv, 99.5), distance=max(1, int(min_rr_ms * fs / 1000.0)))
    out = []
    for p in peaks:
        lo_i, hi_i = max(0, p - int(0.25 * fs)), min(len(sv), p + int(0.35 * fs))
        base = np.percentile(sv[lo_i:hi_i], 10)
        thr = base + threshold * (sv[p] - base)
        on = p
        while on > lo_i and sv[on - 1] > thr:
            on -= 1
        off = p
        while off < hi_i - 1 and sv[off + 1] > thr:
            off += 1
        truncated = (on == lo_i) or (off == hi_i - 1)  # never returned to baseline in the window
        if not truncated and (not out or on > out[-1][1]):
            out.append((on, off))
    return np.asarray(out, dtype=float).reshape(-1, 2) * (1000.0 / fs)


def extract_qrs(ecg: ECG, beat: int | None = None, *, item: int = 0, pad_ms: float = 0.0, **detect_options) -> ECG:
    """The QRS window [onset - pad, offset + pad] of one beat as a new :class:`ECG`.

    ``beat`` indexes the detected beats (default: the one nearest the middle of the recording).
    """
    marks = detect_qrs(ecg, item=item, **detect_options)
    if len(marks) == 0:
        raise ECGError(f"{where(ecg.source, 'data')}: no QRS complex detected")
    if beat is None:
        beat = int(np.argmin(np.abs(marks.mean(axis=1) - ecg.duration_ms / 2)))
    if not -len(marks) <= beat < len(marks):
        raise ECGError(f"{where(ecg.source, 'beat')}: {len(marks)} beats detected, got beat {beat}")
    on, off = marks[beat]
    dt = 1000.0 / ecg.sampling_hz
    i0 = max(0, int(np.floor((on - pad_ms) / dt)))
    i1 = min(ecg.samples, int(np.ceil((off + pad_ms) / dt)) + 1)
    return ECG(ecg.data[item : item + 1, :, i0:i1], ecg.leads, ecg.sampling_hz, ecg.source)
