"""The paper's DTW (hand-worked values, a second implementation), PCC/RMSE against numpy, the
Discrepancy registry and weighted sums."""

import math

import numpy as np
import pytest
import torch

from purkinfer.discrepancy import (
    Discrepancy,
    available_discrepancies,
    make_discrepancy,
    mean_pcc,
    paper_dtw,
    paper_dtw_leads,
    pcc_per_lead,
    qrs_duration_difference,
    rmse,
    rmse_per_lead,
    small_c_for,
    soft_dtw,
)
from purkinfer.errors import ConfigError, ECGError
from purkinfer.signals import ECG

EIGHT = ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6")


# --------------------------------------------------------------------------- paper DTW
def reference_paper_dtw(x, y, small_c, band=True, max_slope=1.5, w_max=10.0):
    """A second, dictionary-based implementation of the step pattern in paper_dtw's docstring."""
    n, m = len(x), len(y)
    allowed = {}
    for i in range(n):
        if band:
            s_max = max_slope * (m - 1) / (n - 2)
            s_min = (m - 2) / ((n - 1) * max_slope)
            lo = int(np.clip(math.floor(round(s_min * i, 2)), 0, m))
            hi = int(np.clip(math.ceil(round(s_max * i + 1, 2)), 0, m))
        else:
            lo, hi = 0, m
        for j in range(lo, hi):
            allowed[i, j] = True

    def c(i, j):
        if not allowed.get((i, j)):
            return math.inf
        return (x[i] - y[j]) ** 2 * (1 + w_max * abs(i - j) / max(1, i + j)) + 10 * small_c * abs(i - j)

    acc = {(0, 0): c(0, 0)}
    if not band:
        for j in range(1, m):
            acc[0, j] = acc[0, j - 1] + c(0, j)
        for i in range(1, n):
            acc[i, 0] = acc[i - 1, 0] + c(i, 0)
    a = lambda i, j: acc.get((i, j), math.inf)
    for i in range(1, n):
        for j in range(1, m):
            if not allowed.get((i, j)):
                continue
            acc[i, j] = min(
                a(i - 1, j - 3) + 2 * c(i, j - 2) + c(i, j - 1) + c(i, j),
                a(i - 1, j - 2) + 2 * c(i, j - 1) + c(i, j),
                a(i - 1, j - 1) + 2 * c(i, j),
                a(i - 2, j - 1) + 2 * c(i - 1, j) + c(i, j),
                a(i - 3, j - 1) + 2 * c(i - 2, j) + c(i - 1, j) + c(i, j),
            )
    return a(n - 1, m - 1) / (n + m)


def test_paper_dtw_hand_worked_values():
    # x = [0, 1, 2, 3] (N = 4), y = [0, 1, 3] (M = 3), small_c = 0.
    # Band: s_max = 1.5·2/2 = 1.5, s_min = 1/(3·1.5) = 0.222: rows 1..3 may use j = 0, 1, 2;
    # row 0 only j = 0. Costs (x_i - y_j)²·(1 + 10|i-j|/max(1, i+j)):
    #   c00 = 0, c11 = 0, c12 = 4·(1 + 10/3) = 52/3, c21 = 1·(1 + 10/3) = 13/3, c22 = 1,
    #   c31 = 4·(1 + 10·2/4) = 24, c32 = 0.
    # A11 = A00 + 2c11 = 0;  A12 = A00 + 2c11 + c12 = 52/3;  A21 = A00 + 2c11 + c21 = 13/3;
    # A22 = A11 + 2c22 = 2;  A31 = A00 + 2c11 + c21 + c31 = 85/3;
    # A32 = min(A21 + 2c32, A11 + 2c22 + c32) = min(13/3, 2) = 2.  DTW = 2/(4 + 3) = 2/7.
    x = torch.tensor([[[0.0, 1, 2, 3]]])
    y = torch.tensor([[0.0, 1, 3]])
    assert paper_dtw_leads(x, y, small_c=0.0).item() == pytest.approx(2 / 7, rel=1e-12)
    # one lead: amplitude factor 1, total sqrt(2/7) + 0·(4-3)²/3
    assert paper_dtw(x, y, small_c=0.0).item() == pytest.approx(math.sqrt(2 / 7), rel=1e-12)
    # small_c = 0.01 adds 0.1·|i-j| to each cost: diagonal A22 stays 2; c32 = 0.1, c21 = 13/3+0.1
    # A32 = min(13/3 + 0.1 + 0.2, 0 + 2 + 0.1) = 2.1 -> 2.1/7 = 0.3; penalty 0.01·1²/3.
    assert paper_dtw(x, y, small_c=0.01).item() == pytest.approx(math.sqrt(0.3) + 0.01 / 3, rel=1e-12)
    # mesh volume 171 mL gives the paper's small_c = 0.05
    assert small_c_for(171.0) == pytest.approx(0.05)

    # 3 x 3, x = [0, 1, 2], y = [0, 1, 3]: s_max = 3, s_min = 1/3: row 0 {0}, rows 1, 2 {0, 1, 2};
    # A11 = 0, A12 = 0 + c12 = (1-3)²(1 + 10/3) = 52/3, A21 = c21 = (2-1)²(1 + 10/3) = 13/3,
    # A22 = min(A11 + 2c22, A10.. = inf, A01.. = inf) = 2·1 = 2 -> 2/6 = 1/3.
    x3 = torch.tensor([[[0.0, 1, 2]]])
    assert paper_dtw_leads(x3, y, small_c=0.0).item() == pytest.approx(1 / 3, rel=1e-12)

    # No band, x = [0, 1], y = [0, 1, 1], small_c = 0.05 (10·small_c = 0.5 per |i-j|):
    # row 0 running sum: A00 = 0, A01 = 1·(1+10) + 0.5 = 11.5, A02 = 11.5 + 1·(1+10) + 1 = 23.5;
    # A11 = A00 + 2c11 = 0; A12 = min(A00 + 2c11 + c12, A01 + 2c12) = min(0.5, 12.5) = 0.5.
    # DTW = 0.5/5 = 0.1.
    x2 = torch.tensor([[[0.0, 1]]])
    y2 = torch.tensor([[0.0, 1, 1]])
    assert paper_dtw_leads(x2, y2, small_c=0.05, band=False).item() == pytest.approx(0.1)


def test_paper_dtw_lead_amplitude_rescaling_by_hand():
    # Lead 2 is lead 1 doubled in both signals: raw costs scale by 4 (small_c = 0), so raw DTW is
    # 2/7 and 8/7. Rescaling by max|Y| / max|y_l| = 6/3 and 6/6 gives 4/7 and 8/7.
    x = torch.tensor([[[0.0, 1, 2, 3], [0.0, 2, 4, 6]]])
    y = torch.tensor([[0.0, 1, 3], [0.0, 2, 6]])
    expected = 0.5 * (math.sqrt(4 / 7) + math.sqrt(8 / 7))
    assert paper_dtw(x, y, small_c=0.0).item() == pytest.approx(expected, rel=1e-12)


def test_paper_dtw_matches_second_implementation_with_lengths():
    rng = np.random.default_rng(11)
    x = rng.normal(size=(4, 2, 30))
    y = rng.normal(size=(2, 26))
    lengths = np.array([30, 24, 21, 27])
    for band in (True, False):
        ours = paper_dtw_leads(torch.from_numpy(x), torch.from_numpy(y), lengths, small_c=0.04, band=band).numpy()
        ref = np.array([[reference_paper_dtw(x[b, k, : lengths[b]], y[k], 0.04, band) for k in range(2)] for b in range(4)])
        np.testing.assert_allclose(ours, ref, rtol=1e-12)
    total = paper_dtw(torch.from_numpy(x), torch.from_numpy(y), lengths, mesh_volume_ml=120.0)
    c = 0.05 * 171 / 120
    raw = np.array([[reference_paper_dtw(x[b, k, : lengths[b]], y[k], c) for k in range(2)] for b in range(4)])
    amp = np.abs(y).max(1)
    expect = np.sqrt(raw / amp * amp.max()).mean(1) + c * (lengths - 26) ** 2 / np.minimum(lengths, 26)
    np.testing.assert_allclose(total.numpy(), expect, rtol=1e-12)


def test_paper_dtw_zero_for_identical_and_symmetric_core():
    rng = np.random.default_rng(12)
    x = rng.normal(size=(3, 8, 40))
    same = paper_dtw(torch.from_numpy(x[:1]), torch.from_numpy(x[0]))
    assert same.item() == 0.0
    # cost weights and step pattern are symmetric in (x, y); the trianglogram band is not
    a = rng.normal(size=(1, 2, 17))
    b = rng.normal(size=(1, 2, 23))
    ab = paper_dtw_leads(torch.from_numpy(a), torch.from_numpy(b[0]), small_c=0.03, band=False)
    ba = paper_dtw_leads(torch.from_numpy(b), torch.from_numpy(a[0]), small_c=0.03, band=False)
    torch.testing.assert_close(ab, ba, rtol=1e-12, atol=0)


def test_paper_dtw_bad_inputs():
    with pytest.raises(ECGError, match="identically zero"):
        paper_dtw(torch.ones(1, 2, 5), torch.zeros(2, 5))
    with pytest.raises(ECGError, match="lengths"):
        paper_dtw(torch.ones(2, 1, 5), torch.ones(1, 5), lengths=[5, 2])
    with pytest.raises(ConfigError, match="mesh_volume_ml"):
        paper_dtw(torch.ones(1, 1, 5), torch.ones(1, 5), mesh_volume_ml=0)


# --------------------------------------------------------------------------- correlation
def test_pcc_equals_numpy_corrcoef_per_lead():
    rng = np.random.default_rng(13)
    x = rng.normal(size=(5, 8, 40))
    y = rng.normal(size=(8, 40)) + 0.5 * x[0]
    ours = pcc_per_lead(torch.from_numpy(x), torch.from_numpy(y)).numpy()
    ref = np.array([[np.corrcoef(x[b, k], y[k])[0, 1] for k in range(8)] for b in range(5)])
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(mean_pcc(torch.from_numpy(x), torch.from_numpy(y)).numpy(), ref.mean(1), rtol=1e-12)


def test_pcc_padding_rules_with_unequal_lengths():
    rng = np.random.default_rng(14)
    x = rng.normal(size=(3, 2, 30))
    y = rng.normal(size=(2, 25))
    lengths = np.array([30, 20, 25])
    edge = pcc_per_lead(torch.from_numpy(x), torch.from_numpy(y), lengths).numpy()
    trunc = pcc_per_lead(torch.from_numpy(x), torch.from_numpy(y), lengths, pad="truncate")
    for b in range(3):
        n = lengths[b]
        w = max(n, 25)
        for k in range(2):
            xe = np.pad(x[b, k, :n], (0, w - n), mode="edge")
            ye = np.pad(y[k], (0, w - 25), mode="edge")
            assert edge[b, k] == pytest.approx(np.corrcoef(xe, ye)[0, 1], rel=1e-12)
            c = min(n, 25)
            assert trunc[b, k].item() == pytest.approx(np.corrcoef(x[b, k, :c], y[k, :c])[0, 1], rel=1e-12)


def test_constant_lead_scores_zero_correlation_not_nan():
    x = torch.ones(1, 2, 10, dtype=torch.float64)
    x[0, 1] = torch.arange(10.0)
    y = torch.stack([torch.arange(10.0), torch.arange(10.0)]).double()
    r = pcc_per_lead(x, y)
    assert r[0, 0].item() == 0.0 and r[0, 1].item() == pytest.approx(1.0)


def test_rmse_and_qrs_duration():
    rng = np.random.default_rng(15)
    x = rng.normal(size=(3, 2, 30))
    y = rng.normal(size=(2, 25))
    lengths = np.array([30, 20, 25])
    ours = rmse_per_lead(torch.from_numpy(x), torch.from_numpy(y), lengths).numpy()
    for b in range(3):
        c = min(lengths[b], 25)
        ref = np.sqrt(((x[b, :, :c] - y[:, :c]) ** 2).mean(1))
        np.testing.assert_allclose(ours[b], ref, rtol=1e-12)
    np.testing.assert_allclose(rmse(torch.from_numpy(x), torch.from_numpy(y), lengths).numpy(), ours.mean(1), rtol=1e-12)
    # 120 vs 100 samples at 500 Hz: +40 ms
    assert qrs_duration_difference([120, 90], 100, 500.0).tolist() == [40.0, -20.0]


# --------------------------------------------------------------------------- registry
def _target_and_sim(rng, batch=4, t_sim=35, t_target=30):
    target = ECG(rng.normal(size=(8, t_target)), EIGHT, 1000.0)
    twelve = ("I", "II", "III", "aVR", "aVL", "aVF", *EIGHT[2:])
    sim = ECG(rng.normal(size=(batch, 12, t_sim)), twelve, 1000.0)
    return target, sim


def test_registry_names_and_errors():
    names = set(available_discrepancies())
    assert {"soft-dtw", "soft-dtw-divergence", "paper-dtw", "pcc", "rmse", "rmse-pcc", "qrs-duration", "sum"} <= names
    rng = np.random.default_rng(16)
    target, _ = _target_and_sim(rng)
    with pytest.raises(ConfigError, match="unknown"):
        make_discrepancy("euclid", target)
    with pytest.raises(ConfigError, match="options"):
        make_discrepancy("pcc", target, gama=1)
    with pytest.raises(ConfigError, match="gamma"):
        make_discrepancy("soft-dtw", target, gamma=-1)
    assert isinstance(make_discrepancy({"name": "rmse"}, target), Discrepancy)


def test_terms_equal_independent_computation_and_weighted_sums():
    rng = np.random.default_rng(17)
    target, sim = _target_and_sim(rng)
    sim8 = sim.select(EIGHT).data  # (B, 8, T) in target order
    y = target.data[0]
    pcc_ref = np.array(
        [
            np.mean([np.corrcoef(np.pad(sim8[b, k], (0, 0)), np.pad(y[k], (0, 5), mode="edge"))[0, 1] for k in range(8)])
            for b in range(4)
        ]
    )
    rmse_ref = np.array([np.mean(np.sqrt(((sim8[b, :, :30] - y) ** 2).mean(1))) for b in range(4)])
    pcc = make_discrepancy("pcc", target)
    rm = make_discrepancy("rmse", target)
    np.testing.assert_allclose(pcc(sim).numpy(), 1 - pcc_ref, rtol=1e-12)
    np.testing.assert_allclose(rm(sim).numpy(), rmse_ref, rtol=1e-12)
    combo = 2.0 * pcc + 0.5 * rm
    np.testing.assert_allclose(combo(sim).numpy(), 2 * (1 - pcc_ref) + 0.5 * rmse_ref, rtol=1e-12)
    from_recipe = make_discrepancy(
        {"name": "sum", "terms": [{"name": "pcc", "weight": 2.0}, {"name": "rmse", "weight": 0.5}]}, target
    )
    np.testing.assert_allclose(from_recipe(sim).numpy(), combo(sim).numpy(), rtol=1e-15)
    per_lead = np.array([[np.corrcoef(sim8[b, k], np.pad(y[k], (0, 5), mode="edge"))[0, 1] for k in range(8)] for b in range(4)])
    rp = make_discrepancy("rmse-pcc", target)(sim).numpy()
    np.testing.assert_allclose(rp, 100 * ((1 - per_lead) ** 2).mean(1) + 2 * rmse_ref / abs(y.max()), rtol=1e-12)
    qd = make_discrepancy("qrs-duration", target)(sim)
    assert qd.tolist() == [5.0] * 4


def test_lead_matching_and_padding_inference():
    rng = np.random.default_rng(18)
    target, sim = _target_and_sim(rng)
    d = make_discrepancy("soft-dtw", target, gamma=0.5)
    sim8 = torch.from_numpy(sim.select(EIGHT).data)
    torch.testing.assert_close(d(sim), d(sim8))  # by-name matching == same tensor
    with pytest.raises(ECGError, match="missing"):
        d(ECG(sim.data[:, :3], ("I", "II", "III")))
    with pytest.raises(ECGError, match="8 leads"):
        d(torch.zeros(2, 7, 30))
    with pytest.raises(ECGError, match="Hz"):
        d(ECG(sim.data, sim.leads, 500.0))
    # trailing NaN padding == explicit lengths == calling on the trimmed signals
    lengths = torch.tensor([35, 28, 31, 28])
    padded = sim8.clone()
    for b, n in enumerate(lengths.tolist()):
        padded[b, :, n:] = float("nan")
    by_nan = d(padded)
    by_len = d(sim8, lengths=lengths)
    torch.testing.assert_close(by_nan, by_len)
    y = torch.from_numpy(target.data)
    direct = torch.stack([soft_dtw(sim8[b : b + 1, :, :n], y, 0.5).mean() for b, n in enumerate(lengths.tolist())])
    torch.testing.assert_close(by_len, direct)
    nan_inside = sim8.clone()
    nan_inside[0, 0, 3] = float("nan")
    with pytest.raises(ECGError, match="trailing"):
        d(nan_inside)


def test_divergence_term_zero_at_target_and_differentiable():
    rng = np.random.default_rng(19)
    target, _ = _target_and_sim(rng)
    d = make_discrepancy("soft-dtw-divergence", target, gamma=0.2)
    at_target = d(torch.from_numpy(target.data))
    assert abs(at_target.item()) < 1e-10
    x = torch.from_numpy(target.data + 0.1 * rng.normal(size=(3, 8, 30))).requires_grad_()
    v = d(x)
    assert (v > 0).all()
    v.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    paper = make_discrepancy("paper-dtw", target, mesh_volume_ml=107.0)
    assert paper(torch.from_numpy(target.data)).item() == 0.0
