"""Shared single-cell pacing helpers for the ionic-model tests (float64, one cell)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from purkinfer.monodomain.cells.base import CellModel


@pytest.fixture(autouse=True)
def one_thread():
    """Per-step work on one cell is tiny; intra-op threads only add synchronisation cost."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def stepper(model, compile_=False):
    """``model.step``, compiled when asked and a toolchain is available (same result eagerly)."""
    if compile_:
        try:
            f = torch.compile(model.step, dynamic=False)
            f(model.initial_state(1), torch.tensor(0.0, dtype=torch.float64), 0.01)
            return f
        except (RuntimeError, OSError, ImportError) as exc:
            warnings.warn(f"torch.compile unavailable, stepping eagerly: {exc}", stacklevel=2)
    return model.step


def pace(model, t_end, amplitude, dt=0.01, duration=1.0, state=None, compile_=False):
    """(t ms, V mV, final state) of one cell stimulated at t = 0 with ``amplitude`` µA/µF."""
    f = stepper(model, compile_)
    st = model.initial_state(1) if state is None else state
    n = round(t_end / dt)
    on = torch.tensor(amplitude, dtype=torch.float64)
    off = torch.tensor(0.0, dtype=torch.float64)
    v = torch.empty(n + 1, dtype=torch.float64)
    v[0] = st[0, 0]
    n_on = round(duration / dt)
    for k in range(n):
        st = f(st, on if k < n_on else off, dt)
        v[k + 1] = st[0, 0]
    return np.arange(n + 1) * dt, v.numpy(), st


def ap_metrics(t, v):
    """Resting potential, peak (mV), dV/dt max (mV/ms = V/s) and APD90 (ms, from max upstroke)."""
    dvdt = np.diff(v) / np.diff(t)
    ip = int(v.argmax())
    rest, peak = v[0], v.max()
    v90 = peak - 0.9 * (peak - rest)
    up = int(dvdt.argmax())
    below = np.flatnonzero(v[ip:] < v90)
    apd90 = t[ip + below[0]] - t[up] if below.size else np.nan
    return {"rest": rest, "peak": peak, "dvdt_max": dvdt.max(), "apd90": apd90}


class Passive(CellModel):
    """No ionic current: V' = i_stim (to test diffusion alone)."""

    name = "passive"
    state_names = ("V",)
    v_index = 0

    def initial_state(self, n_cells, dtype=None, device=None):
        return torch.zeros(1, n_cells, dtype=dtype or torch.float64, device=device)

    def step(self, state, i_stim, dt):
        return state + dt * i_stim
