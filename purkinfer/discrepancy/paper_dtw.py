"""The seed paper's hard DTW discrepancy (Camps et al., ``dtw_ecg``), batched and compiled.

Per particle b and lead l, x = simulated lead (length N = ``lengths[b]``), y = target lead
(length M). With 0-based samples i (in x) and j (in y):

- **Band** ("trianglogram", Itakura-like): row i may use columns
  ``floor(round2(s_min·i)) <= j < ceil(round2(s_max·i + 1))``, clipped to [0, M], with
  ``s_max = max_slope·(M-1)/(N-2)`` and ``s_min = (M-2)/(max_slope·(N-1))``; round2 is rounding
  to 2 decimals (as numpy's ``round(v, 2)``). ``band=False`` allows every cell.
- **Local cost**: ``c(i, j) = (x_i - y_j)²·(1 + w_max·|i-j| / max(1, i+j)) + 10·small_c·|i-j|``.
- **Step pattern** (symmetric, slope P = 0.5, Sakoe & Chiba 1978): A(0, 0) = c(0, 0); without the
  band the first row and column are running sums; otherwise for i >= 1

      A(i, j) = min( A(i-1, j-3) + 2c(i, j-2) + c(i, j-1) + c(i, j),
                     A(i-1, j-2) + 2c(i, j-1) + c(i, j),
                     A(i-1, j-1) + 2c(i, j),
                     A(i-2, j-1) + 2c(i-1, j) + c(i, j),
                     A(i-3, j-1) + 2c(i-2, j) + c(i-1, j) + c(i, j) ).

  Predecessors outside the grid count as +inf. (The authors' numpy code wraps negative indices
  round to the far end of the row; that is a bug, not part of the method, and is not copied.)
- **Per lead**: ``dtw_l = A(N-1, M-1)/(N+M) · max_l'|y_l'| / max|y_l|`` (equal lead weights).
- **Total**: ``mean_l sqrt(dtw_l) + small_c·(N-M)²/min(N, M)``, with
  ``small_c = 0.05·171 / mesh_volume_ml`` (mesh volume in cm³ = mL) unless given.

A pair whose end cell the band cannot reach (lengths too different) scores +inf. Values are
dimensionless (the target's amplitude unit cancels only through the per-lead rescaling, so they
are in signal units; the paper's ECGs are normalised first).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch
from numba import prange

from ..errors import ConfigError, ECGError, where

#: The paper's constants.
MAX_SLOPE = 1.5
W_MAX = 10.0
SMALL_C_REFERENCE = 0.05
REFERENCE_VOLUME_ML = 171.0


@numba.njit(cache=True)
def _round2(v):
    return np.rint(v * 100.0) / 100.0


@numba.njit(cache=True)
def band_bounds(n, m, max_slope, use_band):
    """Column range [lo[i], hi[i]) of every row i for an N x M grid (the trianglogram)."""
    lo = np.zeros(n, dtype=np.int64)
    hi = np.full(n, m, dtype=np.int64)
    if use_band:
        s_max = max_slope * (m - 1) / (n - 2)
        s_min = (m - 2) / ((n - 1) * max_slope)
        for i in range(n):
            lo[i] = min(max(math.floor(_round2(s_min * i)), 0), m)
            hi[i] = min(max(math.ceil(_round2(s_max * i + 1.0)), 0), m)
    return lo, hi


@numba.njit(cache=True)
def _one_pair(x, y, n, m, small_c, max_slope, w_max, use_band):
    inf = np.inf
    lo, hi = band_bounds(n, m, max_slope, use_band)
    cost = np.full((n, m), inf)
    for i in range(n):
        for j in range(lo[i], hi[i]):
            dij = abs(i - j)
            diff = x[i] - y[j]
            cost[i, j] = diff * diff * (1.0 + w_max * dij / max(1.0, i + j)) + 10.0 * small_c * dij
    acc = np.full((n, m), inf)
    acc[0, 0] = cost[0, 0]
    if not use_band:
        for j in range(1, m):
            acc[0, j] = acc[0, j - 1] + cost[0, j]
        for i in range(1, n):
            acc[i, 0] = acc[i - 1, 0] + cost[i, 0]
    for i in range(1, n):
        for j in range(max(lo[i], 1), hi[i]):
            c = cost[i, j]
            best = acc[i - 1, j - 1] + 2.0 * c
            if j >= 2:
                best = min(best, acc[i - 1, j - 2] + 2.0 * cost[i, j - 1] + c)
            if j >= 3:
                best = min(best, acc[i - 1, j - 3] + 2.0 * cost[i, j - 2] + cost[i, j - 1] + c)
            if i >= 2:
                best = min(best, acc[i - 2, j - 1] + 2.0 * cost[i - 1, j] + c)
            if i >= 3:
                best = min(best, acc[i - 3, j - 1] + 2.0 * cost[i - 2, j] + cost[i - 1, j] + c)
            acc[i, j] = best
    return acc[n - 1, m - 1] / (n + m)


@numba.njit(parallel=True, cache=True)
def _all_pairs(x, y, nx, ny, small_c, max_slope, w_max, use_band):
    p = x.shape[0]
    out = np.empty(p)
    for k in prange(p):
        out[k] = _one_pair(x[k], y[k], nx[k], ny[k], small_c, max_slope, w_max, use_band)
    return out


def small_c_for(mesh_volume_ml: float) -> float:
    """The paper's length/warping weight, 0.05·171/volume (volume in mL)."""
    if not (mesh_volume_ml > 0):
        raise ConfigError(f"{where('paper_dtw', 'mesh_volume_ml')}: expected > 0, got {mesh_volume_ml}")
    return SMALL_C_REFERENCE * REFERENCE_VOLUME_ML / float(mesh_volume_ml)


def paper_dtw_leads(
    simulated,
    target,
    lengths=None,
    target_length=None,
    *,
    small_c: float = SMALL_C_REFERENCE,
    max_slope: float = MAX_SLOPE,
    w_max: float = W_MAX,
    band: bool = True,
) -> torch.Tensor:
    """Normalised accumulated DTW cost A(N-1, M-1)/(N+M) per particle and lead, (B, L) float64.

    ``simulated`` (B, L, T) and ``target`` (L, M) or (1, L, M) tensors/arrays; ``lengths`` (B,)
    valid samples of each particle (default T), ``target_length`` valid target samples (default
    M). No amplitude rescaling, no square root, no length penalty (see :func:`paper_dtw`).
    """
    x = torch.as_tensor(simulated).detach().to("cpu", torch.float64)
    y = torch.as_tensor(target).detach().to("cpu", torch.float64)
    if y.ndim == 2:
        y = y[None]
    if x.ndim != 3 or y.ndim != 3 or y.shape[0] != 1 or y.shape[1] != x.shape[1]:
        raise ECGError(
            f"{where('paper_dtw', 'shape')}: expected simulated (B, L, T) and target "
            f"(L, M) with the same L, got {tuple(x.shape)} and {tuple(y.shape)}"
        )
    b, leads, t = x.shape
    shortest = 3 if band else 1  # the band's slopes divide by N - 2 and M - 1
    nx = _lengths(lengths, b, t, "lengths", shortest)
    m = int(y.shape[2] if target_length is None else target_length)
    if not shortest <= m <= y.shape[2]:
        raise ECGError(f"{where('paper_dtw', 'target_length')}: expected {shortest}..{y.shape[2]}, got {m}")
    for name, value in (("max_slope", max_slope), ("w_max", w_max), ("small_c", small_c)):
        if not (np.isfinite(value) and value >= 0):
            raise ConfigError(f"{where('paper_dtw', name)}: expected a finite value >= 0, got {value}")
    xs = np.ascontiguousarray(x.reshape(b * leads, t).numpy())
    ys = np.ascontiguousarray(y.expand(b, leads, -1).reshape(b * leads, -1).numpy())
    nxs = np.repeat(nx, leads).astype(np.int64)
    nys = np.full(b * leads, m, dtype=np.int64)
    out = _all_pairs(xs, ys, nxs, nys, float(small_c), float(max_slope), float(w_max), bool(band))
    return torch.from_numpy(out.reshape(b, leads))


def _lengths(lengths, b, t, name, shortest=1):
    if lengths is None:
        nx = np.full(b, t, dtype=np.int64)
    else:
        nx = np.asarray(torch.as_tensor(lengths).cpu(), dtype=np.int64).reshape(-1)
        if nx.shape != (b,):
            raise ECGError(f"{where('paper_dtw', name)}: expected {b} lengths, got {nx.shape}")
    if nx.min() < shortest or nx.max() > t:
        raise ECGError(f"{where('paper_dtw', name)}: expected lengths in {shortest}..{t}, got {nx.min()}..{nx.max()}")
    return nx


def paper_dtw(
    simulated,
    target,
    lengths=None,
    target_length=None,
    *,
    mesh_volume_ml: float = REFERENCE_VOLUME_ML,
    small_c: float | None = None,
    max_slope: float = MAX_SLOPE,
    w_max: float = W_MAX,
    band: bool = True,
) -> torch.Tensor:
    """The paper's discrepancy per particle, (B,) float64 (see the module docstring).

    ``mesh_volume_ml`` sets small_c = 0.05·171/volume unless ``small_c`` is given. The paper
    stops its SMC-ABC when this reaches 0.35.
    """
    c = small_c_for(mesh_volume_ml) if small_c is None else float(small_c)
    y = torch.as_tensor(target).detach().to("cpu", torch.float64)
    if y.ndim == 2:
        y = y[None]
    raw = paper_dtw_leads(simulated, y, lengths, target_length, small_c=c, max_slope=max_slope, w_max=w_max, band=band)
    m = int(y.shape[2] if target_length is None else target_length)
    amp = y[0, :, :m].abs().amax(1)  # (L,)
    if (amp <= 0).any():
        raise ECGError(
            f"{where('paper_dtw', 'target')}: lead(s) "
            f"{torch.nonzero(amp <= 0).flatten().tolist()} are identically zero; "
            f"the per-lead amplitude rescaling needs a non-zero target"
        )
    per_lead = raw / amp * amp.max()
    b, _, t = torch.as_tensor(simulated).shape
    n = torch.from_numpy(_lengths(lengths, b, t, "lengths")).to(torch.float64)
    penalty = c * (n - m) ** 2 / torch.clamp(n, max=m)
    return per_lead.sqrt().mean(1) + penalty
