"""Anti-diagonal wavefront soft-DTW in plain torch (any device; the CUDA path of ``soft_dtw``).

Cells are stored skewed: diagonal k = i + j holds row i at position i, so one anti-diagonal of
all P pairs is one (P, T1) slice and the recursion is T1 + T2 - 1 vectorised steps. Forward keeps
the accumulated cost R on every diagonal; backward recomputes the soft-min weights from R and the
local cost D (Cuturi & Blondel 2017, alg. 2) and runs the wavefront in reverse.
"""

from __future__ import annotations

import torch


def _big(dtype: torch.dtype) -> float:
    return 1e300 if dtype == torch.float64 else 1e30


def skewed_cost(x: torch.Tensor, y: torch.Tensor, radius: int, n1: torch.Tensor, n2: torch.Tensor) -> torch.Tensor:
    """(P, T1), (P, T2) -> D (P, K, T1) with D[:, k, i] = (x_i - y_{k-i})²; BIG off each pair's
    grid (i < n1, j < n2) and band (radius < 0: none)."""
    t1, t2 = x.shape[1], y.shape[1]
    k_all = t1 + t2 - 1
    i = torch.arange(t1, device=x.device)
    k = torch.arange(k_all, device=x.device)
    j = k[:, None] - i[None, :]  # (K, T1)
    valid = (j >= 0)[None] & (j[None] < n2[:, None, None]) & (i[None, None, :] < n1[:, None, None])
    if radius >= 0:
        lo = torch.clamp(n2 - n1, max=0) - radius
        hi = torch.clamp(n2 - n1, min=0) + radius
        off = (j - i[None, :])[None]
        valid &= (off >= lo[:, None, None]) & (off <= hi[:, None, None])
    yj = y[:, j.clamp(0, t2 - 1)]  # (P, K, T1)
    d = (x[:, None, :] - yj) ** 2
    return torch.where(valid, d, torch.full((), _big(x.dtype), dtype=x.dtype, device=x.device))


def forward(d: torch.Tensor, gamma: float) -> torch.Tensor:
    """Skewed local cost (P, K, T1) -> skewed R padded to (P, K + 2, T1 + 1).

    ``r[:, k + 2, i + 1]`` is R(i, k - i); index 0 on either axis is the boundary (R(-1, -1) = 0,
    every other boundary cell BIG).
    """
    p, k_all, t1 = d.shape
    big = _big(d.dtype)
    r = torch.full((p, k_all + 2, t1 + 1), big, dtype=d.dtype, device=d.device)
    r[:, 0, 0] = 0.0
    for k in range(k_all):
        diag = r[:, k, :-1]
        up = r[:, k + 1, :-1]
        left = r[:, k + 1, 1:]
        stacked = torch.stack((diag, up, left))
        m = stacked.amin(0)
        soft = m - gamma * torch.exp((m - stacked) / gamma).sum(0).log()
        r[:, k + 2, 1:] = (d[:, k] + soft).clamp_max_(big)
    return r


def backward(d: torch.Tensor, r: torch.Tensor, gamma: float, n1: torch.Tensor, n2: torch.Tensor) -> torch.Tensor:
    """E = d R(n1-1, n2-1) / d D per pair, skewed (P, K, T1), from the forward's R."""
    p, k_all, t1 = d.shape
    e = torch.zeros((p, k_all, t1), dtype=d.dtype, device=d.device)
    rc = r[:, 2:, 1:]  # R on (K, T1)
    sm = rc - d  # soft-min each cell took over its predecessors (exact in the forward)
    zero = torch.zeros((), dtype=d.dtype, device=d.device)
    # E = 1 at each pair's end cell (diagonal n1 + n2 - 2, row n1 - 1)
    kend = (n1 + n2 - 2).cpu()
    seeds = {}
    for kk in torch.unique(kend).tolist():
        idx = torch.nonzero(kend == kk).flatten()
        seeds[kk] = (idx.to(d.device), (n1.cpu()[idx] - 1).to(d.device))
    for k in range(k_all - 1, -1, -1):
        rk = rc[:, k]  # (P, T1) cells (i, k - i)
        acc = torch.zeros((p, t1), dtype=d.dtype, device=d.device)
        # successors: right (i, j+1) at diag k+1 pos i; down (i+1, j) at diag k+1 pos i+1;
        # diagonal (i+1, j+1) at diag k+2 pos i+1. Weights clamp at 1 (rounding) so that
        # BIG cells never overflow; their E is zero.
        if k + 1 < k_all:
            acc += e[:, k + 1] * torch.exp(((sm[:, k + 1] - rk) / gamma).clamp_max(0.0))
            if t1 > 1:
                acc[:, :-1] += e[:, k + 1, 1:] * torch.exp(((sm[:, k + 1, 1:] - rk[:, :-1]) / gamma).clamp_max(0.0))
        if k + 2 < k_all and t1 > 1:
            acc[:, :-1] += e[:, k + 2, 1:] * torch.exp(((sm[:, k + 2, 1:] - rk[:, :-1]) / gamma).clamp_max(0.0))
        if k in seeds:
            idx, iend = seeds[k]
            acc[idx, iend] += 1.0
        e[:, k] = torch.where(d[:, k] < _big(d.dtype), acc, zero)
    return e


def unskew_grad(e: torch.Tensor, x: torch.Tensor, y: torch.Tensor):
    """Skewed E (P, K, T1) -> (dR/dx (P, T1), dR/dy (P, T2)) for the squared-difference cost."""
    p, k_all, t1 = e.shape
    t2 = y.shape[1]
    i = torch.arange(t1, device=x.device)
    k = torch.arange(k_all, device=x.device)
    j = k[:, None] - i[None, :]
    jc = j.clamp(0, t2 - 1)
    g = 2.0 * (x[:, None, :] - y[:, jc]) * e  # zero wherever e is zero
    gx = g.sum(1)
    gy = torch.zeros((p, t2), dtype=x.dtype, device=x.device)
    gy.index_add_(1, jc.reshape(-1), -g.reshape(p, -1))
    return gx, gy


def soft_dtw_pairs(
    x: torch.Tensor,
    y: torch.Tensor,
    gamma: float,
    radius: int,
    with_grad: bool,
    n1: torch.Tensor | None = None,
    n2: torch.Tensor | None = None,
):
    """Same contract as the CPU kernel: values (P,), and gradients if asked."""
    p, t1 = x.shape
    t2 = y.shape[1]
    n1 = torch.full((p,), t1, dtype=torch.long) if n1 is None else torch.as_tensor(n1).long()
    n2 = torch.full((p,), t2, dtype=torch.long) if n2 is None else torch.as_tensor(n2).long()
    n1d, n2d = n1.to(x.device), n2.to(x.device)
    d = skewed_cost(x, y, radius, n1d, n2d)
    r = forward(d, gamma)
    value = r[torch.arange(p, device=x.device), n1d + n2d, n1d]
    if not with_grad:
        return value, None, None
    e = backward(d, r, gamma, n1d, n2d)
    gx, gy = unskew_grad(e, x, y)
    return value, gx, gy
