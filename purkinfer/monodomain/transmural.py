"""Transmural heterogeneity: endo / mid / epi cells of one model family in one grid and one state.

:class:`TransmuralCellModel` is a :class:`CellModel` whose cells carry a label (0 endo, 1 mid,
2 epi); each label is stepped with its own parameter set of the same family (ToR-ORd, TT06 or
Bueno-Orovio — same state layout), on its columns of the single ``(S, n_cells)`` state tensor, so
the tissue solver sees one model. Labels come from the transmural coordinate ``tm`` (Cobiveco:
endo 1 → epi 0) with configurable fractions of the wall; the default 45 % endo, 25 % mid, 30 %
epi is the split of the ToR-ORd paper's transmural experiment as MonoAlg3D's
``mixed_endo_mid_epi`` models use it (``extra_data.c``).
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import torch

from ..errors import ConfigError, where
from .cells import cell_family, get_cell_model
from .cells.base import CellModel

LABELS = ("endo", "mid", "epi")
#: Fractions of the wall thickness from the endocardium outwards (ToR-ORd / MonoAlg3D).
DEFAULT_FRACTIONS = {"endo": 0.45, "mid": 0.25, "epi": 0.30}
#: What each family calls its mid-myocardial cell.
_MID = {"tentusscher2006": "m", "bueno_orovio": "m", "tor_ord": "mid"}


def transmural_labels(tm, fractions: dict | None = None) -> np.ndarray:
    """(n,) int8 labels (0 endo, 1 mid, 2 epi) from ``tm`` (n,) in [0, 1] (1 = endocardium).

    ``fractions``: {"endo", "mid", "epi"} -> wall fraction (summing to 1); a cell is endo when
    ``tm > 1 − f_endo``, mid when ``tm > f_epi``, else epi."""
    f = dict(DEFAULT_FRACTIONS if fractions is None else fractions)
    if set(f) != set(LABELS) or not all(np.isfinite(v) and v >= 0 for v in f.values()) or abs(sum(f.values()) - 1.0) > 1e-9:
        raise ConfigError(
            f"{where('transmural_labels', 'fractions')}: expected endo, mid, epi >= 0 summing to 1, got {fractions}"
        )
    tm = np.asarray(tm, dtype=np.float64)
    if tm.ndim != 1 or not np.isfinite(tm).all():
        raise ConfigError(f"{where('transmural_labels', 'tm')}: expected a finite (n,) coordinate")
    out = np.full(tm.shape, 2, np.int8)
    out[tm > f["epi"]] = 1
    out[tm > 1.0 - f["endo"]] = 0
    return out


class TransmuralCellModel(CellModel):
    """Endo / mid / epi cells of one family in one state tensor.

    Args:
        family: ``"tt06"``, ``"bo"`` or ``"torord"`` (aliases as :func:`get_cell_model`).
        labels: (n_cells,) ints 0 endo, 1 mid, 2 epi (see :func:`transmural_labels`).
        **overrides: parameter overrides applied to all three cell types.
    """

    independent_cells = False  # the step needs every cell's label

    def __init__(self, family: str, labels, **overrides):
        try:  # a family name, not one cell type of it ("tt06", not "tt06:epi")
            key = None if ":" in str(family) else cell_family(family)
        except ConfigError:
            key = None
        if key is None:
            raise ConfigError(
                f"{where('TransmuralCellModel', 'family')}: expected one of tt06, bo, torord "
                f"(with endo/mid/epi cell types), got {family!r}"
            )
        labels = np.asarray(labels)
        if labels.ndim != 1 or labels.size == 0 or not np.isin(labels, (0, 1, 2)).all():
            raise ConfigError(f"{where('TransmuralCellModel', 'labels')}: expected (n,) values in {{0, 1, 2}}")
        names = ("endo", _MID[key], "epi")
        self.family = key
        self.models = [get_cell_model(f"{key}:{c}", **overrides) for c in names]
        first = self.models[0]
        self.state_names = first.state_names
        self.v_index = first.v_index
        self.default_dtype = first.default_dtype
        self.name = f"{key}_transmural"
        self.labels = labels.astype(np.int8)
        self.groups = [np.flatnonzero(self.labels == k) for k in range(3)]
        self._idx: dict = {}
        # Bueno-Orovio's step is elementwise in its parameters: with per-cell parameter tensors one
        # pass steps every cell (~3x fewer ops than three gathered groups, same arithmetic).
        self._per_cell = {} if key == "bueno_orovio" else None

    @property
    def n_cells(self) -> int:
        """Number of labelled cells."""
        return len(self.labels)

    def _index(self, device):
        key = str(device)
        if key not in self._idx:
            self._idx[key] = [torch.as_tensor(g, dtype=torch.int64, device=device) for g in self.groups]
        return self._idx[key]

    def _check_n(self, n):
        if n != self.n_cells:
            raise ConfigError(f"{where(self.name, 'labels')}: the model has {self.n_cells} labelled cells, the state {n}")

    def initial_state(self, n_cells, dtype=None, device=None):
        """See :meth:`CellModel.initial_state`: each cell at its own type's resting state; ``n_cells``
        must equal the number of labels.
        """
        self._check_n(n_cells)
        dtype = dtype or self.default_dtype
        out = torch.empty(self.n_states, n_cells, dtype=dtype, device=device)
        for model, idx in zip(self.models, self._index(device)):
            if idx.numel():
                out[:, idx] = model.initial_state(idx.numel(), dtype=dtype, device=device)
        return out

    def _one_pass_model(self, like: torch.Tensor):
        key = (like.device, like.dtype)
        if key not in self._per_cell:
            labels = torch.as_tensor(self.labels.astype(np.int64), device=like.device)
            first = self.models[0].p
            values = {}
            for f in fields(first):
                v = [getattr(m.p, f.name) for m in self.models]
                values[f.name] = v[0] if len(set(v)) == 1 else torch.tensor(v, dtype=like.dtype, device=like.device)[labels]
            model = get_cell_model(f"{self.family}:endo")
            model.p = replace(first, **values)
            self._per_cell[key] = model
        return self._per_cell[key]

    def prepare(self, dt, dtype, device):
        """See :meth:`CellModel.prepare`: prepares the three cell-type models."""
        for model in self.models:
            model.prepare(dt, dtype, device)

    def step(self, state, i_stim, dt):
        """See :meth:`CellModel.step`: each label's cells are stepped with its own model (Bueno-Orovio: one
        pass over all cells with per-cell parameter tensors).
        """
        if self._per_cell is not None:
            return self._one_pass_model(state).step(state, i_stim, dt)
        out = torch.empty_like(state)
        per_cell = torch.is_tensor(i_stim) and i_stim.ndim == 1 and i_stim.numel() == state.shape[1]
        for model, idx in zip(self.models, self._index(state.device)):
            if idx.numel():
                stim = i_stim.index_select(0, idx) if per_cell else i_stim
                out[:, idx] = model.step(state.index_select(1, idx), stim, dt)
        return out


def transmural_model(family: str, grid, fractions: dict | None = None, **overrides) -> TransmuralCellModel:
    """:class:`TransmuralCellModel` for a :class:`VoxelGrid` with a ``tm`` coordinate
    (:meth:`VoxelGrid.from_heart` samples it from the Heart)."""
    if "tm" not in grid.coords:
        raise ConfigError(
            f"{where(grid.name, 'coords')}: the grid has no 'tm' coordinate (build it with "
            "VoxelGrid.from_heart, or pass labels to TransmuralCellModel)"
        )
    return TransmuralCellModel(family, transmural_labels(grid.coords["tm"], fractions), **overrides)


__all__ = ["DEFAULT_FRACTIONS", "LABELS", "TransmuralCellModel", "transmural_labels", "transmural_model"]
