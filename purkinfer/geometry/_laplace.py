"""P1 finite elements on tetrahedra: stiffness matrix, element gradients, Dirichlet solves and
the "trajectory distance" along a direction field.

All functions are vectorised over elements. Lengths are in the unit of ``nodes`` (mm in
purkinfer); gradients are per that unit.

The trajectory distance ``d`` along a unit field ``T`` solves ``T . grad d = 1`` with ``d = 0`` on
a source set (the distance travelled along the field lines of ``T`` from the sources, Yezzi &
Prince 2003, as used by Cobiveco). With P1 elements the equation has one row per element and is
solved in the least-squares sense, ``min sum_e V_e (T_e . grad d - 1)^2``, plus a vanishing
Laplacian term so that elements without a direction (``T_e = 0``) cannot leave nodes undetermined.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ..errors import GeometryError, where

#: Relative weight of the Laplacian regulariser in :func:`trajectory_distance`.
TRAJECTORY_REGULARISATION = 1e-6


def element_gradients(nodes: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the four barycentric (P1 hat) functions of each element, and the volumes.

    Returns ``(grads, volumes)``: (M, 4, 3) per unit length and (M,) unsigned volumes (unit³).
    Raises :class:`GeometryError` for zero-volume elements (their gradients are undefined).
    """
    x = nodes[tets]
    d = x[:, 1:] - x[:, :1]  # (M, 3, 3): rows are edge vectors from vertex 0
    det = np.linalg.det(d)
    bad = np.flatnonzero(np.abs(det) <= 1e-12 * np.abs(d).max(axis=(1, 2)) ** 3)
    if bad.size:
        raise GeometryError(
            f"{where(None, 'tetrahedra')}: {bad.size} zero-volume elements (e.g. element {bad[0]}); "
            "P1 gradients need non-degenerate tetrahedra"
        )
    # grad(lambda_k), k = 1..3, are the rows of inv(d)^T: d @ g_k = e_k
    inv = np.linalg.inv(d)  # (M, 3, 3); columns are grad(lambda_1..3)
    g = np.empty((len(tets), 4, 3))
    g[:, 1:] = np.transpose(inv, (0, 2, 1))
    g[:, 0] = -g[:, 1:].sum(axis=1)
    return g, np.abs(det) / 6.0


def stiffness_matrix(nodes: np.ndarray, tets: np.ndarray, grads=None) -> sp.csr_matrix:
    """(N, N) symmetric P1 stiffness matrix ``K_ij = sum_e V_e grad(phi_i) . grad(phi_j)``."""
    g, vol = element_gradients(nodes, tets) if grads is None else grads
    local = np.einsum("mia,mja->mij", g, g) * vol[:, None, None]  # (M, 4, 4)
    rows = np.repeat(tets, 4, axis=1).ravel()
    cols = np.tile(tets, (1, 4)).ravel()
    n = len(nodes)
    return sp.coo_matrix((local.ravel(), (rows, cols)), shape=(n, n)).tocsr()


def field_gradient(tets: np.ndarray, grads: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(M, 3) element-wise gradient of the nodal P1 field ``values`` (N,)."""
    return np.einsum("mka,mk->ma", grads, values[tets])


def unit_field(vectors: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Rows normalised to unit length; rows shorter than ``eps`` (relative to the largest) become 0."""
    norm = np.linalg.norm(vectors, axis=1, keepdims=True)
    ok = norm[:, 0] > eps * max(float(norm.max()), 1e-300)
    out = np.zeros_like(vectors)
    out[ok] = vectors[ok] / norm[ok]
    return out


def solve_dirichlet(
    matrix: sp.spmatrix,
    rhs: np.ndarray | None,
    fixed: np.ndarray,
    values: np.ndarray,
    active: np.ndarray | None = None,
    what: str = "laplace",
) -> np.ndarray:
    """Solve ``A u = b`` for the free nodes with ``u[fixed] = values``.

    Args:
        matrix: (N, N) symmetric positive semi-definite (e.g. :func:`stiffness_matrix`).
        rhs: (N,) right-hand side, or None for zero (Laplace).
        fixed: (K,) int node indices with prescribed values.
        values: (K,) or scalar, the prescribed values at ``fixed``.
        active: (N,) bool nodes that take part (default: all); the others come back NaN and
            are the caller's to fill (e.g. nodes of another sub-mesh).
        what: name used in error messages.

    Every connected component of the active free nodes must touch a fixed node, else the
    problem has no unique solution and :class:`GeometryError` is raised.
    """
    n = matrix.shape[0]
    fixed = np.asarray(fixed, dtype=np.int64)
    values = np.broadcast_to(np.asarray(values, dtype=np.float64), fixed.shape)
    if fixed.size == 0:
        raise GeometryError(f"{where(None, what)}: no Dirichlet nodes")
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    is_fixed = np.zeros(n, bool)
    is_fixed[fixed] = True
    free = np.flatnonzero(active & ~is_fixed)
    u = np.full(n, np.nan)
    u[fixed] = values
    if free.size == 0:
        return u
    matrix = sp.csr_matrix(matrix)
    a_ff = matrix[free][:, free]
    # components of free nodes must be coupled to a fixed node
    sub = matrix[np.flatnonzero(active)][:, np.flatnonzero(active)]
    n_comp, labels = connected_components(sub, directed=False)
    act_idx = np.flatnonzero(active)
    has_fixed = np.zeros(n_comp, bool)
    has_fixed[labels[is_fixed[act_idx]]] = True
    orphan = ~has_fixed[labels]
    if orphan.any():
        raise GeometryError(
            f"{where(None, what)}: {int(orphan.sum())} nodes lie in mesh components without a Dirichlet "
            f"node (e.g. node {act_idx[orphan][0]}); the solution there is undetermined"
        )
    b = -matrix[free][:, fixed] @ values
    if rhs is not None:
        b = b + np.asarray(rhs, dtype=np.float64)[free]
    u[free] = _spd_solve(a_ff.tocsc(), b)
    if not np.isfinite(u[free]).all():
        raise GeometryError(f"{where(None, what)}: linear solve gave non-finite values")
    return u


def _spd_solve(a: sp.csc_matrix, b: np.ndarray) -> np.ndarray:
    """Direct sparse solve of a symmetric positive definite system (SuperLU, symmetric ordering)."""
    lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True})
    return lu.solve(b)


def trajectory_distance(
    tets: np.ndarray,
    grads: tuple[np.ndarray, np.ndarray],
    direction: np.ndarray,
    sources: np.ndarray,
    stiffness: sp.spmatrix,
    active: np.ndarray | None = None,
    what: str = "trajectory distance",
) -> np.ndarray:
    """(N,) distance along the field lines of ``direction`` from ``sources`` (0 there).

    Args:
        tets: (M, 4) elements (a sub-mesh may be given; its nodes are the active ones).
        grads: ``(element_gradients, volumes)`` of ``tets``.
        direction: (M, 3) unit direction per element (zero rows: no direction there).
        sources: (K,) node indices where the distance is 0.
        stiffness: (N, N) stiffness matrix of ``tets`` (for the regulariser).
        active: (N,) bool nodes of the sub-mesh (default: nodes used by ``tets``).
        what: name used in error messages.
    """
    g, vol = grads
    n = stiffness.shape[0]
    m = len(tets)
    s_vals = np.einsum("mka,ma->mk", g, direction) * np.sqrt(vol)[:, None]  # (M, 4)
    s = sp.csr_matrix((s_vals.ravel(), (np.repeat(np.arange(m), 4), tets.ravel())), shape=(m, n))
    a = (s.T @ s).tocsr()
    b = s.T @ np.sqrt(vol)
    scale = a.diagonal().mean() / max(stiffness.diagonal().mean(), 1e-300)
    a = a + (TRAJECTORY_REGULARISATION * scale) * stiffness
    if active is None:
        active = np.zeros(n, bool)
        active[tets.ravel()] = True
    return solve_dirichlet(a, b, sources, 0.0, active=active, what=what)
