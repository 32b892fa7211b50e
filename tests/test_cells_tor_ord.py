"""ToR-ORd (Tomek et al. 2019) single-cell checks against the published model behaviour.

Independent truth used here:
- the authors' own 1 Hz steady states (ToR-ORd ``getStartingState``, computed with their MATLAB
  code): one paced beat of our implementation must return to them (a fixed point of the beat map),
  and unstimulated they must be at rest;
- the published single-cell figures of Tomek et al. 2019 (eLife 8:e48890, Figs. 2–3: endocardial
  ToR-ORd at 1 Hz, RMP about −88.5 mV, peak about +35 mV, dV/dt_max about 250–350 V/s, APD90
  about 270–280 ms; epicardial APD shorter and mid-myocardial longer than endocardial).
Full beats take ~10⁵ steps and are marked slow; they use ``torch.compile`` when available.
"""

from __future__ import annotations

import pytest
import single_cell
import torch
from single_cell import ap_metrics, one_thread  # noqa: F401 (autouse fixture)

from purkinfer.errors import ConfigError
from purkinfer.monodomain.cells import ToRORd, get_cell_model
from purkinfer.monodomain.cells.tor_ord import PUBLISHED_STATES, STATE_NAMES, STIMULUS_AMPLITUDE


def pace(model, t_end, amplitude=STIMULUS_AMPLITUDE, **options):
    """One cell paced with this model's published stimulus unless told otherwise."""
    return single_cell.pace(model, t_end, amplitude, **options)


def published(celltype):
    return torch.tensor(PUBLISHED_STATES[celltype], dtype=torch.float64)[:, None]


SLOW_STATES = ("nai", "nass", "ki", "kss", "cansr", "cajsr", "CaMKt")


def test_rest_state_and_layout():
    model = ToRORd("endo")
    assert model.n_states == 43 == len(PUBLISHED_STATES["endo"])
    _, v, st = pace(model, 5.0, amplitude=0.0)
    assert torch.isfinite(st).all()
    assert -89.5 < v[-1] < -88.0  # published RMP about -88.5 mV
    assert abs(v[-1] - PUBLISHED_STATES["endo"][0]) < 0.3
    # Our 1 Hz limit cycle sits where the authors' does in the slow concentrations.
    s0 = published("endo")
    slow = [STATE_NAMES.index(k) for k in SLOW_STATES]
    assert ((st[slow] - s0[slow]).abs() / s0[slow].abs()).max() < 0.03


def test_upstroke_matches_published_figures():
    t, v, st = pace(ToRORd("endo"), 8.0)
    m = ap_metrics(t, v)
    assert 30.0 < m["peak"] < 40.0  # overshoot about +35 mV
    assert 250.0 < m["dvdt_max"] < 400.0  # V/s (= mV/ms)
    ikr = [STATE_NAMES.index(k) for k in ("ikr_c0", "ikr_c1", "ikr_c2", "ikr_o", "ikr_i")]
    assert abs(float(st[ikr].sum()) - 1.0) < 1e-12  # the Markov chain keeps total occupancy 1
    assert float(st[ikr].min()) >= 0.0


def test_subthreshold_stimulus_does_not_fire():
    _, v, _ = pace(ToRORd("endo"), 8.0, amplitude=5.0)
    assert v.max() < -60.0


def test_batch_gives_the_same_trace_as_one_cell():
    model = ToRORd("epi")
    n = 257
    st1 = model.initial_state(1)
    stn = model.initial_state(n)
    amp = torch.zeros(n, dtype=torch.float64)
    amp[::2] = STIMULUS_AMPLITUDE
    for k in range(300):
        on = k < 100
        st1 = model.step(st1, STIMULUS_AMPLITUDE if on else 0.0, 0.01)
        stn = model.step(stn, amp if on else 0.0, 0.01)
    assert torch.allclose(stn[:, ::2], st1.expand(-1, stn[:, ::2].shape[1]), rtol=1e-11, atol=1e-14)
    assert float(stn[0, 1]) < -80.0 < float(stn[0, 0])  # unstimulated neighbours stay at rest


def test_registry_and_bad_input():
    assert get_cell_model("torord:epi").celltype == "epi"
    assert get_cell_model("tor_ord:m").celltype == "mid"
    assert get_cell_model("tor_ord").name == "tor_ord_endo"
    with pytest.raises(ConfigError, match="celltype"):
        ToRORd("atrial")
    with pytest.raises(ConfigError, match="parameters"):
        ToRORd(g_Kr_typo=1.0)
    with pytest.raises(ConfigError, match="initial"):
        ToRORd(initial={"Vm": -80.0})
    assert ToRORd(initial={"V": -80.0}).initial_state(2)[0].tolist() == [-80.0, -80.0]
    assert STATE_NAMES[0] == "V" and ToRORd().v_index == 0


@pytest.mark.slow
def test_ikr_block_prolongs_the_plateau_early():
    # Within the first 150 ms the IKr-blocked cell repolarises less (larger V): a direction check
    # that exercises the Markov-chain current without a full beat.
    _, v0, _ = pace(ToRORd("endo"), 150.0, compile_=True)
    _, v1, _ = pace(ToRORd("endo", scale_IKr=0.0), 150.0, compile_=True)
    assert v1[-1] > v0[-1] + 0.5


@pytest.mark.slow
@pytest.mark.parametrize("celltype", ["endo", "epi", "mid"])
def test_one_beat_returns_to_the_authors_steady_state(celltype):
    # One beat from the authors' state: V and the slow concentrations come back to it (the fast
    # Ca-dependent fractions are judged by the diastolic Ca they follow, within 12 %).
    model = ToRORd(celltype)
    s0 = published(celltype)
    _, v, st = pace(model, 1000.0, state=s0, compile_=True)
    rel = ((st - s0).abs() / s0.abs().clamp(min=1e-3)).squeeze(1)
    slow = [STATE_NAMES.index(k) for k in SLOW_STATES]
    big = {STATE_NAMES[i]: float(rel[i]) for i in slow if rel[i] > 0.01}
    assert not big, f"slow states off the published 1 Hz limit cycle after one beat: {big}"
    ca = [STATE_NAMES.index(k) for k in ("cai", "cass")]
    assert float(rel[ca].max()) < 0.12
    assert abs(v[-1] - v[0]) < 0.2


@pytest.mark.slow
def test_endo_ap_at_1hz_matches_published_figures():
    t, v, _ = pace(ToRORd("endo"), 1000.0, compile_=True)
    m = ap_metrics(t, v)
    assert -89.5 < m["rest"] < -88.0
    assert 30.0 < m["peak"] < 40.0
    assert 250.0 < m["dvdt_max"] < 400.0
    assert 265.0 < m["apd90"] < 285.0


@pytest.mark.slow
def test_transmural_apd_ordering():
    apd = {ct: ap_metrics(*pace(ToRORd(ct), 600.0, compile_=True)[:2])["apd90"] for ct in ("endo", "epi", "mid")}
    assert apd["epi"] < apd["endo"] < apd["mid"], apd


@pytest.mark.slow
def test_dt_convergence_of_apd90():
    a = ap_metrics(*pace(ToRORd("endo"), 500.0, dt=0.01, compile_=True)[:2])
    b = ap_metrics(*pace(ToRORd("endo"), 500.0, dt=0.005, compile_=True)[:2])
    assert abs(a["apd90"] - b["apd90"]) < 1.5
    assert abs(a["peak"] - b["peak"]) < 1.5
