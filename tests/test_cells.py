"""Single-cell checks of the ionic models against published figures and a second implementation
(the model written independently in myokit's .mmt language, integrated with LSODA)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from purkinfer.errors import ConfigError, SimulationError
from purkinfer.monodomain.cells import get_cell_model
from purkinfer.monodomain.cells.tentusscher2006 import BENCHMARK_INITIAL


def paced(spec, amplitude, t_end, dt=0.01, duration=1.0, state=None):
    """(t, V) of one cell stimulated at t = 0 for ``duration`` ms."""
    model = get_cell_model(spec)
    st = model.initial_state(1) if state is None else state
    n = round(t_end / dt)
    on = torch.tensor([amplitude], dtype=torch.float64)
    off = torch.zeros(1, dtype=torch.float64)
    v = np.empty(n + 1)
    v[0] = float(st[model.v_index, 0])
    for k in range(n):
        st = model.step(st, on if k * dt < duration else off, dt)
        v[k + 1] = float(st[model.v_index, 0])
    return np.arange(n + 1) * dt, v, st


def ap_metrics(t, v):
    dvdt = np.diff(v) / np.diff(t)
    peak = v.max()
    ip = int(v.argmax())
    rest = v[0]
    v90 = peak - 0.9 * (peak - rest)
    up = int(dvdt.argmax())
    below = np.flatnonzero(v[ip:] < v90)
    apd90 = t[ip + below[0]] - t[up] if below.size else np.nan
    return {"rest": rest, "peak": peak, "dvdt_max": dvdt.max(), "apd90": apd90}


# ------------------------------------------------------------------ TT06 (published figures)
def test_tt06_rest_is_stable_at_the_benchmark_state():
    _t, v, _ = paced("tt06:epi", 0.0, 10.0)
    assert np.abs(v - BENCHMARK_INITIAL["V"]).max() < 0.2  # resting potential about -85.2 mV


def test_tt06_upstroke_matches_published_figures():
    # ten Tusscher & Panfilov 2006 (epi, 1 Hz): overshoot about +35..+40 mV, dV/dt_max about 300-400 V/s.
    t, v, _ = paced("tt06:epi", 52.0, 12.0)
    m = ap_metrics(t, v)
    assert 30.0 < m["peak"] < 45.0
    assert 250.0 < m["dvdt_max"] < 450.0


@pytest.mark.slow
def test_tt06_apd90_at_1hz():
    # Published epicardial APD90 at BCL 1000 ms is about 300 ms.
    t, v, _ = paced("tt06:epi", 52.0, 600.0)
    assert 270.0 < ap_metrics(t, v)["apd90"] < 320.0


@pytest.mark.slow
def test_tt06_against_torchcor_implementation():
    """TorchCor's TT06 (openCARP-derived, lookup tables) as an independent implementation."""
    tc = pytest.importorskip("torchcor.ionic")
    dt = 0.01
    ionic = tc.TenTusscherPanfilov(dt=dt, cell_type="EPI", dtype=torch.float64)
    v = ionic.initialize(1)
    trace = [float(v[0])]
    for k in range(round(600 / dt)):
        v = v + dt * (ionic.differentiate(v) + (52.0 if k * dt < 1.0 else 0.0))
        trace.append(float(v[0]))
    ref = ap_metrics(np.arange(len(trace)) * dt, np.array(trace))
    # Start ours from TorchCor's initial voltage region: both from their own resting states.
    t, vv, _ = paced("tt06:epi", 52.0, 600.0)
    ours = ap_metrics(t, vv)
    assert abs(ours["peak"] - ref["peak"]) < 5.0
    assert abs(ours["apd90"] - ref["apd90"]) < 0.06 * ref["apd90"]


# ------------------------------------------------------------------ Bueno-Orovio vs myokit/LSODA
BO_MMT = """[[model]]
name: bueno_orovio_epi_test
membrane.u = 0
cell.v = 1
cell.w = 1
cell.s = 0

[engine]
time = 0 bind time
pace = 0 bind pace

[cell]
uo = 0
uu = 1.55
tv = 0.3
tw = 0.13
tvm = 0.006
to = 0.006
tv1m = 60
tv2m = 1150
tvp = 1.4506
tw1m = 60
tw2m = 15
kwm = 65
uwm = 0.03
twp = 200
tfi = 0.11
to1 = 400
to2 = 6
tso1 = 30.0181
tso2 = 0.9957
kso = 2.0458
uso = 0.65
ts1 = 2.7342
ts2 = 16
ks = 2.0994
us = 0.9087
tsi = 1.8875
twinf = 0.07
winfstar = 0.94
u = membrane.u
Hv = if(u >= tv, 1, 0)
Hw = if(u >= tw, 1, 0)
Ho = if(u >= to, 1, 0)
Hvm = if(u >= tvm, 1, 0)
tauvm = (1 - Hvm) * tv1m + Hvm * tv2m
tauwm = tw1m + (tw2m - tw1m) / (1 + exp(-2 * kwm * (u - uwm)))
tauso = tso1 + (tso2 - tso1) / (1 + exp(-2 * kso * (u - uso)))
taus = (1 - Hw) * ts1 + Hw * ts2
tauo = (1 - Ho) * to1 + Ho * to2
vinf = if(u < tvm, 1, 0)
winf = (1 - Ho) * (1 - u / twinf) + Ho * winfstar
jfi = -v * Hv * (u - tv) * (uu - u) / tfi
jso = (u - uo) * (1 - Hw) / tauo + Hw / tauso
jsi = -Hw * w * s / tsi
dot(v) = (1 - Hv) * (vinf - v) / tauvm - Hv * v / tvp
dot(w) = (1 - Hw) * (winf - w) / tauwm - Hw * w / twp
dot(s) = (1 / (1 + exp(-2 * ks * (u - us))) - s) / taus

[membrane]
stim = engine.pace * 0.5
dot(u) = -(cell.jfi + cell.jso + cell.jsi) + stim
"""


def _myokit_bo(t_end):
    myokit = pytest.importorskip("myokit")
    from scipy.integrate import solve_ivp

    model = myokit.parse_model(BO_MMT)

    def rhs(t, y):
        return model.evaluate_derivatives(list(y), inputs={"pace": 1.0 if t < 1.0 else 0.0, "time": t})

    y0 = model.initial_values(as_floats=True)
    a = solve_ivp(rhs, (0, 1.0), y0, method="LSODA", max_step=0.01, rtol=1e-8, atol=1e-10)
    b = solve_ivp(rhs, (1.0, t_end), a.y[:, -1], method="LSODA", max_step=0.5, rtol=1e-8, atol=1e-10, dense_output=True)
    t = np.arange(0.0, t_end, 0.01)
    u = np.where(t < 1.0, np.interp(t, a.t, a.y[0]), b.sol(np.maximum(t, 1.0))[0])
    return t, 85.7 * u - 84.0


def test_bueno_orovio_upstroke_against_myokit():
    t_ref, v_ref = _myokit_bo(40.0)
    t, v, _ = paced("bo:epi", 0.5 * 85.7, 40.0)
    assert abs(v.max() - v_ref.max()) < 1.0
    assert abs(t[v.argmax()] - t_ref[v_ref.argmax()]) < 0.3
    assert abs(np.interp(30.0, t, v) - np.interp(30.0, t_ref, v_ref)) < 1.5


@pytest.mark.slow
def test_bueno_orovio_apd_against_myokit():
    t_ref, v_ref = _myokit_bo(450.0)
    t, v, _ = paced("bo:epi", 0.5 * 85.7, 450.0)
    ref, ours = ap_metrics(t_ref, v_ref), ap_metrics(t, v)
    assert abs(ours["apd90"] - ref["apd90"]) < 0.01 * ref["apd90"]
    # Bueno-Orovio 2008: epicardial APD90 at 1 Hz about 270 ms.
    assert 250.0 < ours["apd90"] < 290.0


@pytest.mark.slow
def test_bueno_orovio_cell_types_differ_as_published():
    # Endocardial and M cells have longer APs than epicardial ones (BO 2008, Fig. 4): compare V
    # at 250 ms, where the epicardial AP is repolarising and the others are still on the plateau.
    v250 = {}
    for ct in ("epi", "endo", "m"):
        t, v, _ = paced(f"bo:{ct}", 0.5 * 85.7, 260.0, dt=0.02)
        v250[ct] = np.interp(250.0, t, v)
    assert v250["m"] > v250["epi"] and v250["endo"] > v250["epi"]


# ------------------------------------------------------------------ Mitchell-Schaeffer
def test_mitchell_schaeffer_against_scipy_reference():
    """MS 2003 equations integrated independently by LSODA; the AP duration is also bounded below
    by the paper's estimate τ_close·ln(τ_out/(4τ_in)) (h must decay to 4τ_in/τ_out first)."""
    from scipy.integrate import solve_ivp

    p = get_cell_model("ms").p
    amp = 50.0 / (p.v_peak - p.v_rest)

    def rhs(t, y):
        v, h = y
        dv = h * v * v * (1 - v) / p.tau_in - v / p.tau_out + (amp if t < 1.0 else 0.0)
        dh = (1 - h) / p.tau_open if v < p.v_gate else -h / p.tau_close
        return [dv, dh]

    a = solve_ivp(rhs, (0, 1.0), [0.0, 1.0], method="LSODA", max_step=0.01, rtol=1e-9, atol=1e-12)
    b = solve_ivp(rhs, (1.0, 500.0), a.y[:, -1], method="LSODA", max_step=0.2, rtol=1e-9, atol=1e-12, dense_output=True)
    tr = np.arange(1.0, 500.0, 0.01)
    vr = b.sol(tr)[0]
    t, v, _ = paced("ms", 50.0, 500.0, dt=0.01)
    vn = (v - p.v_rest) / (p.v_peak - p.v_rest)

    def duration(tt, vv):
        above = np.flatnonzero(vv > p.v_gate)
        return tt[above[-1]] - tt[above[0]]

    ref = duration(tr, vr)
    assert abs(duration(t, vn) - ref) < 0.01 * ref
    assert abs(vn.max() - vr.max()) < 0.01
    assert ref > p.tau_close * np.log(p.tau_out / (4 * p.tau_in))


# ------------------------------------------------------------------ interface and errors
@pytest.mark.parametrize("spec", ["ms", "bo:epi", "bo:endo", "bo:m", "tt06:epi", "tt06:endo", "tt06:m"])
def test_common_interface(spec):
    m = get_cell_model(spec)
    s = m.initial_state(7)
    assert s.shape == (m.n_states, 7)
    out = m.step(s, torch.zeros(7, dtype=s.dtype), 0.01)
    assert out.shape == s.shape and torch.isfinite(out).all()
    assert m.state_names[m.v_index] == "V"


def test_unknown_model_and_celltype_raise():
    with pytest.raises(ConfigError, match="unknown"):
        get_cell_model("nope")
    with pytest.raises(ConfigError, match="celltype"):
        get_cell_model("tt06:purkinje")
    with pytest.raises(ConfigError, match="no cell types"):
        get_cell_model("ms:epi")


def test_nan_state_is_reported_with_state_and_cell():
    m = get_cell_model("tt06:epi")
    s = m.initial_state(5)
    s[m.state_index("Cai"), 3] = float("nan")
    with pytest.raises(SimulationError, match="'Cai' of cell 3"):
        m.check_state(s)
