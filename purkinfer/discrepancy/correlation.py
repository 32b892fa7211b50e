"""Correlation and amplitude metrics between simulated QRS complexes and a target, batched.

All functions take ``simulated`` (B, L, T) with per-particle valid lengths ``lengths`` (B,)
(default T) and ``target`` (L, M) / (1, L, M) with valid length ``target_length`` (default M).

Length rules (those of the authors' refactored code, ``discrepancy_functions.py``):

- **PCC** (``pad="edge"``, default): the shorter of the two signals is extended with its own last
  value up to the longer one's length, then Pearson's r is taken over max(N, M) samples.
  ``pad="truncate"`` instead uses the first min(N, M) samples of both.
  A lead whose signal is constant over the window has no defined correlation; it scores 0
  (no correlation), never NaN.
- **RMSE**: over the first min(N, M) samples, per lead, then averaged over leads.
- **QRS-duration difference**: (N - M)/f_s in ms (positive: simulated QRS longer).
"""

from __future__ import annotations

import torch

from ..errors import ConfigError, ECGError, where


def _prepare(simulated, target, lengths, target_length, source):
    x = torch.as_tensor(simulated)
    y = torch.as_tensor(target).to(x.device)
    if not torch.is_floating_point(x):
        x = x.double()
    y = y.to(x.dtype)
    if y.ndim == 2:
        y = y[None]
    if x.ndim != 3 or y.ndim != 3 or y.shape[0] != 1 or y.shape[1] != x.shape[1]:
        raise ECGError(
            f"{where(source, 'shape')}: expected simulated (B, L, T) and target "
            f"(L, M) with the same L, got {tuple(x.shape)} and {tuple(y.shape)}"
        )
    b, _, t = x.shape
    if lengths is None:
        n = torch.full((b,), t, dtype=torch.long, device=x.device)
    else:
        n = torch.as_tensor(lengths, device=x.device).long().reshape(-1)
        if n.shape != (b,) or int(n.min()) < 2 or int(n.max()) > t:
            raise ECGError(
                f"{where(source, 'lengths')}: expected {b} lengths in 2..{t}, got "
                f"{n.tolist() if n.numel() < 10 else tuple(n.shape)}"
            )
    m = int(y.shape[2] if target_length is None else target_length)
    if not 2 <= m <= y.shape[2]:
        raise ECGError(f"{where(source, 'target_length')}: expected 2..{y.shape[2]}, got {m}")
    return x, y[:, :, :m], n, m


def _edge_pad(a: torch.Tensor, n: torch.Tensor, width: int) -> torch.Tensor:
    """(B, L, T) with valid lengths n (B,) -> (B, L, width), samples >= n replaced by a[n-1]."""
    b, leads, t = a.shape
    idx = torch.arange(width, device=a.device)[None, :].expand(b, width)
    idx = torch.minimum(idx, (n - 1)[:, None])  # (B, width)
    return torch.gather(a, 2, idx[:, None, :].expand(b, leads, width).clamp(max=t - 1))


def pcc_per_lead(simulated, target, lengths=None, target_length=None, pad: str = "edge") -> torch.Tensor:
    """Pearson correlation per particle and lead, (B, L), in [-1, 1]; see the module rules."""
    if pad not in ("edge", "truncate"):
        raise ConfigError(f"{where('pcc', 'pad')}: expected 'edge' or 'truncate', got {pad!r}")
    x, y, n, m = _prepare(simulated, target, lengths, target_length, "pcc")
    b = x.shape[0]
    mt = torch.full_like(n, m)
    if pad == "edge":
        window = torch.maximum(n, mt)
    else:
        window = torch.minimum(n, mt)
    width = int(window.max())
    xs = _edge_pad(x, n, width)
    ys = _edge_pad(y.expand(b, -1, -1), mt, width)
    mask = (torch.arange(width, device=x.device)[None, :] < window[:, None]).to(x.dtype)
    mask = mask[:, None, :]
    count = window.to(x.dtype)[:, None]
    mx = (xs * mask).sum(2) / count
    my = (ys * mask).sum(2) / count
    dx = (xs - mx[..., None]) * mask
    dy = (ys - my[..., None]) * mask
    sxy = (dx * dy).sum(2)
    sxx = (dx * dx).sum(2)
    syy = (dy * dy).sum(2)
    denom = torch.sqrt(sxx * syy)
    tiny = torch.finfo(x.dtype).tiny
    r = torch.where(denom > tiny, sxy / denom.clamp_min(tiny), torch.zeros_like(sxy))
    return r.clamp(-1.0, 1.0)


def mean_pcc(simulated, target, lengths=None, target_length=None, pad: str = "edge") -> torch.Tensor:
    """Lead-averaged PCC, (B,) — the fit figure the paper reports (> 0.7)."""
    return pcc_per_lead(simulated, target, lengths, target_length, pad).mean(1)


def rmse_per_lead(simulated, target, lengths=None, target_length=None) -> torch.Tensor:
    """Root-mean-square difference per lead over the first min(N, M) samples, (B, L)."""
    x, y, n, m = _prepare(simulated, target, lengths, target_length, "rmse")
    window = torch.clamp(n, max=m)
    width = int(window.max())
    mask = (torch.arange(width, device=x.device)[None, :] < window[:, None]).to(x.dtype)
    diff = (x[:, :, :width] - y[:, :, :width]) * mask[:, None, :]
    return torch.sqrt((diff * diff).sum(2) / window.to(x.dtype)[:, None])


def rmse(simulated, target, lengths=None, target_length=None) -> torch.Tensor:
    """Lead-averaged per-lead RMSE, (B,), in the signals' amplitude unit."""
    return rmse_per_lead(simulated, target, lengths, target_length).mean(1)


def qrs_duration_difference(lengths, target_length: int, sampling_hz: float) -> torch.Tensor:
    """(N_b - M)/f_s in ms, (B,) float64: positive where the simulated QRS is longer."""
    if not (sampling_hz > 0):
        raise ConfigError(f"{where('qrs_duration_difference', 'sampling_hz')}: expected > 0, got {sampling_hz}")
    n = torch.as_tensor(lengths).to(torch.float64)
    return (n - float(target_length)) * (1000.0 / float(sampling_hz))
