"""Explicit, anti-aliased resampling of an :class:`~purkinfer.signals.ecg.ECG`.

No part of purkinfer changes an ECG's rate silently: a caller that needs another rate calls
:func:`resample_ecg` and gets a new ECG whose ``sampling_hz`` says so.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from ..errors import ECGError, where
from .ecg import ECG

__all__ = ["rational_ratio", "resample_ecg"]


def rational_ratio(source_hz: float, target_hz: float, max_denominator: int = 1000, source: str | None = None) -> tuple[int, int]:
    """(up, down) with ``source_hz * up / down == target_hz`` (relative 1e-9), smallest terms.

    Raises :class:`ECGError` when no ratio with ``down <= max_denominator`` is exact enough (e.g.
    a rate of 1000.3 Hz to 1000 Hz): pick a target the source rate divides.
    """
    if not (source_hz > 0 and target_hz > 0 and np.isfinite(source_hz) and np.isfinite(target_hz)):
        raise ECGError(f"{where(source, 'sampling_hz')}: expected positive finite rates, got {source_hz} -> {target_hz} Hz")
    ratio = Fraction(float(target_hz) / float(source_hz)).limit_denominator(max_denominator)
    if abs(source_hz * ratio.numerator / ratio.denominator - target_hz) > 1e-9 * target_hz:
        raise ECGError(
            f"{where(source, 'sampling_hz')}: {source_hz} Hz -> {target_hz} Hz is not a "
            f"ratio of integers up to {max_denominator}; choose another target rate"
        )
    return ratio.numerator, ratio.denominator


def resample_ecg(ecg: ECG, target_hz: float, *, window: tuple | str = ("kaiser", 5.0)) -> ECG:
    """``ecg`` at ``target_hz`` (Hz): polyphase resampling with a linear-phase anti-aliasing FIR.

    Uses :func:`scipy.signal.resample_poly` along time (a zero-phase, Kaiser-window low-pass at the
    lower of the two Nyquist rates, so content above the new Nyquist frequency is removed before
    decimation rather than folded back). Shapes: (B, L, T) -> (B, L, ceil(T * up / down)); the
    first sample keeps time 0. numpy in, numpy out; a torch tensor is converted to numpy.
    Returns ``ecg`` itself when the rate already matches.
    """
    from scipy.signal import resample_poly

    if float(target_hz) == float(ecg.sampling_hz):
        return ecg
    up, down = rational_ratio(float(ecg.sampling_hz), float(target_hz), source=ecg.source)
    data = ecg.data.detach().cpu().numpy() if hasattr(ecg.data, "detach") else np.asarray(ecg.data)
    if data.shape[-1] < 2:
        raise ECGError(f"{where(ecg.source, 'data')}: {data.shape[-1]} samples cannot be resampled")
    out = resample_poly(np.asarray(data, dtype=np.float64), up, down, axis=-1, window=window, padtype="line")
    return ECG(out, ecg.leads, float(ecg.sampling_hz) * up / down, ecg.source)
