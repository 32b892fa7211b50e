"""The Purkinje domain: a 1D monodomain cable on a tree, finite volumes on the resampled graph.

A :class:`PurkinjeDomain` is a Purkinje tree (any :class:`~purkinfer.conduction.PurkinjeNetwork`,
or points + parents) whose every edge is cut into segments of about ``dx`` mm (the paper: 0.1 mm,
one element). Each node of the resampled tree is one control volume ("element"); neighbours
exchange the axial current ``σ·A/ℓ·(V_j − V_i)`` (σ S/m = mS/mm, cross-section A mm², segment
length ℓ mm), so the stiffness matrix ``K`` (mS) is the weighted graph Laplacian: symmetric, zero
row sums, i.e. what flows out of one element flows into its neighbours — at a bifurcation the
parent's current splits between the daughters (Kirchhoff) — and the ends are sealed (no flux).

Element volume (mm³): ``A·Σℓ/2`` over its segments (the dual cell), except a cable end, which
keeps a whole element ``A·ℓ`` (as a cell-centred cable of cubes). With ``A = dx²`` (default, one
hexahedral element as in MonoAlg3D) a straight resampled cable is exactly the voxel cable
``VoxelGrid.cable`` of the same dx, which is how the Purkinje conductivity is calibrated.

The membrane equation per element ``i`` is ``χ·Cm·vol_i·dV_i/dt = −(K V)_i − χ·Cm·vol_i·I_ion``
(χ mm⁻¹, Cm µF/mm², so χ·Cm·vol is the element's membrane capacitance in µF and currents are µA).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from ..errors import ConfigError, GeometryError, where
from ..resources import shipped_folder

#: The shipped Trovato 2020 cable calibration (2.0 m/s at dx 0.1 mm), S/m.
DEFAULT_CALIBRATION = shipped_folder("calibrations") / "trovato2020_purkinje_dx0.1.toml"


def default_purkinje_conductivity() -> float:
    """σ (S/m) of the shipped Trovato 2020 cable calibration (2 m/s at dx 0.1 mm)."""
    from .calibration_files import load_calibration

    return float(load_calibration(DEFAULT_CALIBRATION)["purkinje"])


@dataclass(frozen=True, eq=False)
class PurkinjeDomain:
    """A resampled Purkinje tree (elements = nodes of the resampled graph).

    Attributes:
        points: (n, 3) element positions, mm.
        parent: (n,) int64 parent element (-1 at the root, element 0).
        lengths: (n,) mm, length of the segment to the parent (0 at the root).
        volume: (n,) mm³ control volumes.
        is_pmj: (n,) bool, terminal elements that couple to tissue (PMJs).
        network_node: (n,) int64 source network node of each element (-1: inserted by resampling).
        element_of_node: (M,) int64 element of each source network node.
        ventricle: (n,) int8 (0 LV, 1 RV, 2 junction; -1 unknown).
        sigma: axial conductivity, S/m; area: cross-section, mm²; dx: target segment length, mm.
        name: label used in error messages.
    """

    points: np.ndarray
    parent: np.ndarray
    lengths: np.ndarray
    volume: np.ndarray
    is_pmj: np.ndarray
    network_node: np.ndarray
    element_of_node: np.ndarray
    ventricle: np.ndarray
    sigma: float
    area: float
    dx: float
    name: str = "purkinje"

    @property
    def n_elements(self) -> int:
        """Number of elements n."""
        return len(self.points)

    @property
    def edges(self) -> np.ndarray:
        """(n-1, 2) int64 (parent, child) pairs."""
        child = np.flatnonzero(self.parent >= 0)
        return np.stack([self.parent[child], child], 1)

    @property
    def pmj_elements(self) -> np.ndarray:
        """(P,) element indices of the PMJs."""
        return np.flatnonzero(self.is_pmj)

    @property
    def length_mm(self) -> float:
        """Total cable length, mm (the sum of the segment lengths)."""
        return float(self.lengths.sum())

    @cached_property
    def degree(self) -> np.ndarray:
        """(n,) number of segments at each element."""
        e = self.edges
        return np.bincount(e.ravel(), minlength=self.n_elements)

    @cached_property
    def path_mm(self) -> np.ndarray:
        """(n,) path length from the root element, mm."""
        out = np.zeros(self.n_elements)
        for i in self._topological_order:
            p = self.parent[i]
            if p >= 0:
                out[i] = out[p] + self.lengths[i]
        return out

    @cached_property
    def _topological_order(self) -> np.ndarray:
        e = self.edges
        g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(self.n_elements,) * 2)
        order = csgraph.breadth_first_order(g.tocsr(), 0, directed=True, return_predecessors=False)
        return order

    def stiffness(self) -> sp.csr_matrix:
        """(n, n) symmetric graph Laplacian ``K`` (mS): ``K_ij = −σ·A/ℓ_ij`` on segments, zero row sums."""
        e = self.edges
        g = self.sigma * self.area / self.lengths[e[:, 1]]
        n = self.n_elements
        rows = np.concatenate([e[:, 0], e[:, 1], e[:, 0], e[:, 1]])
        cols = np.concatenate([e[:, 0], e[:, 1], e[:, 1], e[:, 0]])
        vals = np.concatenate([g, g, -g, -g])
        return sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()

    def distance_from(self, elements) -> np.ndarray:
        """(n,) path length (mm) from the nearest of ``elements`` along the tree."""
        e = self.edges
        w = self.lengths[e[:, 1]]
        g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(self.n_elements,) * 2).tocsr()
        d = csgraph.dijkstra(g, directed=False, indices=np.atleast_1d(elements), min_only=True)
        return np.asarray(d)

    # ---------------------------------------------------------------- constructors
    @classmethod
    def from_tree(
        cls,
        points,
        parent,
        is_pmj=None,
        dx: float = 0.1,
        sigma: float | None = None,
        area: float | None = None,
        ventricle=None,
        name: str = "purkinje",
    ) -> PurkinjeDomain:
        """Resample a tree given as ``points`` (M, 3) mm and ``parent`` (M,) (-1 at exactly one
        root) into segments of about ``dx`` mm (each edge of length L gets ``max(1, round(L/dx))``
        equal segments). ``is_pmj`` (M,) bool: the PMJs (default: every leaf). ``sigma`` S/m
        (default: the shipped Trovato 2020 calibration); ``area`` mm² (default ``dx²``).
        Zero-length edges (coincident points) are merged into one element."""
        pts = np.asarray(points, dtype=np.float64)
        par = np.asarray(parent, dtype=np.int64)
        m = len(pts)
        if pts.ndim != 2 or pts.shape[1] != 3 or m < 2 or not np.isfinite(pts).all():
            raise GeometryError(f"{where(name, 'points')}: expected finite (M >= 2, 3) mm, got {pts.shape}")
        if par.shape != (m,) or np.count_nonzero(par < 0) != 1 or par.max() >= m:
            raise GeometryError(f"{where(name, 'parent')}: expected ({m},) parent indices with exactly one root (-1)")
        if not (np.isfinite(dx) and dx > 0):
            raise ConfigError(f"{where(name, 'dx')}: expected a positive segment length in mm, got {dx}")
        sigma = default_purkinje_conductivity() if sigma is None else float(sigma)
        if not (np.isfinite(sigma) and sigma > 0):
            raise ConfigError(f"{where(name, 'sigma')}: expected a positive conductivity (S/m), got {sigma}")
        area = float(dx) ** 2 if area is None else float(area)
        if not (np.isfinite(area) and area > 0):
            raise ConfigError(f"{where(name, 'area')}: expected a positive cross-section (mm²), got {area}")
        root = int(np.flatnonzero(par < 0)[0])
        child = np.flatnonzero(par >= 0)
        g = sp.coo_matrix((np.ones(len(child)), (par[child], child)), shape=(m, m)).tocsr()
        order = csgraph.breadth_first_order(g, root, directed=True, return_predecessors=False)
        if len(order) != m:
            raise GeometryError(
                f"{where(name, 'parent')}: {m - len(order)} nodes are not reachable from the root (a cycle or a second component)"
            )
        if is_pmj is None:
            leaf = np.bincount(par[child], minlength=m) == 0
            is_pmj = leaf
        is_pmj = np.asarray(is_pmj, dtype=bool)
        if is_pmj.shape != (m,):
            raise GeometryError(f"{where(name, 'is_pmj')}: expected a ({m},) bool mask")
        vent_in = np.full(m, -1, np.int8) if ventricle is None else np.asarray(ventricle, dtype=np.int8)
        # Elements: network nodes in BFS order (merged through zero-length edges), then the points
        # inserted inside each edge.
        elem_of = -np.ones(m, dtype=np.int64)
        e_pts, e_par, e_len, e_node, e_vent = [], [], [], [], []
        tol = 1e-6 * dx
        for node in order.tolist():
            p = int(par[node])
            if p < 0:
                elem_of[node] = 0
                e_pts.append(pts[node])
                e_par.append(-1)
                e_len.append(0.0)
                e_node.append(node)
                e_vent.append(vent_in[node])
                continue
            a, b = pts[p], pts[node]
            length = float(np.linalg.norm(b - a))
            if length <= tol:
                elem_of[node] = elem_of[p]
                continue
            nseg = max(1, round(length / dx))
            prev = int(elem_of[p])
            for k in range(1, nseg):
                e_pts.append(a + (b - a) * (k / nseg))
                e_par.append(prev)
                e_len.append(length / nseg)
                e_node.append(-1)
                e_vent.append(vent_in[node])
                prev = len(e_pts) - 1
            e_pts.append(b)
            e_par.append(prev)
            e_len.append(length / nseg)
            e_node.append(node)
            e_vent.append(vent_in[node])
            elem_of[node] = len(e_pts) - 1
        n = len(e_pts)
        if n < 2:
            raise GeometryError(f"{where(name, 'points')}: the tree has no segment of positive length")
        e_par = np.asarray(e_par, dtype=np.int64)
        e_len = np.asarray(e_len)
        pmj = np.zeros(n, bool)
        pmj[elem_of[is_pmj]] = True
        # Dual volumes, a cable end keeping a whole element.
        seg_sum = e_len.copy()
        np.add.at(seg_sum, e_par[e_par >= 0], e_len[e_par >= 0])
        deg = np.bincount(e_par[e_par >= 0], minlength=n) + (e_par >= 0)
        vol = area * np.where(deg <= 1, seg_sum, 0.5 * seg_sum)
        return cls(
            points=np.asarray(e_pts),
            parent=e_par,
            lengths=e_len,
            volume=vol,
            is_pmj=pmj,
            network_node=np.asarray(e_node, dtype=np.int64),
            element_of_node=elem_of,
            ventricle=np.asarray(e_vent, dtype=np.int8),
            sigma=sigma,
            area=area,
            dx=float(dx),
            name=name,
        )

    @classmethod
    def from_network(
        cls, network, dx: float = 0.1, sigma: float | None = None, area: float | None = None, name: str = "purkinje network"
    ) -> PurkinjeDomain:
        """Resample a :class:`~purkinfer.conduction.PurkinjeNetwork` (its roots are the PMJs)."""
        return cls.from_tree(
            network.points, network.parent, network.is_pmj, dx=dx, sigma=sigma, area=area, ventricle=network.ventricle, name=name
        )

    @classmethod
    def cable(
        cls, start, end, dx: float = 0.1, sigma: float | None = None, area: float | None = None, name: str = "purkinje cable"
    ) -> PurkinjeDomain:
        """A straight cable from ``start`` to ``end`` (3,) mm; the PMJ is the ``end`` element."""
        pts = np.stack([np.asarray(start, np.float64), np.asarray(end, np.float64)])
        return cls.from_tree(pts, [-1, 0], [False, True], dx=dx, sigma=sigma, area=area, name=name)


__all__ = ["DEFAULT_CALIBRATION", "PurkinjeDomain", "default_purkinje_conductivity"]
