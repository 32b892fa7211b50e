"""The Gima–Rudy lead field: electrode potentials as a linear map of the nodes' Vm.

Physics (infinite homogeneous volume conductor, Gima & Rudy 2002, constants dropped): the potential
at an electrode at ``x_e`` is

    phi_e(t) = ∫ -∇Vm(x, t) · ∇_x (1 / |x - x_e|) dV = ∫ ∇Vm · (x - x_e) / |x - x_e|³ dV,

positive when a depolarisation wavefront approaches the electrode. It is linear in Vm, so on a mesh
it is a lead-field matrix ``L`` (electrodes × nodes) with ``phi = L @ Vm``, computed once per heart:

* **P1 on tetrahedra** (``method="p1"``, used whenever the heart has tetrahedra): ∇Vm is constant on
  each tetrahedron; ``vol_k ∇λ_j = -a_j / 3`` with ``a_j`` the outward area vector of the face
  opposite node j, and ∇(1/r) is taken at the centroid (one-point quadrature).
* **Least-squares gradients** (``method="lsq"``, used for node clouds): ∇Vm at each node from a
  weighted (1/d²) least-squares fit over its k nearest neighbours (exact for linear fields), times
  a node volume (the mesh's lumped volumes if it has tetrahedra, else ``(median 6-NN distance)³``,
  or volumes you pass).

Units: mm; weights have an arbitrary scale (the constant a²σ_i / 4σ_e is dropped because ECGs
are normalised).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import ECGError, GeometryError, where

__all__ = ["cloud_node_volumes", "lead_field", "lsq_lead_field", "p1_lead_field"]


def p1_lead_field(nodes: np.ndarray, tetrahedra: np.ndarray, electrodes: np.ndarray) -> np.ndarray:
    """Gima–Rudy lead field with P1 gradients on tetrahedra.

    Args:
        nodes: (N, 3) mm.
        tetrahedra: (M, 4) node indices (zero-volume slivers are skipped).
        electrodes: (E, 3) mm.

    Returns:
        (E, N) float64 weights (mm, arbitrary scale) with ``phi_e = L[e] @ Vm``.
    """
    x = np.asarray(nodes, dtype=np.float64)
    tets = np.asarray(tetrahedra, dtype=np.int64)
    el = np.asarray(electrodes, dtype=np.float64).reshape(-1, 3)
    p = x[tets]  # (M, 4, 3)
    vol6 = np.einsum("mi,mi->m", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    scale = np.median(np.abs(vol6)) if len(vol6) else 0.0
    keep = np.abs(vol6) > 1e-12 * max(scale, 1e-300)  # zero-volume slivers carry no volume
    p, tets = p[keep], tets[keep]
    # vol * grad(lambda_j) = -(outward area vector of the face opposite j) / 3, from face normals:
    # no 3x3 inverse, and the same formula for either tetrahedron orientation.
    faces = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
    vgrad = np.empty((len(p), 4, 3))
    for j, (a, b, c) in enumerate(faces):
        area = 0.5 * np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a])
        towards_j = np.einsum("mi,mi->m", area, p[:, j] - p[:, a]) > 0
        area[towards_j] *= -1.0
        vgrad[:, j] = -area / 3.0
    centroid = p.mean(axis=1)
    out = np.zeros((len(el), len(x)))
    for e, pos in enumerate(el):
        d = centroid - pos
        g = d / np.linalg.norm(d, axis=1, keepdims=True) ** 3  # -grad_x(1/r) at the centroid
        coeff = np.einsum("mjd,md->mj", vgrad, g)
        out[e] = np.bincount(tets.ravel(), weights=coeff.ravel(), minlength=len(x))
    return out


def cloud_node_volumes(nodes: np.ndarray, neighbours: int = 6) -> np.ndarray:
    """(N,) mm³ volume estimate for a node cloud: (median distance to the 6 nearest nodes)³.

    A uniform-density estimate (it does not halve boundary nodes); only relative weights matter
    once ECGs are normalised.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(nodes, dtype=np.float64)
    dist, _ = cKDTree(x).query(x, k=neighbours + 1)
    return np.median(dist[:, 1:], axis=1) ** 3


def lsq_lead_field(
    nodes: np.ndarray,
    electrodes: np.ndarray,
    node_volumes: np.ndarray | None = None,
    neighbours: int = 12,
) -> np.ndarray:
    """Gima–Rudy lead field with weighted least-squares nodal gradients (for node clouds).

    ∇Vm_i = A_i⁻¹ Σ_j w_ij d_ij (Vm_j - Vm_i), d_ij = x_j - x_i, w_ij = 1/|d_ij|²,
    A_i = Σ_j w_ij d_ij d_ijᵀ over the k nearest neighbours; phi_e = Σ_i vol_i ∇Vm_i · g_e(x_i).

    Args:
        nodes: (N, 3) mm.
        electrodes: (E, 3) mm.
        node_volumes: (N,) mm³ or None (estimated by :func:`cloud_node_volumes`).
        neighbours: k, the nearest nodes each gradient fit uses (at most N - 1).

    Returns:
        (E, N) float64 weights.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(nodes, dtype=np.float64)
    el = np.asarray(electrodes, dtype=np.float64).reshape(-1, 3)
    n = len(x)
    vol = cloud_node_volumes(x) if node_volumes is None else np.asarray(node_volumes, np.float64)
    if vol.shape != (n,) or not np.isfinite(vol).all() or (vol < 0).any():
        raise GeometryError(f"{where(None, 'node_volumes')}: expected ({n},) finite values >= 0")
    k = min(int(neighbours), n - 1)
    _, idx = cKDTree(x).query(x, k=k + 1)
    idx = idx[:, 1:]  # (N, k), drop self
    d = x[idx] - x[:, None, :]  # (N, k, 3)
    w = 1.0 / np.maximum(np.einsum("nkd,nkd->nk", d, d), 1e-300)
    a = np.einsum("nk,nki,nkj->nij", w, d, d)
    a_inv = np.linalg.pinv(a)  # pinv: a flat (coplanar) neighbourhood has a null direction
    out = np.zeros((len(el), n))
    for e, pos in enumerate(el):
        r = x - pos
        g = r / np.linalg.norm(r, axis=1, keepdims=True) ** 3
        c = vol[:, None] * np.einsum("nij,nj->ni", a_inv, g)  # (N, 3), A symmetric
        coeff = w * np.einsum("ni,nki->nk", c, d)  # weight of Vm_j in node i's term
        out[e] = np.bincount(idx.ravel(), weights=coeff.ravel(), minlength=n)
        out[e] -= coeff.sum(axis=1)
    return out


def lead_field(
    heart,
    electrodes: Sequence[str] | None = None,
    *,
    method: str = "auto",
    node_volumes: np.ndarray | None = None,
    neighbours: int = 12,
) -> np.ndarray:
    """Per-node Gima–Rudy weights of ``heart`` for the named electrodes.

    Args:
        heart: a :class:`purkinfer.Heart` (positions in mm, electrodes in its ``electrodes`` dict).
        electrodes: names (default: every electrode of the heart, in its order).
        method: ``"p1"`` (tetrahedra), ``"lsq"`` (least-squares gradients) or ``"auto"``
            (P1 if the heart has tetrahedra, else LSQ).
        node_volumes: (N,) mm³ for ``"lsq"`` (default: the mesh's lumped volumes, else estimated).
        neighbours: k nearest nodes of each least-squares gradient fit (``"lsq"`` only).

    Returns:
        (E, N) float64, ``phi_e(t) = L[e] @ Vm(t)``.
    """
    names = list(heart.electrodes) if electrodes is None else list(electrodes)
    pos = heart.electrode_positions(names)
    method = str(method).lower()
    if method == "auto":
        method = "p1" if heart.tetrahedra is not None else "lsq"
    if method == "p1":
        if heart.tetrahedra is None:
            raise GeometryError(f"{where(heart.source, 'tetrahedra')}: method 'p1' needs tetrahedra; use 'lsq' for a node cloud")
        return p1_lead_field(heart.nodes, heart.tetrahedra, pos)
    if method == "lsq":
        if node_volumes is None and heart.tetrahedra is not None:
            node_volumes = heart.node_volumes
        return lsq_lead_field(heart.nodes, pos, node_volumes, neighbours)
    raise ECGError(f"{where(heart.source, 'method')}: expected 'auto', 'p1' or 'lsq', got {method!r}")
