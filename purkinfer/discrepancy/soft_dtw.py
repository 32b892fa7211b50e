"""Batched, differentiable soft-DTW (Cuturi & Blondel 2017) and its divergence (Blondel et al. 2021).

Each lead is aligned on its own: x (B, L, T1) against y (B, L, T2) — or one target y (1, L, T2)
broadcast over the batch — with the squared-difference local cost (x_i - y_j)², giving (B, L).

    R(i, j) = (x_i - y_j)² + softmin_γ(R(i-1, j-1), R(i-1, j), R(i, j-1)),
    softmin_γ(a) = -γ log Σ_k exp(-a_k / γ)   (evaluated min-shifted, so it never overflows),
    soft_dtw(x, y) = R(T1-1, T2-1).

Two engines behind one function:

- CPU: compiled numba kernels (``_sdtw_cpu``) — the row recursion with pairs in the SIMD lanes,
  threads over chunks of pairs.
- CUDA (or ``backend="torch"`` anywhere): the anti-diagonal wavefront in torch (``_sdtw_torch``),
  T1 + T2 - 1 vectorised steps over all pairs.

Both give the analytic gradient of Cuturi & Blondel (alg. 2) through a custom autograd Function.
On the CPU path the gradient is computed in the same compiled call as the value when autograd
needs it (one chunk of pairs at a time, while its cost table is in cache), and kept for
``backward``.

Sakoe–Chiba band (``band=r``): cell (i, j) (0-based) is allowed iff
``min(0, T2-T1) - r <= j - i <= max(0, T2-T1) + r`` — the band around the corridor from (0, 0)
to (T1-1, T2-1); it equals tslearn's ``sakoe_chiba_mask(T1, T2, r)``. With per-item
``lengths``/``y_lengths`` each pair uses only its valid samples (T1, T2 are then its own lengths,
for the value, the band and the gradient; padding gets zero gradient).
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import ConfigError, ECGError, where
from . import _sdtw_cpu, _sdtw_torch

_BACKENDS = ("auto", "numba", "torch")


def band_offsets(t1: int, t2: int, band: int | None) -> tuple[int, int]:
    """Allowed range ``lo <= j - i <= hi`` of the Sakoe–Chiba band (whole grid if ``band`` None)."""
    if band is None:
        return -t1, t2
    band = int(band)
    if band < 0:
        raise ConfigError(f"{where('soft_dtw', 'band')}: expected a radius >= 0, got {band}")
    return min(0, t2 - t1) - band, max(0, t2 - t1) + band


def _check_pair(x: torch.Tensor, y: torch.Tensor, source: str) -> None:
    if x.ndim != 3:
        raise ECGError(f"{where(source, 'x')}: expected shape (batch, leads, time), got {tuple(x.shape)}")
    if y.ndim != 3:
        raise ECGError(f"{where(source, 'y')}: expected shape (batch or 1, leads, time), got {tuple(y.shape)}")
    if y.shape[1] != x.shape[1]:
        raise ECGError(f"{where(source, 'y')}: expected {x.shape[1]} leads like x, got {y.shape[1]}")
    if y.shape[0] not in (1, x.shape[0]):
        raise ECGError(f"{where(source, 'y')}: expected batch 1 or {x.shape[0]}, got {y.shape[0]}")
    if x.shape[2] < 1 or y.shape[2] < 1:
        raise ECGError(f"{where(source, 'time')}: expected at least one sample, got {x.shape[2]} and {y.shape[2]}")
    if x.dtype not in (torch.float32, torch.float64) or y.dtype != x.dtype:
        raise ECGError(f"{where(source, 'dtype')}: expected float32 or float64 for both, got {x.dtype} and {y.dtype}")
    if x.device != y.device:
        raise ECGError(f"{where(source, 'device')}: x on {x.device}, y on {y.device}")


def _pairs(x, y, gamma, radius, backend, with_grad, n1, n2):
    """Run an engine on flattened pairs; returns (values (P,), gx, gy) as tensors."""
    b, leads, t1 = x.shape
    t2 = y.shape[2]
    yb = y.expand(b, leads, t2)
    use_numba = backend == "numba" or (backend == "auto" and x.device.type == "cpu")
    if use_numba:
        if x.device.type != "cpu":
            raise ConfigError(f"{where('soft_dtw', 'backend')}: 'numba' runs on the CPU only, inputs are on {x.device}")
        xn = np.ascontiguousarray(x.detach().reshape(b * leads, t1).numpy())
        yn = np.ascontiguousarray(yb.detach().reshape(b * leads, t2).numpy())
        val, gx, gy = _sdtw_cpu.soft_dtw_pairs(
            xn, yn, float(gamma), radius, with_grad, None if n1 is None else n1.numpy(), None if n2 is None else n2.numpy()
        )
        val = torch.from_numpy(np.ascontiguousarray(val))
        if with_grad:
            gx, gy = torch.from_numpy(np.ascontiguousarray(gx)), torch.from_numpy(np.ascontiguousarray(gy))
        return val, gx, gy
    with torch.no_grad():
        return _sdtw_torch.soft_dtw_pairs(
            x.detach().reshape(b * leads, t1), yb.detach().reshape(b * leads, t2), float(gamma), radius, with_grad, n1, n2
        )


def _pair_lengths(lengths, b, leads, t, name):
    """(B,) or (1,) valid lengths -> (B·L,) int64 CPU tensor, or None if absent."""
    if lengths is None:
        return None
    n = torch.as_tensor(lengths).detach().to("cpu", torch.long).reshape(-1)
    if n.numel() == 1:
        n = n.expand(b)
    if n.shape != (b,) or int(n.min()) < 1 or int(n.max()) > t:
        raise ECGError(
            f"{where('soft_dtw', name)}: expected {b} lengths in 1..{t}, got "
            f"{tuple(n.shape)} values {int(n.min())}..{int(n.max())}"
        )
    return n.repeat_interleave(leads).contiguous()


class _SoftDTW(torch.autograd.Function):
    """Soft-DTW with the analytic backward; gradients computed with the value, scaled later."""

    @staticmethod
    def forward(ctx, x, y, gamma, radius, backend, need, n1, n2):
        b, leads, t1 = x.shape
        val, gx, gy = _pairs(x, y, gamma, radius, backend, need, n1, n2)
        if need:
            gy = gy.reshape(b, leads, -1)
            ctx.save_for_backward(gx.reshape(b, leads, t1), gy)
        ctx.y_batch = y.shape[0]
        return val.reshape(b, leads)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        gx, gy = ctx.saved_tensors
        g = grad_out[..., None]
        grad_x = g * gx if ctx.needs_input_grad[0] else None
        grad_y = None
        if ctx.needs_input_grad[1]:
            grad_y = g * gy
            if ctx.y_batch == 1:
                grad_y = grad_y.sum(0, keepdim=True)
        return grad_x, grad_y, None, None, None, None, None, None


def _as_tensor(a, name):
    data = getattr(a, "data", a) if not isinstance(a, torch.Tensor) else a
    if isinstance(data, np.ndarray):
        data = torch.from_numpy(data)
    if not isinstance(data, torch.Tensor):
        raise ECGError(f"{where('soft_dtw', name)}: expected a torch tensor, numpy array or ECG, got {type(a).__name__}")
    if data.ndim == 2:
        data = data[None]
    return data


def soft_dtw(
    x, y, gamma: float = 1.0, band: int | None = None, backend: str = "auto", lengths=None, y_lengths=None
) -> torch.Tensor:
    """Soft-DTW per lead: x (B, L, T1), y (B, L, T2) or (1, L, T2) -> (B, L).

    Values are in squared signal units (the local cost is (x_i - y_j)²) and can be negative
    (down to about -γ log 3 per step). ``gamma`` > 0 sets the smoothing; γ -> 0 gives DTW.
    ``band`` is a Sakoe–Chiba radius in samples (see the module docstring) or None.
    ``backend``: "auto" (numba on CPU, torch wavefront elsewhere), "numba" or "torch".
    Differentiable in x and y (float32 or float64, same dtype and device).
    Accepts tensors, numpy arrays, or ``purkinfer.signals.ECG`` (its ``data``).
    ``lengths`` (B,) / ``y_lengths`` (B,) or (1,): valid samples of each item of x / y (the
    rest is padding, ignored, zero gradient); the band then follows each pair's own lengths.
    """
    x = _as_tensor(x, "x")
    y = _as_tensor(y, "y")
    _check_pair(x, y, "soft_dtw")
    if not (float(gamma) > 0.0):
        raise ConfigError(f"{where('soft_dtw', 'gamma')}: expected > 0, got {gamma}")
    if backend not in _BACKENDS:
        raise ConfigError(f"{where('soft_dtw', 'backend')}: expected one of {_BACKENDS}, got {backend!r}")
    band_offsets(x.shape[2], y.shape[2], band)  # validates band
    radius = -1 if band is None else int(band)
    b, leads = x.shape[:2]
    n1 = _pair_lengths(lengths, b, leads, x.shape[2], "lengths")
    n2 = _pair_lengths(y_lengths, b, leads, y.shape[2], "y_lengths")
    need = torch.is_grad_enabled() and (x.requires_grad or y.requires_grad)
    return _SoftDTW.apply(x, y, float(gamma), radius, backend, need, n1, n2)


def soft_dtw_divergence(
    x,
    y,
    gamma: float = 1.0,
    band: int | None = None,
    backend: str = "auto",
    self_y: torch.Tensor | None = None,
    lengths=None,
    y_lengths=None,
) -> torch.Tensor:
    """Soft-DTW divergence D(x, y) = sdtw(x, y) - (sdtw(x, x) + sdtw(y, y)) / 2, (B, L).

    Non-negative, and zero iff x = y (Blondel, Mensch & Vert 2021). ``self_y`` may hold a
    precomputed sdtw(y, y) of shape (1 or B, L) for a fixed target (saves one DP per call).
    ``lengths`` / ``y_lengths`` as in :func:`soft_dtw`.
    """
    x = _as_tensor(x, "x")
    y = _as_tensor(y, "y")
    xy = soft_dtw(x, y, gamma, band, backend, lengths, y_lengths)
    xx = soft_dtw(x, x, gamma, band, backend, lengths, lengths)
    yy = self_y if self_y is not None else soft_dtw(y, y, gamma, band, backend, y_lengths, y_lengths)
    return xy - 0.5 * (xx + yy)
