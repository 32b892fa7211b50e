"""Zero-phase filtering of ECG arrays (numpy or torch), batched as one matmul."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..errors import ECGError, where

__all__ = ["PAPER_LOWPASS_HZ", "zero_phase_lowpass"]

#: Low-pass cut-off (Hz) of the authors' paper code: 4th-order Butterworth, zero phase (filtfilt).
PAPER_LOWPASS_HZ = 150.0


@lru_cache(maxsize=32)
def _filtfilt_matrix(n_samples: int, cutoff_hz: float, sampling_hz: float, order: int) -> np.ndarray:
    from scipy.signal import butter, filtfilt

    b, a = butter(order, cutoff_hz / (sampling_hz / 2.0), btype="low")
    # filtfilt (odd padding, steady-state initial conditions) is linear in the signal, so
    # filtering the identity gives its exact (T, T) matrix: one matmul filters a whole batch.
    return filtfilt(b, a, np.eye(n_samples), axis=0).T.copy()  # y = x @ F for rows x


def zero_phase_lowpass(data, cutoff_hz: float = PAPER_LOWPASS_HZ, sampling_hz: float = 1000.0, order: int = 4):
    """Zero-phase Butterworth low-pass along the last axis (scipy ``butter`` + ``filtfilt``).

    Works on numpy arrays or torch tensors of shape (..., T), batched as one matmul with the
    filter's exact (T, T) matrix; differentiable for torch. T must exceed 3·(order + 1).
    """
    n = int(data.shape[-1])
    if not 0 < cutoff_hz < sampling_hz / 2:
        raise ECGError(f"{where(None, 'lowpass_hz')}: expected 0 < cut-off < Nyquist ({sampling_hz / 2} Hz), got {cutoff_hz}")
    if n <= 3 * (order + 1):
        raise ECGError(f"{where(None, 'data')}: {n} samples is too short to filter (order {order})")
    f = _filtfilt_matrix(n, float(cutoff_hz), float(sampling_hz), int(order))
    if hasattr(data, "detach"):  # a torch tensor: differentiable, on its own device
        import torch

        return data @ torch.as_tensor(f, dtype=data.dtype, device=data.device)
    return np.asarray(data) @ f
