"""Moving electrodes: the Gima–Rudy lead field of displaced precordial electrodes, per particle.

An electrode placement is uncertain by a rigid motion of the precordial set (V1–V6; the limb
electrodes stay) and optionally a per-electrode jitter. Its parameters, in the order of
:data:`purkinfer.forward.activation.ELECTRODE_PARAMS`:

* ``electrode_dx_mm, electrode_dy_mm, electrode_dz_mm``: translation t (mm, the heart's frame);
* ``electrode_rx_deg, electrode_ry_deg, electrode_rz_deg``: rotation vector ω (degrees; axis ×
  angle) about the heart's centre c (the mean node position);
* ``electrode_V1_dx_mm`` … ``electrode_V6_dz_mm``: jitter j_e of each electrode (mm).

Electrode e moves to ``p_e + δ_e`` with ``δ_e = (R(ω) - I)(p_e - c) + t + j_e`` (Rodrigues; δ is
exactly 0 when every parameter is 0).

The lead field is linear in a per-point kernel: for both lead-field methods of
:mod:`.lead_field`, ``L[e, n] = Σ_{(p, j): index[p, j] = n} coef[p, j] · g(points[p] - x_e)`` with
``g(d) = d / |d|³`` (P1: points = tetrahedron centroids, coef = volume × ∇λ_j of its 4 nodes;
least squares: points = nodes, coef from the nodal gradient fit). :class:`MovingLeadField` holds
(points, index, coef) and computes the *change* of the moved electrodes' lead rows,
``ΔL_b = L(p + δ_b) - L(p)`` (B, E, N), and their time-binned step signals without storing ΔL:
one compiled pass per particle over the points (CPU), or chunked torch (other devices, or when
autograd needs it). The fixed-electrode ECG plus the moved part is exact, not an interpolation;
with δ = 0 the moved part is exactly zero.

Cost: the compiled pass is O(P · E) per particle (P1: P = tetrahedra, about 4-5 per node), on the
order of one Eikonal solve; ``experiments/benchmarks/electrodes.py`` measures the slowdown per
simulation against fixed electrodes in one run.

Shapes: offsets δ (B, E, 3) mm; LAT (B, N) ms; bins (B, T + 1, E).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
import torch

from ..errors import ECGError, GeometryError, where
from .activation import ELECTRODE_PARAMS, MOVABLE_ELECTRODES
from .ecg_kernels import _split

__all__ = ["MovingLeadField", "electrode_offsets", "lead_sources"]


def lead_sources(heart, method: str = "auto", neighbours: int = 12):
    """(points (P, 3), index (P, J) int64, coef (P, J, 3)) float64 of ``heart``'s lead field (module
    docstring), derived independently of :func:`purkinfer.forward.lead_field.lead_field`. For both
    methods ``coef[:, -1] = -coef[:, :-1].sum(1)`` (a constant Vm has no gradient).

    P1 (tetrahedra): ∇λ from the rows of the inverse edge matrix, volume |det|/6; slivers with
    |6·vol| ≤ 1e-12 × the median carry no volume (as the fixed builder). LSQ (node clouds): the
    weighted least-squares nodal gradients of :func:`purkinfer.forward.lead_field.lsq_lead_field`.
    """
    method = str(method).lower()
    if method == "auto":
        method = "p1" if heart.tetrahedra is not None else "lsq"
    x = np.asarray(heart.nodes, dtype=np.float64)
    if method == "p1":
        if heart.tetrahedra is None:
            raise GeometryError(f"{where(heart.source, 'tetrahedra')}: method 'p1' needs tetrahedra")
        tets = np.asarray(heart.tetrahedra, dtype=np.int64)
        p = x[tets]
        edges = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)  # columns
        det = np.linalg.det(edges)
        keep = np.abs(det) > 1e-12 * max(float(np.median(np.abs(det))) if len(det) else 0.0, 1e-300)
        tets, p, edges, det = tets[keep], p[keep], edges[keep], det[keep]
        grad = np.linalg.inv(edges)  # row j-1 is ∇λ_j, j = 1..3
        coef = np.empty((len(tets), 4, 3))
        coef[:, :3] = grad
        coef[:, 3] = -grad.sum(axis=1)  # the last coefficient is minus the sum of the others
        coef *= (np.abs(det) / 6.0)[:, None, None]
        return p.mean(axis=1), tets[:, [1, 2, 3, 0]], coef
    if method == "lsq":
        from scipy.spatial import cKDTree

        from .lead_field import cloud_node_volumes

        n = len(x)
        vol = heart.node_volumes if heart.tetrahedra is not None else cloud_node_volumes(x)
        k = min(int(neighbours), n - 1)
        _, idx = cKDTree(x).query(x, k=k + 1)
        idx = idx[:, 1:]
        d = x[idx] - x[:, None, :]
        w = 1.0 / np.maximum(np.einsum("nkd,nkd->nk", d, d), 1e-300)
        a_inv = np.linalg.pinv(np.einsum("nk,nki,nkj->nij", w, d, d))
        c = np.asarray(vol, np.float64)[:, None, None] * w[..., None] * np.einsum("nij,nkj->nki", a_inv, d)
        coef = np.concatenate([c, -c.sum(axis=1, keepdims=True)], axis=1)
        index = np.concatenate([idx, np.arange(n)[:, None]], axis=1).astype(np.int64)
        return x, index, coef
    raise ECGError(f"{where(heart.source, 'method')}: expected 'auto', 'p1' or 'lsq', got {method!r}")


#: Points per block of the compiled kernel (its kernel values are computed a block at a time,
#: vectorised over the points, then scattered to the nodes).
_BLOCK = 64
#: At most this many moving electrodes.
MAX_MOVING = 8


@numba.njit(fastmath=True, cache=True)
def _rows_nb(px, py, pz, index, coef, ex, ey, ez, acc):  # pragma: no cover - compiled
    """Acc (N, E) += lead rows of electrodes at (ex, ey, ez) (E,) mm; points (px, py, pz) (P,);
    the last coefficient of each point is taken as minus the sum of the others."""
    n_e = ex.shape[0]
    n_p = px.shape[0]
    g = np.empty((n_e, 3, _BLOCK))
    tot = np.empty(n_e)
    for p0 in range(0, n_p, _BLOCK):
        nb = min(_BLOCK, n_p - p0)
        for e in range(n_e):
            x0, y0, z0 = ex[e], ey[e], ez[e]
            for q in range(nb):
                dx = px[p0 + q] - x0
                dy = py[p0 + q] - y0
                dz = pz[p0 + q] - z0
                i3 = (dx * dx + dy * dy + dz * dz) ** -1.5  # ** vectorises, math.sqrt does not
                g[e, 0, q] = dx * i3
                g[e, 1, q] = dy * i3
                g[e, 2, q] = dz * i3
        last = index.shape[1] - 1
        for q in range(nb):
            p = p0 + q
            for e in range(n_e):
                tot[e] = 0.0
            for j in range(last):
                n = index[p, j]
                c0, c1, c2 = coef[p, j, 0], coef[p, j, 1], coef[p, j, 2]
                for e in range(n_e):
                    v = c0 * g[e, 0, q] + c1 * g[e, 1, q] + c2 * g[e, 2, q]
                    acc[n, e] += v
                    tot[e] += v
            n = index[p, last]
            for e in range(n_e):  # coef[p, last] = -Σ coef[p, :last]
                acc[n, e] -= tot[e]


@numba.njit(parallel=True, fastmath=True, cache=True)
def _moved_bins_nb(lat, px, py, pz, index, coef, base, rows0, node_of_rank, offset, n_samples, inv_dt, out):  # pragma: no cover
    """out[b] (T + 1, E) += the time bins of ΔL_b = L(base + offset_b) - rows0; one particle per
    thread; a particle with every offset 0 is skipped (its ΔL is exactly 0). ``index``, ``rows0``
    and the accumulator are in node-rank order: rank r is mesh node ``node_of_rank[r]``."""
    b_count, n_count = lat.shape
    e_count = offset.shape[1]
    for b in numba.prange(b_count):
        moved = False
        for e in range(e_count):
            if offset[b, e, 0] != 0.0 or offset[b, e, 1] != 0.0 or offset[b, e, 2] != 0.0:
                moved = True
        if not moved:
            continue
        ex = base[:, 0] + offset[b, :, 0]
        ey = base[:, 1] + offset[b, :, 1]
        ez = base[:, 2] + offset[b, :, 2]
        acc = np.zeros((n_count, e_count))
        _rows_nb(px, py, pz, index, coef, ex, ey, ez, acc)
        for n in range(n_count):  # the binning of ecg_kernels._bin_forward_nb (n: a rank)
            s = lat[b, node_of_rank[n]] * inv_dt
            if not (s < n_samples):
                continue
            if s <= 0.0:
                for e in range(e_count):
                    out[b, 0, e] += acc[n, e] - rows0[n, e]
                continue
            i0 = int(s)
            f = s - i0
            for e in range(e_count):
                w = acc[n, e] - rows0[n, e]
                out[b, i0, e] += (1.0 - f) * w
                out[b, i0 + 1, e] += f * w


def _morton_order(x: np.ndarray, bits: int = 10) -> np.ndarray:
    """(P,) permutation sorting points (P, 3) along a Morton (Z-order) curve of their bounding box."""
    x = np.asarray(x, dtype=np.float64)
    q = ((x - x.min(axis=0)) / max(float(np.ptp(x, axis=0).max()), 1e-300) * (2**bits - 1)).astype(np.int64)
    code = np.zeros(len(x), dtype=np.int64)
    for bit in range(bits):
        for a in range(3):
            code |= ((q[:, a] >> bit) & 1) << (3 * bit + a)
    return np.argsort(code, kind="stable")


def _kernel(d: torch.Tensor) -> torch.Tensor:
    """g(d) = d / |d|³ over the last axis."""
    return d * d.square().sum(-1, keepdim=True).pow(-1.5)


class MovingLeadField:
    """Time-binned lead rows of moved electrodes for a batch of particles (module docstring).

    Args:
        heart: :class:`purkinfer.Heart`. electrodes: names of the electrodes that may move (E).
        method: lead-field method (``"auto"``, ``"p1"``, ``"lsq"``), as the fixed lead field.
        chunk_entries: work-array budget (numbers) of the torch path.
    """

    def __init__(self, heart, electrodes: Sequence[str], *, method: str = "auto", chunk_entries: int = 4_000_000):
        self.electrodes = tuple(electrodes)
        self.n_nodes = int(heart.n_nodes)
        self.base = np.ascontiguousarray(heart.electrode_positions(self.electrodes), dtype=np.float64)
        points, index, coef = lead_sources(heart, method)
        # the compiled pass runs over points and nodes both in Morton (space-filling-curve) order, so
        # its scatter to the nodes stays in cache; bins are read back in node order
        order = _morton_order(points)
        self.points = np.array(points[order], dtype=np.float64, order="C")
        self.index = np.array(index[order], dtype=np.int64, order="C")  # mesh node numbers
        self.coef = np.array(coef[order], dtype=np.float64, order="C")
        self._node_of_rank = _morton_order(np.asarray(heart.nodes, dtype=np.float64))
        rank = np.empty(self.n_nodes, dtype=np.int64)
        rank[self._node_of_rank] = np.arange(self.n_nodes)
        self._index_rank = np.ascontiguousarray(rank[self.index])
        self.chunk_entries = int(chunk_entries)
        if not 0 < len(self.electrodes) <= MAX_MOVING:
            raise ECGError(
                f"{where(heart.source, 'electrodes')}: expected 1 to {MAX_MOVING} moving electrodes, got {list(self.electrodes)}"
            )
        self._soa = tuple(np.ascontiguousarray(self.points[:, a]) for a in range(3))
        # nominal rows (Morton rank order) by the same compiled pass the particles use
        self._rows0 = np.zeros((self.n_nodes, len(self.electrodes)))
        _rows_nb(*self._soa, self._index_rank, self.coef, *(np.ascontiguousarray(self.base[:, a]) for a in range(3)), self._rows0)

    def lead_rows(self, positions) -> torch.Tensor:
        """(B, E, N) float64 lead rows of the electrodes at ``positions`` (B, E, 3) mm (torch,
        differentiable in the positions)."""
        pos = torch.as_tensor(positions, dtype=torch.float64)
        pts = torch.as_tensor(self.points, device=pos.device)
        idx = torch.as_tensor(self.index, device=pos.device).reshape(-1)
        coef = torch.as_tensor(self.coef, device=pos.device)
        b, e = pos.shape[:2]
        out = []
        step = max(1, self.chunk_entries // max(1, e * len(pts) * 3))
        for a in range(0, b, step):
            g = _kernel(pts[None, None] - pos[a : a + step, :, None, :])  # (b, E, P, 3)
            c = torch.einsum("pjd,bepd->pjbe", coef, g).reshape(len(idx), -1)
            rows = torch.zeros(self.n_nodes, c.shape[1], dtype=c.dtype, device=c.device).index_add(0, idx, c)
            out.append(rows.reshape(self.n_nodes, -1, e).permute(1, 2, 0))
        return torch.cat(out)

    def bins(self, lat: torch.Tensor, offsets: torch.Tensor, n_samples: int, dt_ms: float) -> torch.Tensor:
        """(B, T + 1, E) time bins (linear split by LAT, as :func:`purkinfer.forward.ecg_from_lat`)
        of ``ΔL_b = L(p + offsets_b) - L(p)``; offsets (B, E, 3) mm, LAT (B, N) ms. Compiled on the
        CPU without autograd, else torch (differentiable in LAT and offsets)."""
        if offsets.shape != (lat.shape[0], len(self.electrodes), 3):
            raise ECGError(
                f"{where(None, 'offsets')}: expected ({lat.shape[0]}, {len(self.electrodes)}, 3) mm, got {tuple(offsets.shape)}"
            )
        inv_dt = 1.0 / float(dt_ms)
        grad = torch.is_grad_enabled() and (lat.requires_grad or offsets.requires_grad)
        if lat.device.type == "cpu" and not grad:
            out = np.zeros((lat.shape[0], n_samples + 1, len(self.electrodes)))
            _moved_bins_nb(
                lat.detach().contiguous().numpy(),
                *self._soa,
                self._index_rank,
                self.coef,
                self.base,
                self._rows0,
                self._node_of_rank,
                offsets.detach().to(torch.float64).contiguous().numpy(),
                int(n_samples),
                inv_dt,
                out,
            )
            return torch.from_numpy(out)
        base = torch.from_numpy(self.base).to(lat.device)
        delta = self.lead_rows(base + offsets.to(torch.float64)) - self.lead_rows(base[None])
        active, i0, f = _split(lat.to(torch.float64), int(n_samples), inv_dt)
        a = active.to(torch.float64)
        w = delta.transpose(1, 2)  # (B, N, E)
        rows = (torch.arange(lat.shape[0], device=lat.device) * (n_samples + 1))[:, None] + i0
        src = torch.cat([((1 - f) * a)[..., None] * w, (f * a)[..., None] * w], 1).reshape(-1, w.shape[2])
        flat = torch.zeros(lat.shape[0] * (n_samples + 1), w.shape[2], dtype=torch.float64, device=lat.device)
        flat = flat.index_add(0, torch.cat([rows, rows + 1], 1).reshape(-1), src)
        return flat.reshape(lat.shape[0], n_samples + 1, -1)


def _rotation_minus_identity(omega: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(R(ω) - I) v for rotation vectors ω (B, 3) rad and vectors v (B, E, 3) (Rodrigues)."""
    theta2 = omega.square().sum(-1, keepdim=True)
    small = theta2 < 1e-12
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)[:, None]
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta.square())[:, None]
    w = omega[:, None, :].expand_as(v)
    wv = torch.linalg.cross(w, v, dim=-1)
    return a * wv + b * torch.linalg.cross(w, wv, dim=-1)


def electrode_offsets(params, positions, centre, electrodes: Sequence[str]) -> torch.Tensor:
    """Displacements δ (B, E, 3) mm of ``electrodes`` at ``positions`` (E, 3) mm from the
    parameters (B, len(ELECTRODE_PARAMS)) (module docstring); ``centre`` (3,) mm is the rotation
    centre. Differentiable in ``params``; exactly zero where every parameter is zero."""
    p = torch.as_tensor(params, dtype=torch.float64)
    if p.dim() != 2 or p.shape[1] != len(ELECTRODE_PARAMS):
        raise ECGError(
            f"{where(None, 'electrodes')}: expected (B, {len(ELECTRODE_PARAMS)}) parameters in the order "
            f"{ELECTRODE_PARAMS[:6]} + per-electrode jitter, got {tuple(p.shape)}"
        )
    pos = torch.as_tensor(np.asarray(positions, np.float64), device=p.device)
    arm = (pos - torch.as_tensor(np.asarray(centre, np.float64), device=p.device))[None].expand(p.shape[0], -1, -1)
    rot = _rotation_minus_identity(torch.deg2rad(p[:, 3:6]), arm)
    jitter = p[:, 6:].reshape(-1, len(MOVABLE_ELECTRODES), 3)
    cols = [MOVABLE_ELECTRODES.index(name) for name in electrodes]
    return rot + p[:, None, 0:3] + jitter[:, cols]
