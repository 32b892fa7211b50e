"""Raw clinical ECG record -> target QRS: the steps, each explicit and reported.

:func:`prepare_ecg` runs, on a record read by :func:`purkinfer.signals.readers.read_ecg_record`
(WFDB or CSV at any rate) or on an :class:`ECG` in memory:

1. **baseline wander**: zero-phase 2nd-order Butterworth high-pass at ``baseline_hz`` (0.5 Hz),
   applied forwards and backwards (no phase shift, so QRS timing is untouched);
2. **resampling** to ``target_hz`` with :func:`purkinfer.signals.resample.resample_ecg`
   (polyphase, anti-aliasing FIR) — before any timing, so every later step runs at the
   simulation rate whatever the source rate;
3. **R peaks** (:func:`detect_r_peaks`): the combined lead energy ``Σ_leads (band-passed lead)²``
   (5–25 Hz), smoothed over 50 ms, peaks at least ``min_rr_ms`` apart and above a third of the
   energy's 99th percentile, refined to the energy maximum within ±40 ms;
4. **median beat**: windows from ``pre_ms`` before to ``post_ms`` after each R peak (shortened to
   fit the median RR interval), each beat shifted by up to ±20 ms to its best correlation with
   the first median; beats correlating below ``min_correlation`` with the median (ectopics,
   artefacts) are dropped, and the sample-wise median of the rest is the beat;
5. **QRS onset/offset** of the median beat with :func:`purkinfer.signals.qrs.detect_qrs` (the
   spatial-velocity detector the rest of purkinfer uses);
6. the QRS window ``[onset - pad_ms, offset + pad_ms]`` with each lead's value at the onset
   subtracted (isoelectric level 0), as an :class:`ECG` at ``target_hz``.

Units: amplitudes as read (mV for WFDB), times ms, rates Hz.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import ECGError, where
from .ecg import ECG
from .qrs import detect_qrs
from .readers import read_ecg_record
from .resample import resample_ecg

__all__ = ["detect_r_peaks", "median_beat", "plot_median_beat", "prepare_ecg", "remove_baseline"]


def remove_baseline(ecg: ECG, cutoff_hz: float = 0.5) -> ECG:
    """``ecg`` with baseline wander removed: zero-phase Butterworth high-pass (order 2 per pass)
    at ``cutoff_hz`` along time. Same shape (B, L, T) and rate."""
    from scipy.signal import butter, sosfiltfilt

    fs = float(ecg.sampling_hz)
    if not 0 < cutoff_hz < 0.5 * fs:
        raise ECGError(f"{where(ecg.source, 'baseline_hz')}: expected 0 < cutoff < {0.5 * fs} Hz, got {cutoff_hz}")
    data = np.asarray(ecg.data, dtype=np.float64)
    sos = butter(2, cutoff_hz / (0.5 * fs), btype="highpass", output="sos")
    if data.shape[-1] <= 3 * (2 * len(sos) + 1):
        raise ECGError(f"{where(ecg.source, 'data')}: {data.shape[-1]} samples is too short to filter")
    return ECG(sosfiltfilt(sos, data, axis=-1), ecg.leads, fs, ecg.source)


def detect_r_peaks(
    ecg: ECG, *, item: int = 0, min_rr_ms: float = 300.0, band_hz: tuple[float, float] = (5.0, 25.0)
) -> np.ndarray:
    """(n,) int sample indices of the R peaks (QRS energy maxima) of batch item ``item``.

    The combined lead energy ``E(t) = Σ_l y_l(t)²`` of the zero-phase band-passed leads
    (``band_hz``, 2nd-order Butterworth) is smoothed over 50 ms; peaks are at least
    ``min_rr_ms`` apart and higher than a third of E's 99th percentile, then moved to the maximum
    of the unsmoothed E within ±40 ms. Peaks closer than 80 ms to either end are dropped (their
    QRS would be cut).
    """
    from scipy.signal import butter, find_peaks, sosfiltfilt

    fs = float(ecg.sampling_hz)
    x = np.asarray(ecg.data[item], dtype=np.float64)
    hi = min(band_hz[1], 0.45 * fs)
    sos = butter(2, [band_hz[0] / (0.5 * fs), hi / (0.5 * fs)], btype="band", output="sos")
    if x.shape[1] <= 3 * (2 * len(sos) + 1) or x.shape[1] < fs * 0.5:
        raise ECGError(f"{where(ecg.source, 'data')}: {x.shape[1]} samples is too short for beats")
    energy = (sosfiltfilt(sos, x, axis=1) ** 2).sum(axis=0)
    k = max(1, round(0.05 * fs))
    smooth = np.convolve(energy, np.ones(k) / k, mode="same")
    if not smooth.max() > 0:
        return np.zeros(0, dtype=np.int64)
    peaks, _ = find_peaks(
        smooth,
        height=np.percentile(smooth, 99) / 3.0,
        distance=max(1, int(min_rr_ms * fs / 1000.0)),
    )
    w = max(1, round(0.04 * fs))
    refined = np.array(
        [max(0, p - w) + int(np.argmax(energy[max(0, p - w) : p + w + 1])) for p in peaks],
        dtype=np.int64,
    )
    edge = round(0.08 * fs)
    return np.unique(refined[(refined >= edge) & (refined < x.shape[1] - edge)])


def median_beat(
    ecg: ECG,
    peaks: np.ndarray,
    *,
    item: int = 0,
    pre_ms: float = 300.0,
    post_ms: float = 450.0,
    min_correlation: float = 0.9,
    max_shift_ms: float = 20.0,
) -> tuple[np.ndarray, int, dict]:
    """The median beat around R peaks ``peaks`` (sample indices) of batch item ``item``.

    Returns ``(beat (L, W), fiducial index in beat, info)``. ``info``: ``beats_found``,
    ``beats_averaged``, ``beats_rejected``, ``window_ms`` [pre, post], ``rr_ms`` (median RR),
    ``shifts_ms`` (alignment shift of each kept beat) and ``correlations``.
    """
    fs = float(ecg.sampling_hz)
    x = np.asarray(ecg.data[item], dtype=np.float64)
    peaks = np.asarray(peaks, dtype=np.int64)
    if len(peaks) == 0:
        raise ECGError(f"{where(ecg.source, 'data')}: no beats (R peaks) found")
    rr = float(np.median(np.diff(peaks))) * 1000.0 / fs if len(peaks) > 1 else np.inf
    pre = min(pre_ms, 0.4 * rr)
    post = min(post_ms, 0.6 * rr)
    a, b = round(pre * fs / 1000.0), round(post * fs / 1000.0)
    s = round(max_shift_ms * fs / 1000.0)
    keep = peaks[(peaks - a - s >= 0) & (peaks + b + s < x.shape[1])]
    if len(keep) == 0 and len(peaks) == 1:  # a single-beat record: the window that fits it
        a = min(a, int(peaks[0]) - s)
        b = min(b, x.shape[1] - 1 - int(peaks[0]) - s)
        pre, post = a * 1000.0 / fs, b * 1000.0 / fs
        keep = peaks if a >= round(0.08 * fs) and b >= round(0.15 * fs) else keep
    if len(keep) == 0:
        raise ECGError(f"{where(ecg.source, 'data')}: no complete beat of {pre:.0f} + {post:.0f} ms around an R peak")
    stack = np.stack([x[:, p - a : p + b] for p in keep])  # (n, L, W)
    template = np.median(stack, axis=0)
    shifts = np.zeros(len(keep), dtype=np.int64)
    for _ in range(2):  # align each beat to the median, then recompute the median
        for i, p in enumerate(keep):
            best, best_c = 0, -np.inf
            for d in range(-s, s + 1):
                seg = x[:, p + d - a : p + d + b]
                c = float(np.sum(seg * template))
                if c > best_c:
                    best, best_c = d, c
            shifts[i] = best
        stack = np.stack([x[:, p + d - a : p + d + b] for p, d in zip(keep, shifts)])
        template = np.median(stack, axis=0)
    flat_t = (template - template.mean(axis=1, keepdims=True)).ravel()
    corr = np.array([np.corrcoef((beat - beat.mean(axis=1, keepdims=True)).ravel(), flat_t)[0, 1] for beat in stack])
    good = corr >= min_correlation
    if not good.any():
        raise ECGError(
            f"{where(ecg.source, 'data')}: no beat correlates >= {min_correlation} with "
            f"the median beat (best {corr.max():.2f}); the record is too noisy or irregular"
        )
    beat = np.median(stack[good], axis=0)
    info = {
        "beats_found": len(peaks),
        "beats_averaged": int(good.sum()),
        "beats_rejected": int((~good).sum()),
        "beats_cut": len(peaks) - len(keep),
        "window_ms": [round(pre, 3), round(post, 3)],
        "rr_ms": round(rr, 3) if np.isfinite(rr) else None,
        "shifts_ms": (shifts[good] * 1000.0 / fs).round(3).tolist(),
        "correlations": corr.round(4).tolist(),
    }
    return beat, a, info


def prepare_ecg(
    record_path: str | Path | ECG,
    leads: Sequence[str] | None = None,
    target_hz: float = 1000.0,
    *,
    baseline_hz: float = 0.5,
    pad_ms: float = 0.0,
    min_rr_ms: float = 300.0,
    min_correlation: float = 0.9,
    threshold: float = 0.03,
    pre_ms: float = 300.0,
    post_ms: float = 450.0,
    start_s: float | None = None,
    duration_s: float | None = None,
    figure: str | Path | None = None,
) -> tuple[ECG, dict]:
    """Raw record -> (target QRS :class:`ECG` at ``target_hz``, report dict); steps in the module
    docstring.

    Args:
        record_path: a WFDB record (``.hea`` or record path), a CSV with a time column, or an ECG.
        leads: leads to keep, in order (default every standard lead in the record).
        target_hz: rate of the returned QRS (the simulation's), Hz.
        baseline_hz: high-pass cutoff removing baseline wander, Hz.
        pad_ms: margin added on both sides of the detected QRS window, ms.
        threshold: onset/offset level of :func:`~purkinfer.signals.qrs.detect_qrs` as a fraction
            of the spatial-velocity peak; 0.03 on the (less noisy) median beat, where the single-
            beat default 0.05 marks onsets late.
        min_rr_ms: shortest RR interval between detected beats, ms (:func:`detect_r_peaks`; also
            the beat spacing of the QRS detection on the median beat).
        min_correlation: beats correlating less with the median beat are left out of it
            (:func:`median_beat`).
        pre_ms: window of each beat before its R peak, ms (at most 0.4 × the median RR).
        post_ms: window of each beat after its R peak, ms (at most 0.6 × the median RR).
        start_s: start of the stretch of the record to use, s (default: its start).
        duration_s: length of that stretch, s (default: to the record's end).
        figure: if given, a PNG of the median beat with the detected window on every lead.

    Returns:
        ``(qrs, report)``; ``qrs`` has shape (1, L, T). Report keys: ``source``,
        ``source_rate_hz``, ``resampled_from_hz`` (None if the rate already matched),
        ``target_hz``, ``leads``, ``duration_s``, ``beats_found``, ``beats_averaged``,
        ``beats_rejected``, ``beats_cut``, ``rr_ms``, ``qrs_onset_ms``/``qrs_offset_ms`` (from the
        median beat's R peak, negative before it), ``qrs_duration_ms``, ``window_ms``,
        ``baseline_hz``, ``samples``, ``figure``.
    """
    ecg = record_path if isinstance(record_path, ECG) else read_ecg_record(record_path, leads)
    if leads is not None:
        ecg = ecg.select(leads)
    if hasattr(ecg.data, "detach"):
        ecg = ECG(ecg.data.detach().cpu().numpy(), ecg.leads, ecg.sampling_hz, ecg.source)
    ecg = ECG(np.asarray(ecg.data[:1], dtype=np.float64), ecg.leads, ecg.sampling_hz, ecg.source)
    source_hz = float(ecg.sampling_hz)
    if start_s is not None or duration_s is not None:
        i0 = round((start_s or 0.0) * source_hz)
        i1 = ecg.samples if duration_s is None else i0 + round(duration_s * source_hz)
        if not 0 <= i0 < i1 <= ecg.samples:
            raise ECGError(
                f"{where(ecg.source, 'duration_s')}: [{start_s}, {duration_s}] s is not "
                f"inside the record's {ecg.duration_ms / 1000:.3f} s"
            )
        ecg = ECG(ecg.data[:, :, i0:i1], ecg.leads, source_hz, ecg.source)
    clean = resample_ecg(remove_baseline(ecg, baseline_hz), target_hz)
    fs = float(clean.sampling_hz)
    peaks = detect_r_peaks(clean, min_rr_ms=min_rr_ms)
    beat, fiducial, info = median_beat(clean, peaks, pre_ms=pre_ms, post_ms=post_ms, min_correlation=min_correlation)
    marks = detect_qrs(beat, fs, min_rr_ms=min_rr_ms, threshold=threshold)
    if len(marks) == 0:
        raise ECGError(
            f"{where(ecg.source, 'data')}: no QRS onset/offset found on the median beat of {info['beats_averaged']} beats"
        )
    t_fid = fiducial * 1000.0 / fs
    k = int(np.argmin(np.abs(marks.mean(axis=1) - t_fid)))
    onset, offset = marks[k]
    dt = 1000.0 / fs
    i0 = max(0, round((onset - pad_ms) / dt))
    i1 = min(beat.shape[1], round((offset + pad_ms) / dt) + 1)
    qrs = beat[:, i0:i1] - beat[:, i0 : i0 + 1]
    out = ECG(qrs, clean.leads, fs, ecg.source)
    report = {
        "source": ecg.source,
        "source_rate_hz": source_hz,
        "resampled_from_hz": None if fs == source_hz else source_hz,
        "target_hz": fs,
        "leads": list(clean.leads),
        "duration_s": round(ecg.duration_ms / 1000.0, 3),
        "baseline_hz": baseline_hz,
        **{k_: info[k_] for k_ in ("beats_found", "beats_averaged", "beats_rejected", "beats_cut", "rr_ms")},
        "qrs_onset_ms": round(float(onset - t_fid), 3),
        "qrs_offset_ms": round(float(offset - t_fid), 3),
        "qrs_duration_ms": round(float(offset - onset), 3),
        "window_ms": info["window_ms"],
        "pad_ms": pad_ms,
        "samples": out.samples,
        "figure": None,
    }
    if figure is not None:
        plot_median_beat(
            beat,
            clean.leads,
            fs,
            fiducial,
            (onset, offset),
            figure,
            title=f"{Path(str(ecg.source)).name}: median of {info['beats_averaged']} beats",
        )
        report["figure"] = str(figure)
    return out, report


def plot_median_beat(
    beat: np.ndarray,
    leads: Sequence[str],
    sampling_hz: float,
    fiducial: int,
    window_ms: tuple[float, float],
    path: str | Path,
    title: str = "",
) -> None:
    """PNG of the median beat (L, W) on every lead with the QRS window shaded; times relative to
    the R peak (sample ``fiducial``). Uses matplotlib's object API (no global backend change)."""
    from matplotlib.figure import Figure

    n = len(leads)
    cols = 2 if n > 4 else 1
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(4.0 * cols, 1.4 * rows + 0.6))
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True)).ravel()
    t = (np.arange(beat.shape[1]) - fiducial) * 1000.0 / sampling_hz
    on, off = (w - fiducial * 1000.0 / sampling_hz for w in window_ms)
    for ax, name, y in zip(axes, leads, beat):
        ax.plot(t, y, color="k", lw=0.8)
        ax.axvspan(on, off, color="tab:orange", alpha=0.25)
        ax.set_ylabel(name)
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[-cols:]:
        ax.set_xlabel("time from R peak (ms)")
    fig.suptitle(f"{title}  QRS {on:.0f}..{off:.0f} ms" if title else f"QRS {on:.0f}..{off:.0f} ms")
    fig.tight_layout()
    fig.savefig(str(path), dpi=100)
