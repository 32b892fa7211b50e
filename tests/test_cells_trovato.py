"""Trovato et al. (2020) human Purkinje cell: single-cell checks against the published model.

Independent truth used here:
- the authors' 1 Hz steady state (the initial values shipped with their CellML model): one paced
  beat must return to it, and it is a resting (non-automatic) state without If up-regulation;
- the published single-cell figures (Trovato et al. 2020, J Mol Cell Cardiol 142:24, Fig. 2 and
  Table 2, 1 Hz, 40 µA/µF × 1 ms): RMP about −86 mV, overshoot about +25 mV, fast upstroke
  (several hundred V/s), APD90 about 300–350 ms, within the human Purkinje recordings it was
  calibrated to.
Full beats take ~10⁵ steps and are marked slow; they use ``torch.compile`` when available.
"""

from __future__ import annotations

import pytest
import single_cell
import torch
from single_cell import ap_metrics, one_thread  # noqa: F401 (autouse fixture)

from purkinfer.errors import ConfigError
from purkinfer.monodomain.cells import Trovato2020, get_cell_model
from purkinfer.monodomain.cells.trovato2020 import PUBLISHED_STATE, STATE_NAMES, STIMULUS_AMPLITUDE


def pace(model, t_end, amplitude=STIMULUS_AMPLITUDE, **options):
    """One cell paced with this model's published stimulus unless told otherwise."""
    return single_cell.pace(model, t_end, amplitude, **options)


def published():
    return torch.tensor(PUBLISHED_STATE, dtype=torch.float64)[:, None]


def test_rest_state_and_layout():
    model = Trovato2020()
    assert model.n_states == 46 == len(STATE_NAMES) == len(PUBLISHED_STATE)
    _, v, st = pace(model, 5.0, amplitude=0.0)
    assert torch.isfinite(st).all()
    assert -88.0 < v[-1] < -84.0  # published RMP about -86 mV
    assert abs(v[-1] - PUBLISHED_STATE[0]) < 0.3
    s0 = published()
    slow = [STATE_NAMES.index(k) for k in ("nai", "nasl", "ki", "ksl", "cansr", "cajsr", "cacsr", "CaMKt")]
    assert ((st[slow] - s0[slow]).abs() / s0[slow].abs()).max() < 0.03


def test_upstroke_matches_published_figures():
    t, v, _ = pace(Trovato2020(), 8.0)
    m = ap_metrics(t, v)
    assert 15.0 < m["peak"] < 35.0
    assert 250.0 < m["dvdt_max"] < 550.0


def test_batch_gives_the_same_trace_as_one_cell():
    model = Trovato2020()
    n = 129
    st1, stn = model.initial_state(1), model.initial_state(n)
    amp = torch.zeros(n, dtype=torch.float64)
    amp[1::2] = STIMULUS_AMPLITUDE
    for k in range(300):
        on = k < 100
        st1 = model.step(st1, STIMULUS_AMPLITUDE if on else 0.0, 0.01)
        stn = model.step(stn, amp if on else 0.0, 0.01)
    assert torch.allclose(stn[:, 1::2], st1.expand(-1, stn[:, 1::2].shape[1]), rtol=1e-11, atol=1e-14)
    assert float(stn[0, 0]) < -80.0 < float(stn[0, 1])


def test_registry_and_bad_input():
    assert isinstance(get_cell_model("trovato"), Trovato2020)
    with pytest.raises(ConfigError, match="cell types"):
        get_cell_model("trovato:endo")
    with pytest.raises(ConfigError, match="parameters"):
        Trovato2020(gKr=0.1)
    with pytest.raises(ConfigError, match="initial"):
        Trovato2020(initial={"Vm": -80.0})


@pytest.mark.slow
def test_one_beat_returns_to_the_authors_steady_state():
    model = Trovato2020()
    _, _, st = pace(model, 1000.0, state=published(), compile_=True)
    s0 = published()
    rel = ((st - s0).abs() / s0.abs().clamp(min=1e-3)).squeeze(1)
    big = {STATE_NAMES[i]: float(rel[i]) for i in torch.nonzero(rel > 0.02).flatten().tolist()}
    assert not big, f"states off the published 1 Hz limit cycle after one beat: {big}"


@pytest.mark.slow
def test_ap_at_1hz_matches_published_figures():
    t, v, _ = pace(Trovato2020(), 1000.0, compile_=True)
    m = ap_metrics(t, v)
    assert -88.0 < m["rest"] < -84.0
    assert 15.0 < m["peak"] < 35.0
    assert 250.0 < m["dvdt_max"] < 550.0
    assert 290.0 < m["apd90"] < 350.0
    assert v[-1] < -80.0  # repolarised and quiescent before the next stimulus


@pytest.mark.slow
def test_no_automaticity_at_baseline_but_with_if_upregulation():
    # Baseline Trovato2020 is quiescent unpaced; the paper shows automaticity once If is up-regulated.
    _, v0, _ = pace(Trovato2020(), 2000.0, amplitude=0.0, compile_=True)
    assert v0.max() < -70.0
    _, v1, _ = pace(Trovato2020(scale_If=10.0), 1000.0, amplitude=0.0, compile_=True)
    assert v1.max() > 0.0


@pytest.mark.slow
def test_dt_convergence_of_apd90():
    a = ap_metrics(*pace(Trovato2020(), 500.0, dt=0.01, compile_=True)[:2])
    b = ap_metrics(*pace(Trovato2020(), 500.0, dt=0.005, compile_=True)[:2])
    assert abs(a["apd90"] - b["apd90"]) < 1.5
    assert abs(a["peak"] - b["peak"]) < 1.5
