"""Clinical QRS onset/offset detection and QRS-window extraction (numpy/scipy only).

These live in the signals layer (:mod:`purkinfer.forward.qrs` re-exports them) so that raw-record
preparation (:mod:`purkinfer.signals.prepare`) needs nothing above it. Times in ms.
"""

from __future__ import annotations

import numpy as np

from ..errors import ECGError, where
from .ecg import ECG

__all__ = ["detect_qrs", "detect_qrs_end", "extract_qrs", "spatial_velocity"]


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


def spatial_velocity(x: np.ndarray, sampling_hz: float, smooth_ms: float = 4.0) -> np.ndarray:
    """Spatial velocity ``SV(t) = sqrt(Σ_leads (dx/dt)²)`` of ``x`` (L, T), in units of x per ms,
    smoothed by a centred moving average ``smooth_ms`` wide; shape (T,)."""
    sv = np.sqrt((np.gradient(x, axis=1) ** 2).sum(axis=0)) * sampling_hz / 1000.0
    k = max(1, round(smooth_ms * sampling_hz / 1000.0))
    return np.convolve(sv, np.ones(k) / k, mode="same")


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
    sv = spatial_velocity(filtfilt(b, a, x, axis=1), fs, smooth_ms)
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


# --------------------------------------------------------------------------- one complex's J point
#: ms: the shortest segment after the J point (or before the onset) that counts as one; a shorter
#: remainder cannot be told from the complex's own end.
MIN_SEGMENT_MS = 10.0
#: An ST segment is slow: a record whose last 2 × MIN_SEGMENT_MS move faster than this fraction of
#: the complex's peak spatial velocity ends inside its complex (a QRS cut at its J point).
MAX_ST_VELOCITY = 0.1


def _exact_trend_start(y: np.ndarray, p: int, n: int, floor: float) -> int | None:
    """Noise-free segments: where a straight line per lead through the last ``n`` samples of ``y``
    (L, T) explains them within ``floor``, the start of the trailing run (after ``p``) that the line
    explains within ``floor``; None where the last ``n`` samples are not such a line (noise)."""
    T = y.shape[1]
    t = np.arange(T, dtype=np.float64)
    coef = np.polynomial.polynomial.polyfit(t[T - n :] - T, y[:, T - n :].T, 1)  # (2, L)
    dev = np.abs(y[:, p:] - np.polynomial.polynomial.polyval(t[p:] - T, coef)).max(axis=0)
    if dev[-n:].max() > floor:
        return None
    hits = np.flatnonzero(dev > floor)
    return p + int(hits[-1]) + 1 if hits.size else p


def detect_qrs_end(
    ecg,
    sampling_hz: float | None = None,
    *,
    item: int = 0,
    threshold: float = 0.05,
    k: float = 3.0,
    lowpass_hz: float | None = 40.0,
    smooth_ms: float = 4.0,
    exact_tolerance: float = 1e-3,
) -> dict:
    """QRS onset and end (J point) of a record that holds ONE complex, in ms from its first sample.

    The segments around a complex (PR before, ST after) are slow; the complex is where the
    signal's spatial velocity (:func:`spatial_velocity` of the record low-passed at
    ``lowpass_hz``, zero-phase 2nd-order Butterworth) stands above theirs. The J point is one past
    the last sample after the SV peak where SV exceeds ``base + max(threshold · (peak - base),
    k · spread)`` (the complex does not resume after its end), ``base`` and ``spread`` being the
    median and the scaled MAD of SV over the record's last 2 × :data:`MIN_SEGMENT_MS` (the ST
    segment's own slope and noise: a ramp ST has a constant SV, which the threshold stands on).
    The onset is the same search on the time-reversed record.

    A noise-free segment (a model's output: the Eikonal's pseudo-ECG, flat once every node is
    activated, or any straight-line tail) is located exactly instead: where a line per lead through
    the last 2 × :data:`MIN_SEGMENT_MS` fits them within ``exact_tolerance × peak`` (the record's largest
    absolute value), the segment starts one sample after the last sample that departs from the
    line by more than that, as :func:`purkinfer.pipeline.targets.flat_tail_start` cuts a flat tail
    (``method`` "exact" instead of "spatial-velocity"). A tail whose median SV exceeds
    :data:`MAX_ST_VELOCITY` × the SV peak is the complex's own end, not an ST segment.

    A segment shorter than :data:`MIN_SEGMENT_MS` is no segment: the record ends at its J point
    (``end_ms`` = its duration, ``st_found`` False), or starts at its onset (``onset_ms`` 0).

    Args:
        ecg: an :class:`ECG` (batch item ``item``) or an (L, T) array with ``sampling_hz``.
        sampling_hz: sampling rate of a raw array, Hz (an ECG brings its own).
        item: the batch item of an ECG (or of a (B, L, T) array).
        threshold: the SV level of the J point, as a fraction of the SV peak above the ST's SV
            (the clinical detector's :func:`detect_qrs` default).
        k: the noise margin, in units of the ST's SV spread.
        lowpass_hz: low-pass corner before the SV, Hz (None: none; capped below 0.45 × the rate).
        smooth_ms: moving-average width of the SV, ms.
        exact_tolerance: the noise-free segments' tolerance, as a fraction of the record's peak.

    Returns:
        ``onset_ms``, ``end_ms``, ``onset_sample``, ``end_sample`` (one past the last QRS sample:
        ``x[:, onset_sample:end_sample]`` holds the complex), ``onset_found``, ``st_found`` and
        ``method`` / ``onset_method`` ("exact", "spatial-velocity" or None where no segment).
    """
    x, fs = _as_lt(ecg, sampling_hz, item)
    if not (0 < threshold < 1 and k >= 0 and exact_tolerance >= 0):
        raise ECGError(
            f"{where(None, 'threshold')}: expected 0 < threshold < 1, k >= 0, exact_tolerance >= 0, "
            f"got {threshold!r}, {k!r}, {exact_tolerance!r}"
        )
    T = x.shape[1]
    peak = float(np.abs(x).max())
    if not peak > 0:
        raise ECGError(f"{where(None, 'data')}: the record is flat: no QRS complex")
    n_seg = max(3, int(np.ceil(MIN_SEGMENT_MS * fs / 1000.0)))
    y_all = x
    if lowpass_hz is not None and lowpass_hz < 0.45 * fs:
        from scipy.signal import butter, filtfilt

        b, a = butter(2, lowpass_hz / (fs / 2))
        y_all = filtfilt(b, a, x, axis=1, padtype="even", padlen=min(T - 1, 3 * max(len(a), len(b))))

    def one_side(raw, y):
        """(index where the trailing segment starts, method): (T, None) where none is."""
        sv = spatial_velocity(y, fs, smooth_ms)
        p = int(np.argmax(sv))
        if T - p <= 2 * n_seg:
            return T, None
        j = _exact_trend_start(raw, p, 2 * n_seg, exact_tolerance * peak)
        method = "exact"
        if j is None:
            tail = sv[T - 2 * n_seg :]
            base = float(np.median(tail))
            if base > MAX_ST_VELOCITY * sv[p]:  # the record ends inside the complex: no ST segment
                return T, None
            spread = 1.4826 * float(np.median(np.abs(tail - base)))
            above = np.flatnonzero(sv[p:] > base + max(threshold * (sv[p] - base), k * spread))
            j, method = p + int(above[-1]) + 1, "spatial-velocity"
        return (j, method) if T - j >= n_seg else (T, None)

    end, method = one_side(x, y_all)
    back, onset_method = one_side(x[:, ::-1], y_all[:, ::-1])
    start = T - back
    if start >= end:  # the two searches disagree: no leading segment before this end
        start, onset_method = 0, None
    dt = 1000.0 / fs
    return {
        "onset_ms": start * dt,
        "end_ms": end * dt,
        "onset_sample": int(start),
        "end_sample": int(end),
        "onset_found": bool(start > 0),
        "st_found": bool(end < T),
        "method": method,
        "onset_method": onset_method,
    }
