"""Voltage lookup tables: the tabulated models against the same models evaluated exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from purkinfer.errors import ConfigError
from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, box
from purkinfer.monodomain.cells import get_cell_model
from purkinfer.monodomain.cells.lookup import VoltageTable

TABULATED = ["tt06:epi", "tt06:endo", "tt06:m", "tor_ord:endo", "tor_ord:epi", "tor_ord:mid"]


def test_linear_interpolation_error_bound_and_range():
    k = 5.0
    table = VoltageTable(lambda v: [torch.sigmoid(v / k), torch.exp(-v / 40.0)], "test", dv=0.05)
    v = torch.linspace(-150.0, 150.0, 10007, dtype=torch.float64)
    sig, ex = table(v)
    # |error| <= dv^2/8 max|f''|; sigmoid(v/k)'' <= 0.0962/k^2, exp(-v/40)'' = exp(-v/40)/1600.
    assert (sig - torch.sigmoid(v / k)).abs().max() <= 0.05**2 / 8 * 0.0962 / k**2 * 1.01
    assert ((ex - torch.exp(-v / 40.0)) / torch.exp(-v / 40.0)).abs().max() <= 0.05**2 / 8 / 1600 * 1.01
    out = table(torch.tensor([-200.0, 200.0, -200.01, 250.0, float("nan")], dtype=torch.float64))[0]
    assert torch.isfinite(out[:2]).all() and torch.isnan(out[2:]).all()  # never a clamped value


def test_a_non_finite_rate_is_an_error_naming_the_voltage():
    table = VoltageTable(lambda v: [1.0 / (v - 10.0)], "bad", dv=0.5)
    with pytest.raises(ConfigError, match=r"bad.*V = 10 mV"):
        table(torch.zeros(3, dtype=torch.float64))


@pytest.mark.parametrize("spec", TABULATED)
def test_one_step_matches_the_exact_model_at_every_voltage(spec):
    exact, lut = get_cell_model(spec, lookup=False), get_cell_model(spec)
    n = 3001  # off the table's nodes
    state = exact.initial_state(n)
    state[exact.v_index] = torch.linspace(-100.0, 60.0, n, dtype=torch.float64)  # across -40 and +15 mV
    a, b = exact.step(state, 0.0, 0.01), lut.step(state, 0.0, 0.01)
    assert torch.isfinite(b).all()
    rel = ((a - b).abs() / a.abs().clamp(min=1e-3)).max()
    # Smooth rates are ~1e-5; the models' own kinks (ToR-ORd's d_inf at 31.5 mV) cost one interval's
    # linear error, 1.4e-4 relative in the worst gate.
    assert rel < 5e-4


@pytest.mark.parametrize("spec", TABULATED)
def test_upstroke_and_early_plateau_match_the_exact_model(spec):
    dt = 0.01
    models = [get_cell_model(spec, lookup=False), get_cell_model(spec)]
    states = [m.initial_state(1) for m in models]
    diff = 0.0
    for k in range(round(15.0 / dt)):
        stim = 52.0 if k * dt < 1.0 else 0.0
        states = [m.step(s, stim, dt) for m, s in zip(models, states)]
        diff = max(diff, float((states[0][0] - states[1][0]).abs().max()))
    assert float(states[0][0, 0]) > 0.0  # on the plateau
    assert diff < 0.01  # mV


def test_slab_activation_times_match_the_exact_model():
    grid = VoxelGrid.box((6.0, 2.0, 1.0), 0.5)
    stim = box(grid, (0, 0, 0), (1.0, 2.0, 1.0), 0.0, 2.0, 50.0)
    times = []
    for lookup in (False, True):
        solver = MonodomainSolver(
            grid, get_cell_model("tt06:epi", lookup=lookup), Conductivity(0.13, 0.017, 0.017), [stim], dt=0.02, threshold=-20.0
        )
        times.append(solver.run(30.0, stop_when_activated=True).activation_times)
    assert np.isfinite(times[0]).all()
    assert np.abs(times[0] - times[1]).max() < 1e-3


def test_tensor_kinetic_constants_use_the_exact_model():
    # A per-cell temperature changes the tabulated functions themselves: no table then.
    t = torch.tensor([300.0, 310.0], dtype=torch.float64)
    m = get_cell_model("tt06:epi", T=t)
    state = m.initial_state(2)
    out = m.step(state, 0.0, 0.01)
    assert not m._tables and torch.isfinite(out).all()
    assert not math.isclose(float(out[0, 0]), float(out[0, 1]))
    assert torch.equal(out, get_cell_model("tt06:epi", T=t, lookup=False).step(state, 0.0, 0.01))
