"""Voxel grids for the monodomain: hexahedral finite volumes on a regular lattice (MonoAlg3D style).

Why finite volumes on cubes: it is the paper's discretisation (MonoAlg3D, §2.6), the one whose
Niederer-benchmark reference values and conductivity calibrations (Table A1) we compare against,
and a regular lattice makes the operator assembly a handful of vectorised index shifts.

A :class:`VoxelGrid` is a set of active cubes of edge ``dx`` (mm) on a lattice of shape
``(nx, ny, nz)``; each active cube is one control volume ("cell") with its centre, fibre frame,
an endocardial-layer flag and optional ventricular coordinates. Cells are numbered in C order of
their lattice index (x slowest), which keeps the sparse operator banded.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from ..errors import GeometryError, where


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """Active cubes of a regular lattice.

    Attributes:
        shape: lattice shape ``(nx, ny, nz)``.
        dx: cube edge, mm.
        origin: (3,) mm, the lower corner of lattice cube (0, 0, 0).
        ijk: (n, 3) int64 lattice indices of the active cubes (C order).
        fibre, sheet, normal: (n, 3) float64 unit vectors of the local conductivity frame.
        endocardium: (n,) bool, the fast endocardial layer.
        coords: name -> (n,) float64 (e.g. ventricular coordinates ab/rt/tm/tv sampled from a Heart).
        name: label used in error messages.
        endo_scale: optional (n,) positive factors multiplying the conductivity's ``endo_factor`` on
            the endocardial cells (a layer whose speed varies by region; None = 1 everywhere).
    """

    shape: tuple[int, int, int]
    dx: float
    origin: np.ndarray
    ijk: np.ndarray
    fibre: np.ndarray
    sheet: np.ndarray
    normal: np.ndarray
    endocardium: np.ndarray
    coords: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = "grid"
    endo_scale: np.ndarray | None = None

    def __post_init__(self):
        src = self.name
        if not (np.isfinite(self.dx) and self.dx > 0):
            raise GeometryError(f"{where(src, 'dx')}: expected a positive cube edge in mm, got {self.dx}")
        n = len(self.ijk)
        if n == 0:
            raise GeometryError(f"{where(src, 'ijk')}: the grid has no active cells")
        for name in ("fibre", "sheet", "normal"):
            vec = np.asarray(getattr(self, name), dtype=np.float64)
            if vec.shape != (n, 3) or not np.isfinite(vec).all():
                raise GeometryError(f"{where(src, name)}: expected finite ({n}, 3), got {vec.shape}")
            norm = np.linalg.norm(vec, axis=1)
            if np.abs(norm - 1).max() > 1e-3:
                raise GeometryError(f"{where(src, name)}: expected unit vectors (max |len-1| {np.abs(norm - 1).max():.3g})")
        if np.asarray(self.endocardium).shape != (n,):
            raise GeometryError(f"{where(src, 'endocardium')}: expected a ({n},) bool mask")
        if self.endo_scale is not None:
            e = np.asarray(self.endo_scale, dtype=np.float64)
            if e.shape != (n,) or not (np.isfinite(e).all() and (e > 0).all()):
                raise GeometryError(f"{where(src, 'endo_scale')}: expected ({n},) positive finite factors")

    # ---------------------------------------------------------------- sizes and positions
    @property
    def n_cells(self) -> int:
        """Number of active cells n."""
        return len(self.ijk)

    @property
    def cell_volume(self) -> float:
        """mm³."""
        return self.dx**3

    @cached_property
    def centres(self) -> np.ndarray:
        """(n, 3) cube centres, mm."""
        return self.origin[None, :] + (self.ijk + 0.5) * self.dx

    @cached_property
    def lattice_index(self) -> np.ndarray:
        """(nx, ny, nz) int64: cell number of each lattice cube, -1 where inactive."""
        lut = -np.ones(self.shape, dtype=np.int64)
        lut[tuple(self.ijk.T)] = np.arange(self.n_cells)
        return lut

    def neighbour(self, offset) -> np.ndarray:
        """(n,) int64 cell number of the neighbour at lattice ``offset`` (3 ints), -1 where absent."""
        off = np.asarray(offset, dtype=np.int64)
        q = self.ijk + off[None, :]
        ok = np.all((q >= 0) & (q < np.asarray(self.shape)[None, :]), axis=1)
        out = -np.ones(self.n_cells, dtype=np.int64)
        out[ok] = self.lattice_index[tuple(q[ok].T)]
        return out

    def nearest_cell(self, points) -> np.ndarray:
        """(P,) cell numbers of the active cells whose centres are nearest to ``points`` (P, 3) mm."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        return self._tree.query(pts)[1].astype(np.int64)

    def nearest_cells(self, point, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(distances (k,) mm, cell numbers (k,) int64) of the ``k`` cells whose centres are
        nearest to ``point`` (3,) mm, nearest first (k is capped at the number of cells)."""
        k = max(1, min(int(k), self.n_cells))
        d, i = self._tree.query(np.asarray(point, dtype=np.float64), k=k)
        return np.atleast_1d(d), np.atleast_1d(i).astype(np.int64)

    def cells_within(self, point, radius: float) -> np.ndarray:
        """Sorted cell numbers whose centres lie within ``radius`` mm of ``point`` (3,) mm."""
        return np.sort(np.asarray(self._tree.query_ball_point(np.asarray(point, np.float64), radius), dtype=np.int64))

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.centres)

    # ---------------------------------------------------------------- constructors
    @classmethod
    def box(
        cls, size, dx: float, fibre=(1.0, 0.0, 0.0), sheet=(0.0, 1.0, 0.0), origin=(0.0, 0.0, 0.0), name: str = "box"
    ) -> VoxelGrid:
        """A full cuboid of ``size`` (3,) mm cut into cubes of edge ``dx`` mm (sizes rounded to a
        whole number of cubes), with a uniform fibre frame (normal = fibre × sheet)."""
        size = np.asarray(size, dtype=np.float64)
        if size.shape != (3,) or not np.all(size > 0):
            raise GeometryError(f"{where(name, 'size')}: expected 3 positive lengths in mm, got {size}")
        if not (np.isfinite(dx) and dx > 0):
            raise GeometryError(f"{where(name, 'dx')}: expected a positive cube edge in mm, got {dx}")
        shape = tuple(int(max(1, round(s / dx))) for s in size)
        ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
        f, s, nrm = _frame(fibre, sheet, name)
        n = len(ijk)
        return cls(
            shape=shape,
            dx=float(dx),
            origin=np.asarray(origin, dtype=np.float64),
            ijk=ijk,
            fibre=np.tile(f, (n, 1)),
            sheet=np.tile(s, (n, 1)),
            normal=np.tile(nrm, (n, 1)),
            endocardium=np.zeros(n, dtype=bool),
            name=name,
        )

    @classmethod
    def cable(cls, length: float, dx: float, name: str = "cable") -> VoxelGrid:
        """A 1D cable of cubes along x (one cube cross-section), fibres along x."""
        return cls.box((length, dx, dx), dx, name=name)

    @classmethod
    def from_heart(cls, heart, dx: float, endo_thickness: float | None = None, name: str | None = None) -> VoxelGrid:
        """Voxelise a :class:`purkinfer.geometry.Heart` at cube edge ``dx`` (mm).

        A cube is active when its centre lies inside a tetrahedron of the heart (the tetrahedra
        are rasterised one lattice box at a time: each tests only the cube centres of its own
        bounding box), or, for a node cloud without tetrahedra, within
        ``0.75·max(dx, median node spacing)`` of a node. Fibre frame and ventricular coordinates
        are taken from the nearest heart node (the fibre frame is re-orthonormalised).

        Fast endocardial layer: with tetrahedra, the active cubes on the grid's boundary (a face
        neighbour inactive) whose nearest boundary node of the mesh is endocardial — one element
        thick, as in the paper — plus, when ``endo_thickness`` (mm) exceeds ``dx``, the cubes
        within ``endo_thickness − dx`` of those. Without tetrahedra: cubes within
        ``endo_thickness`` (default ``dx``) of an endocardial node.
        """
        name = name or f"{heart.name}@{dx}mm"
        if not (np.isfinite(dx) and dx > 0):
            raise GeometryError(f"{where(name, 'dx')}: expected a positive cube edge in mm, got {dx}")
        nodes = np.asarray(heart.nodes, dtype=np.float64)
        lo = nodes.min(0) - dx
        hi = nodes.max(0) + dx
        shape = tuple(int(v) for v in np.ceil((hi - lo) / dx))
        tree = cKDTree(nodes)
        tets = heart.tetrahedra
        if tets is not None:
            keys = _rasterise_tetrahedra(nodes, np.asarray(tets, dtype=np.int64), lo, float(dx), shape)
            ijk = np.stack(np.unravel_index(keys, shape), 1).astype(np.int64)
        else:
            ijk = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
            centres = lo[None, :] + (ijk + 0.5) * dx
            spacing = np.median(tree.query(nodes, k=2)[0][:, 1])
            ijk = ijk[tree.query(centres)[0] <= 0.75 * max(dx, spacing)]
        if len(ijk) == 0:
            raise GeometryError(f"{where(name, 'dx')}: no cube centre falls inside the heart at dx={dx} mm")
        centres = lo[None, :] + (ijk + 0.5) * dx
        nearest = tree.query(centres)[1]
        fibre = _unit_rows(heart.fibre[nearest])
        sheet = heart.sheet[nearest] - np.sum(heart.sheet[nearest] * fibre, 1, keepdims=True) * fibre
        sheet = _unit_rows(sheet)
        normal = np.cross(fibre, sheet)
        endo_mask = np.asarray(heart.endocardium, bool)
        if tets is not None:
            endo = _endocardial_layer(ijk, shape, centres, nodes, np.asarray(tets, np.int64), endo_mask)
            if endo_thickness is not None and endo_thickness > dx * (1 + 1e-9) and endo.any():
                endo = cKDTree(centres[endo]).query(centres)[0] <= endo_thickness - dx + 1e-9
        else:
            thick = dx if endo_thickness is None else float(endo_thickness)
            endo = cKDTree(nodes[endo_mask]).query(centres)[0] <= thick
        coords = {k: np.asarray(getattr(heart, k))[nearest] for k in ("ab", "rt", "tm", "tv")}
        return cls(
            shape=shape,
            dx=float(dx),
            origin=lo,
            ijk=ijk,
            fibre=fibre,
            sheet=sheet,
            normal=normal,
            endocardium=endo,
            coords=coords,
            name=name,
        )


def _rasterise_tetrahedra(nodes, tets, lo, dx, shape, batch: int = 4_000_000) -> np.ndarray:
    """Sorted unique raveled lattice indices of the cube centres inside at least one tetrahedron."""
    x = nodes[tets]  # (M, 4, 3)
    edges = np.transpose(x[:, 1:] - x[:, :1], (0, 2, 1))  # (M, 3, 3), columns = edge vectors
    det = np.linalg.det(edges)
    ok = np.abs(det) > 1e-12 * np.abs(edges).max() ** 3
    x, edges = x[ok], edges[ok]
    tinv = np.linalg.inv(edges)
    top = np.asarray(shape) - 1
    first = np.clip(np.ceil((x.min(1) - lo) / dx - 0.5 - 1e-9).astype(np.int64), 0, top)
    last = np.clip(np.floor((x.max(1) - lo) / dx - 0.5 + 1e-9).astype(np.int64), 0, top)
    ext = np.maximum(last - first + 1, 0)
    count = ext.prod(1)
    keep = np.flatnonzero(count > 0)
    out = []
    cum = np.cumsum(count[keep])
    start = 0
    while start < len(keep):
        stop = int(np.searchsorted(cum, (cum[start - 1] if start else 0) + batch, side="right"))
        stop = max(stop, start + 1)
        tid = keep[start:stop]
        reps = count[tid]
        t = np.repeat(tid, reps)
        local = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
        ey, ez = ext[t, 1], ext[t, 2]
        ijk = first[t] + np.stack([local // (ey * ez), (local // ez) % ey, local % ez], 1)
        rel = lo + (ijk + 0.5) * dx - x[t, 0]
        lam = np.einsum("pij,pj->pi", tinv[t], rel)
        hit = (lam >= -1e-9).all(1) & (lam.sum(1) <= 1 + 1e-9)
        out.append(np.ravel_multi_index(ijk[hit].T, shape))
        start = stop
    return np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)


def _endocardial_layer(ijk, shape, centres, nodes, tets, endo_mask) -> np.ndarray:
    """(n,) bool: boundary cubes whose nearest boundary node of the tetrahedral mesh is endocardial."""
    lut = -np.ones(shape, dtype=np.int64)
    lut[tuple(ijk.T)] = np.arange(len(ijk))
    boundary = np.zeros(len(ijk), bool)
    for a in range(3):
        for step in (-1, 1):
            q = ijk.copy()
            q[:, a] += step
            out = (q[:, a] < 0) | (q[:, a] >= shape[a])
            nb = np.full(len(ijk), -1, np.int64)
            nb[~out] = lut[tuple(q[~out].T)]
            boundary |= nb < 0
    faces = np.sort(np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]]), axis=1)
    uniq, counts = np.unique(faces, axis=0, return_counts=True)
    surface = np.unique(uniq[counts == 1])
    layer = np.zeros(len(ijk), bool)
    if surface.size == 0 or not endo_mask[surface].any():
        return layer
    near = surface[cKDTree(nodes[surface]).query(centres[boundary])[1]]
    layer[np.flatnonzero(boundary)[endo_mask[near]]] = True
    return layer


def _frame(fibre, sheet, name):
    f = np.asarray(fibre, dtype=np.float64)
    s = np.asarray(sheet, dtype=np.float64)
    if f.shape != (3,) or s.shape != (3,) or np.linalg.norm(f) == 0:
        raise GeometryError(f"{where(name, 'fibre')}: expected two 3-vectors for fibre and sheet")
    f = f / np.linalg.norm(f)
    s = s - s.dot(f) * f
    if np.linalg.norm(s) < 1e-9:
        raise GeometryError(f"{where(name, 'sheet')}: sheet must not be parallel to the fibre")
    s = s / np.linalg.norm(s)
    return f, s, np.cross(f, s)


def _unit_rows(v):
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    norm[norm < 1e-12] = 1.0
    return v / norm
