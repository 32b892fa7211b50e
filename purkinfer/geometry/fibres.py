"""Fibre frames: rule-based fibres, per-element directions mapped to the nodes, the angle between
two direction fields, and a fibre completed to an orthonormal frame (:func:`orthogonal_frame`).

Rule-based fibres: a helix angle that varies linearly through the wall. Given per-node transmural
and apicobasal directions and the transmural coordinate ``tm`` (endo 1 -> epi 0), the fibre is the
circumferential direction rotated about the transmural axis by the helix angle
``alpha(tm) = alpha_epi + (alpha_endo - alpha_epi) * tm``. Sheet = transmural, normal = fibre x
sheet, so the frame is right-handed and orthonormal.
"""

from __future__ import annotations

import numpy as np

from ..errors import GeometryError


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if (norm < 1e-12).any() or not np.isfinite(norm).all():
        raise GeometryError(f"<rule-based fibres>: field '{name}': zero or non-finite direction vectors")
    return v / norm


def rule_based_fibres(
    transmural: np.ndarray,
    apicobasal: np.ndarray,
    tm: np.ndarray,
    helix_endo_deg: float = 60.0,
    helix_epi_deg: float = -60.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fibre, sheet and normal unit vectors (each (N, 3)).

    Args:
        transmural: (N, 3) direction across the wall, pointing from the endocardium to the
            epicardium (e.g. -grad tm). The sign matters: the reverse direction mirrors the helix
            (a left-handed subendocardial helix instead of the physiological right-handed one).
        apicobasal: (N, 3) direction from apex to base (need not be orthogonal to ``transmural``).
        tm: (N,) transmural coordinate, 1 at the endocardium and 0 at the epicardium.
        helix_endo_deg: helix angle at the endocardium (tm = 1), degrees.
        helix_epi_deg: helix angle at the epicardium (tm = 0), degrees; in between the angle is
            linear in ``tm``.
    """
    t = _unit(np.asarray(transmural, dtype=float), "transmural")
    a = np.asarray(apicobasal, dtype=float)
    a = a - np.sum(a * t, axis=1, keepdims=True) * t  # longitudinal, in the wall's tangent plane
    a = _unit(a, "apicobasal")
    c = np.cross(a, t)  # circumferential
    alpha = np.deg2rad(helix_epi_deg + (helix_endo_deg - helix_epi_deg) * np.asarray(tm, float))[:, None]
    fibre = np.cos(alpha) * c + np.sin(alpha) * a
    fibre /= np.linalg.norm(fibre, axis=1, keepdims=True)
    sheet = t
    normal = np.cross(fibre, sheet)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return fibre, sheet, normal


def element_to_node_directions(
    n_nodes: int, tetrahedra: np.ndarray, weights: np.ndarray, vectors: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sign-free, volume-weighted average of per-element directions at the nodes.

    For each node, ``S = Σ_t w_t v_t v_tᵀ`` over the tetrahedra ``t`` containing it (``weights``
    (M,) their volumes, ``vectors`` (M, 3) the direction of each tetrahedron, e.g. its parent
    cell's fibre); the node's direction is S's dominant eigenvector (so ``v`` and ``-v`` count the
    same). Returns ``(directions (N, 3) unit, coherence (N,))`` with coherence
    ``λ1 / (λ1 + λ2 + λ3)`` in [1/3, 1] (1: all incident elements agree).
    """
    t = np.asarray(tetrahedra, dtype=np.int64)
    v = np.asarray(vectors, dtype=np.float64)
    v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
    outer = np.einsum("m,mi,mj->mij", np.asarray(weights, dtype=np.float64), v, v)
    s = np.zeros((n_nodes, 3, 3))
    for k in range(t.shape[1]):
        np.add.at(s, t[:, k], outer)
    vals, vecs = np.linalg.eigh(s)
    direction = vecs[:, :, 2]
    total = vals.sum(axis=1)
    coherence = np.where(total > 0, vals[:, 2] / np.where(total > 0, total, 1.0), 0.0)
    return direction, coherence


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) sign-free angle in degrees between the rows of (N, 3) direction fields ``a``, ``b``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cos = np.abs(np.einsum("ij,ij->i", a, b)) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def orthogonal_frame(fibre: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sheet and normal (each (N, 3) unit) completing unit ``fibre`` to a right-handed frame.

    sheet = ``direction`` minus its fibre component, normalised; where ``direction`` is (nearly)
    parallel to the fibre, the coordinate axis least aligned with the fibre is used instead.
    normal = fibre x sheet.
    """
    f = np.asarray(fibre, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    s = d - np.einsum("ij,ij->i", d, f)[:, None] * f
    weak = np.linalg.norm(s, axis=1) < 1e-6 * np.maximum(np.linalg.norm(d, axis=1), 1e-300)
    if weak.any():
        axis = np.eye(3)[np.argmin(np.abs(f[weak]), axis=1)]
        s[weak] = axis - np.einsum("ij,ij->i", axis, f[weak])[:, None] * f[weak]
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    normal = np.cross(f, s)
    return s, normal / np.linalg.norm(normal, axis=1, keepdims=True)
