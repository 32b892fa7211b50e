"""The :class:`Heart`: an immutable biventricular geometry with fields, validated on construction.

Units: positions in mm. Node-indexed fields have length N. Ventricular coordinates follow
Cobiveco: ``ab`` apex 0 -> base 1, ``rt`` in [0, 1) periodic (septum near 0.85), ``tm`` endo 1 ->
epi 0, ``tv`` 0 = LV, 1 = RV. Endocardial sets are boolean masks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType

import numpy as np
import scipy.sparse as sp

from ..errors import GeometryError, where
from .meshing import unique_edges

VECTOR_FIELDS = ("fibre", "sheet", "normal")
SCALAR_FIELDS = ("ab", "rt", "tm", "tv")
MASK_FIELDS = ("lv_endocardium", "rv_endocardium")
#: Largest tolerated deviation of a fibre/sheet/normal vector from unit length.
UNIT_TOLERANCE = 1e-3


@dataclass(frozen=True, eq=False)
class Heart:
    """Biventricular geometry.

    Attributes:
        nodes: (N, 3) float64, mm.
        fibre, sheet, normal: (N, 3) float64 unit vectors (local fibre frame).
        ab, rt, tm, tv: (N,) float64 ventricular coordinates (Cobiveco conventions).
        lv_endocardium, rv_endocardium: (N,) bool masks.
        electrodes: name -> (3,) position in mm (e.g. RA, LA, LL, RL, V1..V6).
        tetrahedra: (M, 4) int64 node indices (0-based) or None for a node cloud.
        name: short label; source: file or folder it came from (used in error messages).
        mesh_report: what the loader's mesh checks found and repaired
            (:class:`~purkinfer.geometry.mesh_checks.MeshReport`), or None when no loader checked.
    """

    nodes: np.ndarray
    fibre: np.ndarray
    sheet: np.ndarray
    normal: np.ndarray
    ab: np.ndarray
    rt: np.ndarray
    tm: np.ndarray
    tv: np.ndarray
    lv_endocardium: np.ndarray
    rv_endocardium: np.ndarray
    electrodes: Mapping[str, np.ndarray] = field(default_factory=dict)
    tetrahedra: np.ndarray | None = None
    name: str = "heart"
    source: str | None = None
    mesh_report: object | None = None

    def __post_init__(self):
        src = self.source
        nodes = _as_array(self.nodes, np.float64, src, "nodes")
        if nodes.ndim != 2 or nodes.shape[1] != 3 or len(nodes) < 4:
            raise GeometryError(f"{where(src, 'nodes')}: expected shape (N, 3), got {nodes.shape}")
        _check_finite(nodes, src, "nodes")
        n = len(nodes)
        self._set("nodes", nodes)
        for name in VECTOR_FIELDS:
            vec = _as_array(getattr(self, name), np.float64, src, name)
            if vec.shape != (n, 3):
                raise GeometryError(f"{where(src, name)}: expected shape ({n}, 3), got {vec.shape}")
            _check_finite(vec, src, name)
            norm = np.linalg.norm(vec, axis=1)
            bad = np.flatnonzero(np.abs(norm - 1.0) > UNIT_TOLERANCE)
            if bad.size:
                raise GeometryError(
                    f"{where(src, name)}: expected unit vectors; {bad.size} of {n} are not "
                    f"(e.g. node {bad[0]} has length {norm[bad[0]]:.4g})"
                )
            self._set(name, vec)
        for name in SCALAR_FIELDS:
            val = _as_array(getattr(self, name), np.float64, src, name)
            if val.shape != (n,):
                raise GeometryError(f"{where(src, name)}: expected shape ({n},), got {val.shape}")
            _check_finite(val, src, name)
            lo, hi = float(val.min()), float(val.max())
            if lo < -1e-6 or hi > 1 + 1e-6:
                raise GeometryError(f"{where(src, name)}: expected values in [0, 1], got [{lo:.4g}, {hi:.4g}]")
            self._set(name, val)
        for name in MASK_FIELDS:
            mask = np.asarray(getattr(self, name))
            if mask.shape != (n,) or mask.dtype != bool:
                raise GeometryError(f"{where(src, name)}: expected a boolean mask of shape ({n},), got {mask.dtype} {mask.shape}")
            if not mask.any():
                raise GeometryError(f"{where(src, name)}: mask is empty")
            self._set(name, _readonly(mask.copy()))
        electrodes = {}
        for key, pos in dict(self.electrodes).items():
            pos = np.asarray(pos, dtype=np.float64)
            if pos.shape != (3,) or not np.isfinite(pos).all():
                raise GeometryError(f"{where(src, 'electrodes')}: electrode {key!r} must be 3 finite numbers (mm), got {pos}")
            electrodes[str(key)] = _readonly(pos.copy())
        object.__setattr__(self, "electrodes", MappingProxyType(electrodes))
        if self.tetrahedra is not None:
            tets = np.asarray(self.tetrahedra)
            if tets.ndim != 2 or tets.shape[1] != 4 or not np.issubdtype(tets.dtype, np.integer):
                raise GeometryError(f"{where(src, 'tetrahedra')}: expected integer array (M, 4), got {tets.dtype} {tets.shape}")
            if tets.size and (tets.min() < 0 or tets.max() >= n):
                raise GeometryError(
                    f"{where(src, 'tetrahedra')}: node index out of range [0, {n}): min {tets.min()}, max {tets.max()}"
                )
            self._set("tetrahedra", _readonly(tets.astype(np.int64)))

    def _set(self, name, value):
        object.__setattr__(self, name, _readonly(value) if isinstance(value, np.ndarray) else value)

    def __getstate__(self):
        """Pickle state (a Dask worker receives hearts this way): the fields and cached data."""
        return dict(self.__dict__, electrodes=dict(self.electrodes))

    def __setstate__(self, state):
        fields = {f.name for f in dataclasses.fields(self)}
        for key, value in state.items():
            if key in fields and isinstance(value, np.ndarray):
                value = _readonly(value)
            object.__setattr__(self, key, value)
        object.__setattr__(self, "electrodes", MappingProxyType(dict(state["electrodes"])))

    # ------------------------------------------------------------------ basic sizes
    @property
    def n_nodes(self) -> int:
        """Number of nodes N."""
        return len(self.nodes)

    @property
    def n_tetrahedra(self) -> int:
        """Number of tetrahedra M (0 for a node cloud)."""
        return 0 if self.tetrahedra is None else len(self.tetrahedra)

    @property
    def endocardium(self) -> np.ndarray:
        """(N,) bool: LV or RV endocardium."""
        return self.lv_endocardium | self.rv_endocardium

    def replace(self, **changes) -> Heart:
        """A new validated Heart with some fields replaced (cached data is not carried over)."""
        return dataclasses.replace(self, **changes)

    def electrode_positions(self, names) -> np.ndarray:
        """(E, 3) positions (mm) of the named electrodes, in the order given."""
        missing = [name for name in names if name not in self.electrodes]
        if missing:
            raise GeometryError(f"{where(self.source, 'electrodes')}: missing {missing}; have {sorted(self.electrodes)}")
        return np.stack([self.electrodes[name] for name in names])

    # ------------------------------------------------------------------ cached derived data
    def _require_tetrahedra(self, what: str) -> np.ndarray:
        if self.tetrahedra is None:
            raise GeometryError(
                f"{where(self.source, 'tetrahedra')}: {what} needs a tetrahedral mesh and this heart is a "
                "node cloud; tetrahedralise it first (purkinfer.geometry.meshing)"
            )
        return self.tetrahedra

    @cached_property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique undirected mesh edges with ``i < j``, sorted."""
        tets = self._require_tetrahedra("edges")
        return _readonly(unique_edges(tets))

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(E,) mm."""
        e = self.edges
        return _readonly(np.linalg.norm(self.nodes[e[:, 1]] - self.nodes[e[:, 0]], axis=1))

    @cached_property
    def tetrahedron_volumes(self) -> np.ndarray:
        """(M,) unsigned tetrahedron volumes, mm³."""
        tets = self._require_tetrahedra("tetrahedron volumes")
        x = self.nodes[tets]
        d = np.einsum("mij,mj->mi", np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])[:, None, :], x[:, 3] - x[:, 0])[:, 0]
        return _readonly(np.abs(d) / 6.0)

    @cached_property
    def node_volumes(self) -> np.ndarray:
        """(N,) lumped volumes (a quarter of each incident tetrahedron), mm³."""
        tets = self._require_tetrahedra("node volumes")
        vol = np.zeros(self.n_nodes)
        np.add.at(vol, tets.ravel(), np.repeat(self.tetrahedron_volumes / 4.0, 4))
        return _readonly(vol)

    @property
    def volume_ml(self) -> float:
        """Myocardial volume in ml (= cm³)."""
        return float(self.tetrahedron_volumes.sum() / 1000.0)

    def endocardial_graph(self, ventricle: str) -> sp.csr_matrix:
        """Symmetric (N, N) CSR graph of mesh edges with both ends on one endocardium.

        ``ventricle`` is ``"lv"`` or ``"rv"``; weights are edge lengths in mm. Cached per ventricle.
        """
        key = {"lv": "lv_endocardium", "rv": "rv_endocardium"}.get(str(ventricle).lower())
        if key is None:
            raise GeometryError(f"{where(self.source, 'ventricle')}: expected 'lv' or 'rv', got {ventricle!r}")
        cache = self.__dict__.setdefault("_endo_graphs", {})
        if key not in cache:
            mask = getattr(self, key)
            e = self.edges
            keep = mask[e[:, 0]] & mask[e[:, 1]]
            i, j, w = e[keep, 0], e[keep, 1], self.edge_lengths[keep]
            n = self.n_nodes
            cache[key] = sp.coo_matrix(
                (np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)
            ).tocsr()
        return cache[key]


def _as_array(value, dtype, source, name) -> np.ndarray:
    try:
        return np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{where(source, name)}: expected numbers ({exc})") from None


def _check_finite(arr, source, name):
    bad = ~np.isfinite(arr)
    if bad.any():
        first = np.argwhere(bad)[0][0]
        raise GeometryError(f"{where(source, name)}: contains NaN or inf (first at node {first})")


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr
