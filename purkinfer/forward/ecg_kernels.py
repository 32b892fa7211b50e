"""ECG from activation times (binned step or templated upstroke) and from Vm(t) sequences.

ECG from LAT with a step upstroke, ``Vm_n(t) = H(t - LAT_n)``: each node's lead weight is dropped
into the time bin of its LAT and the bins are cumulatively summed, so a simulation costs O(N · K)
and never a T × N array. A continuous LAT at fractional sample ``s = LAT / dt`` is split linearly
between bins ``floor(s)`` and ``floor(s) + 1``; sample k is then the mean of the step over
``[t_k, t_k + dt)`` (exactly ``H(t_k - LAT)`` for LATs on the sample grid), which gives sub-sample
accuracy and a gradient with respect to LAT. A templated upstroke convolves the step ECG with the
template's sample-to-sample increments (still no T × N array).

Shapes: LAT (B, N) ms; lead weights (K, N); ECG data (B, K, T).
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from ..errors import ECGError, where

__all__ = ["ecg_from_lat", "ecg_from_vm"]


@numba.njit(parallel=True, fastmath=True, cache=True)
def _bin_forward_nb(lat, weights_nk, n_samples, inv_dt, out):  # pragma: no cover - compiled
    b_count, n_count = lat.shape
    k_count = weights_nk.shape[1]
    for b in numba.prange(b_count):
        for n in range(n_count):
            s = lat[b, n] * inv_dt
            if not (s < n_samples):  # never activates inside the window (also catches NaN/inf)
                continue
            if s <= 0.0:
                for k in range(k_count):
                    out[b, 0, k] += weights_nk[n, k]
                continue
            i0 = int(s)
            f = s - i0
            g = 1.0 - f
            for k in range(k_count):
                w = weights_nk[n, k]
                out[b, i0, k] += g * w
                out[b, i0 + 1, k] += f * w


@numba.njit(parallel=True, fastmath=True, cache=True)
def _bin_backward_nb(lat, weights_nk, n_samples, inv_dt, grad_bins, grad_lat):  # pragma: no cover
    b_count, n_count = lat.shape
    k_count = weights_nk.shape[1]
    for b in numba.prange(b_count):
        for n in range(n_count):
            s = lat[b, n] * inv_dt
            if not (s < n_samples) or s <= 0.0:
                grad_lat[b, n] = 0.0
                continue
            i0 = int(s)
            acc = 0.0
            for k in range(k_count):
                acc += weights_nk[n, k] * (grad_bins[b, i0 + 1, k] - grad_bins[b, i0, k])
            grad_lat[b, n] = acc * inv_dt


@numba.njit(parallel=True, fastmath=True, cache=True)
def _step_ecg_nb(lat, weights_nk, expand_lk, n_samples, inv_dt, out):  # pragma: no cover
    """Fused bin + cumulative sum + lead expansion: out (B, L, T), one particle per thread."""
    b_count, n_count = lat.shape
    k_count = weights_nk.shape[1]
    l_count = expand_lk.shape[0]
    for b in numba.prange(b_count):
        bins = np.zeros((n_samples + 1, k_count), dtype=weights_nk.dtype)
        for n in range(n_count):
            s = lat[b, n] * inv_dt
            if not (s < n_samples):
                continue
            if s <= 0.0:
                for k in range(k_count):
                    bins[0, k] += weights_nk[n, k]
                continue
            i0 = int(s)
            f = s - i0
            g = 1.0 - f
            for k in range(k_count):
                w = weights_nk[n, k]
                bins[i0, k] += g * w
                bins[i0 + 1, k] += f * w
        acc = np.zeros(k_count, dtype=weights_nk.dtype)
        for t in range(n_samples):
            for k in range(k_count):
                acc[k] += bins[t, k]
            for m in range(l_count):
                v = 0.0
                for k in range(k_count):
                    v += expand_lk[m, k] * acc[k]
                out[b, m, t] = v


def _split(lat: torch.Tensor, n_samples: int, inv_dt: float):
    s = lat * inv_dt
    active = s < n_samples  # False for NaN too
    sc = torch.where(active, s.clamp(min=0.0), torch.zeros_like(s))
    i0 = sc.floor().long().clamp(max=n_samples - 1)
    f = torch.where(active & (s > 0), sc - i0.to(sc.dtype), torch.zeros_like(sc))
    return active, i0, f


def _bin_forward_torch(lat, weights_nk, n_samples, inv_dt, chunk=32):
    b_count = lat.shape[0]
    k_count = weights_nk.shape[1]
    out = lat.new_zeros((b_count, n_samples + 1, k_count))
    for start in range(0, b_count, chunk):
        sl = slice(start, min(start + chunk, b_count))
        active, i0, f = _split(lat[sl], n_samples, inv_dt)
        nb = active.shape[0]
        base = (torch.arange(nb, device=lat.device) * (n_samples + 1))[:, None]
        a = active.to(lat.dtype)
        rows = torch.cat([(base + i0).reshape(-1), (base + i0 + 1).reshape(-1)])
        coef = torch.cat([((1 - f) * a).reshape(-1), (f * a).reshape(-1)])
        src = coef[:, None] * weights_nk.repeat(2 * nb, 1)
        out[sl].view(-1, k_count).index_add_(0, rows, src)
    return out


def _bin_backward_torch(lat, weights_nk, n_samples, inv_dt, grad_bins, chunk=32):
    grad = torch.zeros_like(lat)
    for start in range(0, lat.shape[0], chunk):
        sl = slice(start, min(start + chunk, lat.shape[0]))
        active, i0, _ = _split(lat[sl], n_samples, inv_dt)
        moving = active & (lat[sl] * inv_dt > 0)
        g = grad_bins[sl]  # (b, T+1, K)
        g0 = torch.gather(g, 1, i0[..., None].expand(-1, -1, g.shape[2]))
        g1 = torch.gather(g, 1, (i0 + 1)[..., None].expand(-1, -1, g.shape[2]))
        val = ((g1 - g0) * weights_nk[None]).sum(-1) * inv_dt
        grad[sl] = torch.where(moving, val, torch.zeros_like(val))
    return grad


class _BinLAT(torch.autograd.Function):
    """(B, N) LAT -> (B, T + 1, K) binned lead weights (linear split); differentiable in LAT."""

    @staticmethod
    def forward(ctx, lat, weights_nk, n_samples, inv_dt):
        ctx.save_for_backward(lat, weights_nk)
        ctx.n_samples, ctx.inv_dt = n_samples, inv_dt
        if lat.device.type == "cpu":
            lat_np = lat.detach().contiguous().numpy()
            w_np = weights_nk.detach().contiguous().numpy()
            out = np.zeros((lat_np.shape[0], n_samples + 1, w_np.shape[1]), dtype=w_np.dtype)
            _bin_forward_nb(lat_np, w_np, n_samples, inv_dt, out)
            return torch.from_numpy(out)
        return _bin_forward_torch(lat.detach(), weights_nk, n_samples, inv_dt)

    @staticmethod
    def backward(ctx, grad_bins):
        lat, weights_nk = ctx.saved_tensors
        grad_lat = None
        if ctx.needs_input_grad[0]:
            grad_lat = _BinLAT.backward_from_bins(lat, weights_nk, ctx.n_samples, ctx.inv_dt, grad_bins)
        return grad_lat, None, None, None

    @staticmethod
    def backward_from_bins(lat, weights_nk, n_samples, inv_dt, grad_bins):
        """(B, N) gradient of LAT from the (B, T + 1, K) gradient of the bins."""
        if lat.device.type == "cpu":
            g_np = grad_bins.detach().to(weights_nk.dtype).contiguous().numpy()
            out = np.zeros(tuple(lat.shape), dtype=lat.detach().numpy().dtype)
            _bin_backward_nb(
                lat.detach().contiguous().numpy(), weights_nk.detach().contiguous().numpy(), n_samples, inv_dt, g_np, out
            )
            return torch.from_numpy(out)
        return _bin_backward_torch(lat.detach(), weights_nk, n_samples, inv_dt, grad_bins)


class _StepECG(torch.autograd.Function):
    """(B, N) LAT -> (B, L, T) step-upstroke signals ``expand @ cumsum(bins)``; CPU: one fused
    compiled pass per particle; elsewhere torch. Differentiable in LAT."""

    @staticmethod
    def forward(ctx, lat, weights_nk, expand_lk, n_samples, inv_dt):
        ctx.save_for_backward(lat, weights_nk, expand_lk)
        ctx.n_samples, ctx.inv_dt = n_samples, inv_dt
        if lat.device.type == "cpu":
            w_np = weights_nk.detach().contiguous().numpy()
            out = np.empty((lat.shape[0], expand_lk.shape[0], n_samples), dtype=w_np.dtype)
            _step_ecg_nb(lat.detach().contiguous().numpy(), w_np, expand_lk.detach().contiguous().numpy(), n_samples, inv_dt, out)
            return torch.from_numpy(out)
        bins = _bin_forward_torch(lat.detach(), weights_nk, n_samples, inv_dt)
        return torch.einsum("lk,btk->blt", expand_lk, torch.cumsum(bins[:, :n_samples], dim=1))

    @staticmethod
    def backward(ctx, grad_out):
        lat, weights_nk, expand_lk = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None, None, None
        g = torch.einsum("lk,blt->btk", expand_lk, grad_out.to(expand_lk.dtype))  # (B, T, K)
        rev = torch.flip(torch.cumsum(torch.flip(g, [1]), dim=1), [1])  # d/d bins[t] = Σ_{t' ≥ t}
        grad_bins = torch.cat([rev, torch.zeros_like(rev[:, :1])], dim=1)  # bin T is dropped
        grad_lat = _BinLAT.backward_from_bins(lat, weights_nk, ctx.n_samples, ctx.inv_dt, grad_bins)
        return grad_lat, None, None, None, None


def ecg_from_lat(
    weights: torch.Tensor,
    lat: torch.Tensor,
    n_samples: int,
    dt_ms: float = 1.0,
    template: torch.Tensor | np.ndarray | None = None,
    template_onset: int | None = None,
    expand: torch.Tensor | None = None,
) -> torch.Tensor:
    """Signals ``Σ_n weights[:, n] A(t - LAT_n)`` on ``t_k = k · dt_ms``, k < ``n_samples``.

    Args:
        weights: (K, N) lead weights (e.g. ``lead_matrix @ lead_field``), torch.
        lat: (B, N) or (N,) activation times, ms (nodes with LAT ≥ n_samples·dt never activate
            in the window; LAT ≤ 0 are active from sample 0). Differentiable.
        n_samples: T.
        dt_ms: sampling interval, ms.
        template: None for the step upstroke ``A = H`` (``A(0) = 1``), or (M,) samples of the
            upstroke on the same dt; the first value is rest, the last is held.
        template_onset: index of the template sample that aligns with the LAT (default: the
            sample after the largest rise); ignored without a template.
        expand: optional (L, K) matrix applied to the K signals (e.g. I, II -> limb leads).

    Returns:
        (B, K, T) torch (or (B, L, T) with ``expand``), dtype of ``weights``.
    """
    if lat.dim() == 1:
        lat = lat[None]
    if lat.dim() != 2 or lat.shape[1] != weights.shape[1]:
        raise ECGError(f"{where(None, 'lat')}: expected (B, {weights.shape[1]}) activation times, got {tuple(lat.shape)}")
    n_samples = int(n_samples)
    if n_samples < 1 or not dt_ms > 0:
        raise ECGError(f"{where(None, 'n_samples')}: expected n_samples >= 1 and dt_ms > 0")
    lat = lat.to(weights.dtype)
    if template is None:
        if expand is None:
            expand = torch.eye(weights.shape[0], dtype=weights.dtype, device=weights.device)
        return _StepECG.apply(lat, weights.t().contiguous(), expand.to(weights.dtype), n_samples, 1.0 / float(dt_ms))
    incr, shift = template_increments(template, template_onset, weights.dtype, weights.device)
    bins = _BinLAT.apply(lat + shift * float(dt_ms), weights.t().contiguous(), n_samples, 1.0 / float(dt_ms))
    step = torch.cumsum(bins[:, :n_samples], dim=1).transpose(1, 2)  # (B, K, T)
    out = convolve_increments(step, incr)
    return out if expand is None else torch.einsum("lk,bkt->blt", expand.to(out.dtype), out)


def template_increments(template, template_onset, dtype, device) -> tuple[torch.Tensor, int]:
    """(sample-to-sample increments (M - 1,), LAT shift in samples) of an upstroke template: the
    templated signal is the step signal of LAT + shift · dt convolved with the increments."""
    tpl = torch.as_tensor(np.asarray(template, dtype=np.float64), dtype=dtype, device=device).reshape(-1)
    if tpl.numel() < 2 or not torch.isfinite(tpl).all():
        raise ECGError(f"{where(None, 'template')}: expected >= 2 finite samples")
    incr = torch.diff(tpl)  # A - rest = Σ_m incr[m] H(t - LAT - (m + 1 - onset) dt)
    onset = int(torch.argmax(incr)) + 1 if template_onset is None else int(template_onset)
    # shift so that increment 0 is the "step" at LAT + (1 - onset) dt; negative shifts are
    # anticausal and pull the step earlier (clamped at sample 0 by the binning).
    return incr, 1 - onset


def convolve_increments(step: torch.Tensor, incr: torch.Tensor) -> torch.Tensor:
    """(B, K, T) step signals convolved (causally) with template increments (M - 1,)."""
    b, k, t = step.shape
    kernel = incr.to(step.dtype).flip(0)[None, None]
    padded = torch.nn.functional.pad(step.reshape(b * k, 1, t), (incr.numel() - 1, 0))
    return torch.nn.functional.conv1d(padded, kernel).reshape(b, k, t)


def ecg_from_vm(weights: torch.Tensor, vm) -> torch.Tensor:
    """Signals from a Vm sequence: ``weights @ Vm(t)``.

    Args:
        weights: (K, N) lead weights.
        vm: (T, N) or (B, T, N) transmembrane potential, mV (numpy or torch).

    Returns:
        (B, K, T) torch.
    """
    v = torch.as_tensor(vm, dtype=weights.dtype, device=weights.device)
    if v.dim() == 2:
        v = v[None]
    if v.dim() != 3 or v.shape[2] != weights.shape[1]:
        raise ECGError(
            f"{where(None, 'vm')}: expected (T, {weights.shape[1]}) or (B, T, {weights.shape[1]}), got {tuple(v.shape)}"
        )
    return torch.einsum("kn,btn->bkt", weights, v)
