"""Numerical faults named: a monodomain or coupled run whose step is too large for its cell model
stops with the time, the cell (index, grid position), the variable and an estimated stable step,
and a rerun at that step runs without fault; a NaN planted in one cell's state stops the run at the
step it appears; an unstable explicit PMJ coupling is refused with its exact stable limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from purkinfer.monodomain import Conductivity, CoupledSolver, MonodomainSolver, PurkinjeDomain, VoxelGrid, box, get_cell_model
from purkinfer.monodomain.cells.bueno_orovio import BuenoOrovio
from purkinfer.monodomain.coupled import UnstableCouplingError
from purkinfer.monodomain.stimuli import Stimulus
from purkinfer.monodomain.timeloop import NumericalFault


@pytest.fixture(autouse=True)
def one_thread():
    """Small grids: intra-op threads only add OpenMP synchronisation."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


class Poisoned(BuenoOrovio):
    """Bueno-Orovio whose ``step`` call number ``at`` returns NaN in row ``row`` of cell ``cell``
    (a rate gone wrong in one cell at one step)."""

    def __init__(self, at: int, cell: int, row: str, **kw):
        super().__init__("endo", **kw)
        self.at, self.cell, self.row, self.calls = at, cell, self.state_names.index(row), 0

    def step(self, state, i_stim, dt):
        new = super().step(state, i_stim, dt)
        if self.calls == self.at:
            new[self.row, self.cell] = math.nan
        self.calls += 1
        return new


GRID = VoxelGrid.box((4.0, 2.0, 1.0), 0.5)


def _slab(dt, model=None, check_every=None):
    stim = box(GRID, (0, 0, 0), (1.0, 1.0, 1.0), start=0.0, duration=2.0, amplitude=50.0)
    return MonodomainSolver(GRID, model or get_cell_model("bo:endo"), Conductivity(0.3, 0.15, 0.15), [stim], dt=dt)


def test_too_large_a_step_is_named_and_the_estimated_step_runs():
    with pytest.raises(NumericalFault) as err:
        _slab(1.0).run(20.0)
    e = err.value
    msg = str(e)
    # the Bueno-Orovio upstroke overshoots in the stimulated corner in the step 2-3 ms
    assert (e.t0, e.t1, e.cell, e.variable) == (2.0, 3.0, 0, "V")
    assert "between t=2.000 and t=3.000 ms at cell 0 (grid index [0, 0, 0]" in msg
    assert "field 'V'" in msg and "after the ionic step" in msg
    assert abs(e.value) > 400.0 and f"V={e.value:.4g} mV" in msg
    assert 0.0 < e.stable_dt < 1.0 and e.dt == 1.0
    assert f"rerun with dt <= {e.stable_dt:.3g}"[:-1] in msg
    # the estimate is the forward-Euler bound of the stiffest rate: Bueno-Orovio's fast inward
    # current at the upstroke, |dF/dV| ~ (u_u - theta_v)/tau_fi = 12.6/ms, i.e. ~0.16 ms
    assert 0.05 < e.stable_dt < 0.25
    rerun = _slab(e.stable_dt).run(20.0, stop_when_activated=True)
    assert np.isfinite(rerun.activation_times).all()
    assert torch.isfinite(rerun.state).all()


def test_a_nan_in_one_cells_gate_stops_the_run_at_that_step():
    dt, at = 0.05, 37
    with pytest.raises(NumericalFault) as err:
        _slab(dt, Poisoned(at=at, cell=23, row="w")).run(10.0)
    e = err.value
    assert (e.cell, e.variable, e.stage) == (23, "w", "the ionic step")
    assert (e.t0, e.t1) == pytest.approx((at * dt, (at + 1) * dt))
    assert math.isnan(e.value)
    msg = str(e)
    assert f"between t={at * dt:.3f} and t={(at + 1) * dt:.3f} ms at cell 23 (grid index {GRID.ijk[23].tolist()}" in msg
    assert "field 'w'" in msg
    # the step itself is stable: the message says so instead of asking for a smaller dt
    assert e.stable_dt > dt and "not the cause" in msg


def test_a_nan_between_checks_is_not_missed():
    """With a check every 5 steps (the GPU default is 20) a NaN of an unchecked step is reported at
    the next check, in a window since the last clean check that holds the step it appeared in."""
    dt, at = 0.05, 12  # the NaN appears in step 12; the checks follow steps 4, 9, 14
    solver = _slab(dt, Poisoned(at=at, cell=3, row="s"))
    with pytest.raises(NumericalFault) as err:
        solver.run(5.0, check_every=5)
    e = err.value
    assert e.t0 <= at * dt < e.t1 == pytest.approx(15 * dt)
    # by the check, diffusion has carried the NaN to every cell: the lowest index is named
    assert e.variable == "V" and math.isnan(e.value)


def _coupled(dt, tissue=None, purkinje_model=None, **kw):
    grid = VoxelGrid.box((3.0, 3.0, 1.5), 0.5)
    dom = PurkinjeDomain.cable((1.5, 1.5, 5.0), (1.5, 1.5, 1.6), dx=0.1, sigma=1.0)
    args = {"r_pmj": 50.0, "n_pmj": 4, "coupling": "implicit", "pmj_current": "conservative"} | kw
    return CoupledSolver(
        grid,
        tissue or get_cell_model("bo:endo"),
        Conductivity.isotropic(0.2),
        dom,
        purkinje_model or get_cell_model("bo:endo"),
        dt=dt,
        purkinje_stimuli=[Stimulus(np.arange(10), 0.0, 2.0, 100.0)],
        **args,
    )


def test_coupled_too_large_a_step_is_named_and_the_estimated_step_runs():
    with pytest.raises(NumericalFault) as err:
        _coupled(1.0).run(8.0)
    e = err.value
    assert e.variable == "V" and e.t1 - e.t0 == pytest.approx(1.0)
    assert "Purkinje element" in e.place or "tissue cell" in e.place
    assert "grid index" in e.place or "mm" in e.place
    assert 0.0 < e.stable_dt < 1.0 and "rerun with dt <=" in str(e)
    rerun = _coupled(e.stable_dt).run(8.0)
    assert rerun.steps == round(8.0 / e.stable_dt)
    assert torch.isfinite(rerun.tissue_state).all() and torch.isfinite(rerun.purkinje_state).all()
    # the front runs down the cable to the junction (whose loaded terminal need not fire)
    assert np.isfinite(rerun.purkinje_activation[:-1]).all()


def test_coupled_nan_in_one_purkinje_element_stops_at_that_step():
    dt, at = 0.02, 21
    solver = _coupled(dt, purkinje_model=Poisoned(at=at, cell=17, row="v"))
    assert solver.n_tissue == 6 * 6 * 3  # the 3 x 3 x 1.5 mm tissue at 0.5 mm
    with pytest.raises(NumericalFault) as err:
        solver.run(2.0)
    e = err.value
    assert (e.cell, e.variable) == (solver.n_tissue + 17, "v")
    assert (e.t0, e.t1) == pytest.approx((at * dt, (at + 1) * dt))
    assert f"at Purkinje element 17 (at {e.place.split('(at ')[1]}" in str(e)


def test_an_unstable_explicit_coupling_gives_its_exact_limit():
    """The explicit PMJ current's stable limit is exact: just below it the solver is built, just
    above it is refused, and the refusal prints the limit."""
    with pytest.raises(UnstableCouplingError, match=r"largest stable dt is [0-9.e-]+ ms") as err:
        _coupled(0.02, r_pmj=0.5, coupling="explicit")
    probe = _coupled(1e-5, r_pmj=0.5, coupling="explicit")
    limit = probe.coupling_dt_limit()
    assert 0.0 < limit < 0.02
    assert f"{limit:.3g}"[:3] in str(err.value)
    _coupled(0.999 * limit, r_pmj=0.5, coupling="explicit")
    with pytest.raises(UnstableCouplingError):
        _coupled(1.01 * limit, r_pmj=0.5, coupling="explicit")
    semi = _coupled(1e-5, r_pmj=0.5, coupling="semi-implicit", pmj_current="monoalg3d")
    semi_limit = semi.coupling_dt_limit()
    assert semi_limit > limit  # the semi-implicit form is stable for larger steps
    if math.isfinite(semi_limit):
        _coupled(0.99 * semi_limit, r_pmj=0.5, coupling="semi-implicit", pmj_current="monoalg3d")
        with pytest.raises(UnstableCouplingError):
            _coupled(1.01 * semi_limit, r_pmj=0.5, coupling="semi-implicit", pmj_current="monoalg3d")
