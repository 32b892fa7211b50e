"""Stimuli: regions of cells that receive a current pulse.

Units: start and duration in ms; amplitude in µA/µF (= pA/pF = mV/ms), **positive depolarises**
(the solver adds it to dV/dt). The paper's root nodes are spheres of radius 2 mm, 4 ms,
53 pA/pF (§2.6). A current density per tissue volume J (µA/mm³) converts as J / (χ·Cm), e.g. the
Niederer benchmark's 50 µA/mm³ is 50 / 1.4 = 35.71 µA/µF.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ConfigError, where
from .grid import VoxelGrid


@dataclass(frozen=True, eq=False)
class Stimulus:
    """One pulse applied to the cells ``cells`` (int64 cell numbers)."""

    cells: np.ndarray
    start: float
    duration: float
    amplitude: float
    name: str = "stimulus"

    def __post_init__(self):
        for field_ in ("start", "duration", "amplitude"):
            value = getattr(self, field_)
            if not np.isfinite(value):
                raise ConfigError(f"{where(self.name, field_)}: expected a finite number, got {value}")
        if self.duration <= 0:
            raise ConfigError(f"{where(self.name, 'duration')}: expected > 0 ms, got {self.duration}")
        if len(self.cells) == 0:
            raise ConfigError(f"{where(self.name, 'cells')}: the stimulus region contains no cell")


def sphere(
    grid: VoxelGrid,
    centre,
    radius: float,
    start: float = 0.0,
    duration: float = 4.0,
    amplitude: float = 53.0,
    name: str = "sphere",
) -> Stimulus:
    """Cells whose centres lie within ``radius`` mm of ``centre`` (3,) mm; the nearest cell if none."""
    c = np.asarray(centre, dtype=np.float64)
    if c.shape != (3,) or not np.isfinite(c).all():
        raise ConfigError(f"{where(name, 'centre')}: expected 3 finite numbers (mm), got {centre}")
    if not (radius >= 0):
        raise ConfigError(f"{where(name, 'radius')}: expected >= 0 mm, got {radius}")
    cells = grid.cells_within(c, radius)
    if cells.size == 0:
        cells = grid.nearest_cell(c[None])
    return Stimulus(np.sort(cells), float(start), float(duration), float(amplitude), name)


def spheres(
    grid: VoxelGrid, centres, start_times, radius: float = 2.0, duration: float = 4.0, amplitude: float = 53.0
) -> list[Stimulus]:
    """One sphere per root node: ``centres`` (R, 3) mm, ``start_times`` (R,) ms (paper defaults)."""
    centres = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    starts = np.broadcast_to(np.asarray(start_times, dtype=np.float64), (len(centres),))
    return [sphere(grid, c, radius, t, duration, amplitude, name=f"root[{k}]") for k, (c, t) in enumerate(zip(centres, starts))]


def his_stimulus(
    purkinje, n_cells: int = 25, start: float = 0.0, duration: float = 4.0, amplitude: float = 40.0, name: str = "his"
) -> Stimulus:
    """The paper's His pulse on a :class:`~purkinfer.monodomain.purkinje.PurkinjeDomain`: the
    ``n_cells`` elements nearest (along the tree) to its root element — for a network from
    :class:`~purkinfer.conduction.PurkinjeNetwork` the root is the junction between the LV and RV
    His points, so both bundles are stimulated alike (paper: 25 cells, 40 µA/µF, 4 ms). The
    ``cells`` are Purkinje element numbers (``purkinje_stimuli`` of the coupled solver)."""
    n = int(n_cells)
    if not (1 <= n <= purkinje.n_elements):
        raise ConfigError(f"{where(name, 'n_cells')}: expected 1..{purkinje.n_elements}, got {n_cells}")
    d = purkinje.distance_from([0])
    cells = np.sort(np.argsort(d, kind="stable")[:n])
    return Stimulus(cells.astype(np.int64), float(start), float(duration), float(amplitude), name)


def pmj_stimuli(
    purkinje, times, pmjs=None, radius: float = 1.0, duration: float = 4.0, amplitude: float = 40.0
) -> list[Stimulus]:
    """One pulse per PMJ of a Purkinje domain at ``times`` (P,) ms (scalar broadcasts; ``inf``
    skips that PMJ): the elements within ``radius`` mm (along the tree) of each terminal, i.e. the
    activation of a network's junctions at given times without simulating the network upstream.
    Defaults as the His pulse (1 mm = 10 elements at 0.1 mm, 40 µA/µF, 4 ms): a sealed cable end
    with σ ~ 1.8 S/m is a strong sink, and 3 elements for 2 ms do not excite it.
    ``pmjs``: (P,) terminal elements (default ``purkinje.pmj_elements``)."""
    term = purkinje.pmj_elements if pmjs is None else np.asarray(pmjs, dtype=np.int64).ravel()
    t = np.broadcast_to(np.asarray(times, dtype=np.float64), (len(term),))
    if not (radius >= 0):
        raise ConfigError(f"{where('pmj_stimuli', 'radius')}: expected >= 0 mm, got {radius}")
    out = []
    for k, (e, tk) in enumerate(zip(term, t)):
        if not np.isfinite(tk):
            continue
        cells = np.flatnonzero(purkinje.distance_from([int(e)]) <= radius)
        out.append(Stimulus(cells.astype(np.int64), float(tk), float(duration), float(amplitude), f"pmj[{k}]"))
    return out


def box(
    grid: VoxelGrid, lower, upper, start: float = 0.0, duration: float = 2.0, amplitude: float = 50.0, name: str = "box"
) -> Stimulus:
    """Cells whose centres lie in the axis-aligned box [lower, upper] (mm)."""
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi < lo):
        raise ConfigError(f"{where(name, 'lower/upper')}: expected two 3-vectors with lower <= upper")
    x = grid.centres
    cells = np.flatnonzero(np.all((x >= lo) & (x <= hi), axis=1))
    return Stimulus(cells, float(start), float(duration), float(amplitude), name)


class StimulusSchedule:
    """All stimuli flattened to (cell, start, end, amplitude) rows so the current at time t is one
    vectorised mask and scatter-add, however many root nodes there are."""

    def __init__(self, stimuli, n_cells: int, dtype=torch.float64, device=None):
        stimuli = list(stimuli)
        for s in stimuli:
            if s.cells.min() < 0 or s.cells.max() >= n_cells:
                raise ConfigError(f"{where(s.name, 'cells')}: cell numbers outside [0, {n_cells})")
        cells = np.concatenate([s.cells for s in stimuli]) if stimuli else np.zeros(0, np.int64)
        start = np.concatenate([np.full(len(s.cells), s.start) for s in stimuli]) if stimuli else np.zeros(0)
        end = np.concatenate([np.full(len(s.cells), s.start + s.duration) for s in stimuli]) if stimuli else np.zeros(0)
        amp = np.concatenate([np.full(len(s.cells), s.amplitude) for s in stimuli]) if stimuli else np.zeros(0)
        self.n_cells = n_cells
        self.cells = torch.as_tensor(cells, dtype=torch.int64, device=device)
        self.start = torch.as_tensor(start, dtype=dtype, device=device)
        self.end = torch.as_tensor(end, dtype=dtype, device=device)
        self.amplitude = torch.as_tensor(amp, dtype=dtype, device=device)
        self.t_first = float(start.min()) if len(start) else float("inf")
        self.t_last = float(end.max()) if len(end) else -float("inf")
        self._zero = torch.zeros(n_cells, dtype=dtype, device=device)
        # The current is piecewise constant in t: which rows are on depends only on how many of the
        # start/end times (rounded to ``dtype``, as the comparison in :meth:`current` rounds t) are
        # <= t. The last computed field is kept with that count, so a pulse of many steps costs one
        # scatter-add instead of one per step.
        np_dtype = torch.empty((), dtype=dtype).numpy().dtype
        self._np_dtype = np_dtype
        self._breaks = np.unique(np.concatenate([start, end]).astype(np_dtype))
        self._cached: tuple[int, torch.Tensor] | None = None

    def current(self, t: float) -> torch.Tensor:
        """(n_cells,) µA/µF at time ``t`` ms (start <= t < end). The tensor returned may be shared
        between calls: do not modify it in place."""
        if t < self.t_first or t >= self.t_last:
            return self._zero
        key = int(np.searchsorted(self._breaks, self._np_dtype.type(t), side="right"))
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1]
        on = (self.start <= t) & (self.end > t)
        out = torch.zeros_like(self._zero)
        out.index_add_(0, self.cells, torch.where(on, self.amplitude, 0.0))
        self._cached = (key, out)
        return out
