"""Transmural heterogeneity: labels from tm, the one-state composite model against the three
per-celltype models (exact), and APD90 of endo / mid / epi inside one coupled cable against the
single cells of each type (tests/single_cell.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from single_cell import ap_metrics, one_thread, pace  # noqa: F401 (autouse fixture)

from purkinfer.errors import ConfigError
from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, get_cell_model
from purkinfer.monodomain.stimuli import Stimulus
from purkinfer.monodomain.transmural import TransmuralCellModel, transmural_labels, transmural_model


def test_labels_follow_tm_and_fractions():
    tm = np.array([1.0, 0.9, 0.56, 0.54, 0.31, 0.29, 0.0])
    assert transmural_labels(tm).tolist() == [0, 0, 0, 1, 1, 2, 2]
    assert transmural_labels(tm, {"endo": 0.2, "mid": 0.3, "epi": 0.5}).tolist() == [0, 0, 1, 1, 2, 2, 2]
    with pytest.raises(ConfigError, match="summing"):
        transmural_labels(tm, {"endo": 0.5, "mid": 0.5, "epi": 0.5})
    with pytest.raises(ConfigError, match="no 'tm'"):
        transmural_model("tt06", VoxelGrid.box((1.0, 1.0, 1.0), 0.5))
    with pytest.raises(ConfigError, match="family"):
        TransmuralCellModel("ms", [0, 1])


@pytest.mark.parametrize("family", ["bo", "tt06", "torord"])
def test_composite_step_equals_each_celltype_model(family):
    labels = np.array([2, 0, 1, 1, 0, 2, 2, 0])
    model = TransmuralCellModel(family, labels)
    st = model.initial_state(len(labels))
    stim = torch.linspace(0.0, 40.0, len(labels), dtype=torch.float64)
    for _ in range(3):
        st = model.step(st, stim, 0.01)
    mid = {"bo": "m", "tt06": "m", "torord": "mid"}[family]
    for k, ct in enumerate(("endo", mid, "epi")):
        ref = get_cell_model(f"{family}:{ct}")
        cols = np.flatnonzero(labels == k)
        s = ref.initial_state(len(cols))
        for _ in range(3):
            s = ref.step(s, stim[cols], 0.01)
        assert torch.equal(st[:, cols], s)
    # the types really differ (else the test above could not fail)
    assert not torch.allclose(st[:, labels == 0][:, 0], st[:, labels == 2][:, 0])


def _apd_in_cable(family, dt, t_end, length, sigma, dx):
    mid = {"bo": "m", "tt06": "m", "torord": "mid"}[family]
    single = {}
    for ct in ("endo", mid, "epi"):
        t, v, _ = pace(get_cell_model(f"{family}:{ct}"), t_end, 40.0, dt=dt, duration=1.0)
        single[ct] = ap_metrics(t, v)["apd90"]
    grid = VoxelGrid.cable(length, dx)
    tm = 1.0 - grid.centres[:, 0] / length
    labels = transmural_labels(tm)
    model = TransmuralCellModel(family, labels)
    stim = Stimulus(np.arange(grid.n_cells), 0.0, 1.0, 40.0)
    centres = [int(np.round(np.flatnonzero(labels == k).mean())) for k in range(3)]
    res = MonodomainSolver(grid, model, Conductivity.isotropic(sigma), [stim], dt=dt).run(t_end, trace_cells=centres)
    t = np.arange(res.traces.shape[0] + 1) * dt
    out = {}
    for k, ct in enumerate(("endo", mid, "epi")):
        v = np.concatenate([[model.initial_state(grid.n_cells)[0, centres[k]].item()], res.traces[:, k]])
        out[ct] = ap_metrics(t, v)["apd90"]
    return out, single


def test_bueno_orovio_apd90_per_layer_in_one_cable():
    """45 mm cable, tm 1 -> 0 (20 / 11 / 14 mm endo / mid / epi), all cells paced at once:
    APD90 at the middle of each layer within 5 % of its single cell (M cell 459 ms vs 272-277)."""
    tissue, single = _apd_in_cable("bo", 0.1, 520.0, 45.0, 0.05, 1.0)
    assert single["m"] > 1.5 * single["epi"]
    for ct in single:
        assert tissue[ct] == pytest.approx(single[ct], rel=0.05)


@pytest.mark.slow
def test_tt06_apd90_per_layer_in_one_cable():
    tissue, single = _apd_in_cable("tt06", 0.02, 450.0, 45.0, 0.05, 1.0)
    assert single["m"] > 1.1 * single["epi"]
    for ct in single:
        assert tissue[ct] == pytest.approx(single[ct], rel=0.05)
