"""soft-DTW against tslearn, finite differences, a plain DTW written here, and its own bounds."""

import math

import numpy as np
import pytest
import torch

from purkinfer.discrepancy import soft_dtw, soft_dtw_divergence
from purkinfer.errors import ConfigError, ECGError
from purkinfer.signals import ECG

BACKENDS = ["numba", "torch"]


def reference_soft_dtw(x, y, gamma, mask=None):
    """Textbook O(T1·T2) soft-DTW of two 1-D arrays (Cuturi & Blondel eq. 1); mask[i, j] False
    removes a cell."""
    n, m = len(x), len(y)
    r = np.full((n + 1, m + 1), np.inf)
    r[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            if mask is not None and not mask[i - 1, j - 1]:
                continue
            prev = np.array([r[i - 1, j - 1], r[i - 1, j], r[i, j - 1]])
            lo = prev.min()
            soft = lo - gamma * math.log(np.exp(-(prev - lo) / gamma).sum())
            r[i, j] = (x[i - 1] - y[j - 1]) ** 2 + soft
    return r[n, m]


def reference_dtw(x, y, mask=None):
    """Plain DTW with squared-difference cost (min instead of soft-min)."""
    n, m = len(x), len(y)
    r = np.full((n + 1, m + 1), np.inf)
    r[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            if mask is not None and not mask[i - 1, j - 1]:
                continue
            r[i, j] = (x[i - 1] - y[j - 1]) ** 2 + min(r[i - 1, j - 1], r[i - 1, j], r[i, j - 1])
    return r[n, m]


def band_mask(n, m, radius):
    """The Sakoe–Chiba corridor as documented in soft_dtw (written out cell by cell)."""
    mask = np.zeros((n, m), bool)
    for i in range(n):
        for j in range(m):
            mask[i, j] = min(0, m - n) - radius <= j - i <= max(0, m - n) + radius
    return mask


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", [(3, 2, 7, 5), (2, 3, 6, 11), (4, 1, 25, 25)])
def test_values_equal_tslearn(backend, shape):
    tslearn_metrics = pytest.importorskip("tslearn.metrics")
    b, leads, t1, t2 = shape
    rng = np.random.default_rng(sum(shape))
    x = rng.normal(size=(b, leads, t1))
    y = rng.normal(size=(b, leads, t2))
    for gamma in (1.0, 0.1):
        ours = soft_dtw(torch.from_numpy(x), torch.from_numpy(y), gamma, backend=backend)
        ref = np.array(
            [[tslearn_metrics.soft_dtw(x[i, k][:, None], y[i, k][:, None], gamma=gamma) for k in range(leads)] for i in range(b)]
        )
        np.testing.assert_allclose(ours.numpy(), ref, rtol=1e-10, atol=1e-12)
        ours32 = soft_dtw(torch.from_numpy(x).float(), torch.from_numpy(y).float(), gamma, backend=backend)
        assert ours32.dtype == torch.float32
        np.testing.assert_allclose(ours32.double().numpy(), ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_broadcast_target_and_ecg_inputs(backend):
    rng = np.random.default_rng(3)
    leads = ("I", "II", "V1")
    x = ECG(rng.normal(size=(4, 3, 9)), leads)
    y = ECG(rng.normal(size=(3, 8)), leads)
    ours = soft_dtw(x, y, 0.5, backend=backend)
    assert ours.shape == (4, 3)
    for i in range(4):
        for k in range(3):
            assert ours[i, k].item() == pytest.approx(reference_soft_dtw(x.data[i, k], y.data[0, k], 0.5), rel=1e-10)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("band", [None, 2])
def test_gradients_equal_finite_differences(backend, band):
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(2, 2, 6, dtype=torch.float64, generator=gen, requires_grad=True)
    y = torch.randn(2, 2, 8, dtype=torch.float64, generator=gen, requires_grad=True)
    y1 = torch.randn(1, 2, 5, dtype=torch.float64, generator=gen, requires_grad=True)
    f = lambda a, b: soft_dtw(a, b, 0.5, band=band, backend=backend)
    assert torch.autograd.gradcheck(f, (x, y), eps=1e-6, atol=1e-7, rtol=1e-6)
    assert torch.autograd.gradcheck(f, (x, y1), eps=1e-6, atol=1e-7, rtol=1e-6)


def test_backends_agree_on_values_and_gradients():
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(5, 3, 31, dtype=torch.float64, generator=gen)
    y = torch.randn(1, 3, 23, dtype=torch.float64, generator=gen)
    grads = []
    for backend in BACKENDS:
        xg = x.clone().requires_grad_()
        yg = y.clone().requires_grad_()
        v = soft_dtw(xg, yg, 0.3, band=4, backend=backend)
        (v * torch.arange(1.0, 16.0, dtype=torch.float64).reshape(5, 3)).sum().backward()
        grads.append((v.detach(), xg.grad, yg.grad))
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-11)


def test_gamma_to_zero_tends_to_dtw():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(3, 2, 12))
    y = rng.normal(size=(3, 2, 9))
    dtw = np.array([[reference_dtw(x[i, k], y[i, k]) for k in range(2)] for i in range(3)])
    gaps = []
    for gamma in (1.0, 0.1, 0.01, 1e-3):
        v = soft_dtw(torch.from_numpy(x), torch.from_numpy(y), gamma).numpy()
        # soft-min is within [min - γ log 3, min] per step; at most T1 + T2 - 1 steps
        assert np.all(v <= dtw + 1e-12)
        assert np.all(v >= dtw - gamma * math.log(3) * (12 + 9 - 1) - 1e-12)
        gaps.append(np.abs(v - dtw).max())
    assert gaps[-1] < 0.02 and gaps == sorted(gaps, reverse=True)


@pytest.mark.parametrize("backend", BACKENDS)
def test_band_matches_masked_reference_and_tslearn_dtw(backend):
    rng = np.random.default_rng(5)
    x = rng.normal(size=(2, 2, 10))
    y = rng.normal(size=(2, 2, 7))
    for radius in (0, 1, 3):
        mask = band_mask(10, 7, radius)
        v = soft_dtw(torch.from_numpy(x), torch.from_numpy(y), 0.5, band=radius, backend=backend).numpy()
        ref = np.array([[reference_soft_dtw(x[i, k], y[i, k], 0.5, mask) for k in range(2)] for i in range(2)])
        np.testing.assert_allclose(v, ref, rtol=1e-10)
        full = soft_dtw(torch.from_numpy(x), torch.from_numpy(y), 0.5, backend=backend).numpy()
        assert np.all(v >= full - 1e-12)  # soft-min over fewer paths is larger
    wide = soft_dtw(torch.from_numpy(x), torch.from_numpy(y), 0.5, band=10, backend=backend)
    np.testing.assert_allclose(wide.numpy(), full, rtol=1e-12)

    tslearn_metrics = pytest.importorskip("tslearn.metrics")
    np.testing.assert_array_equal(band_mask(10, 7, 2), tslearn_metrics.sakoe_chiba_mask(10, 7, 2))
    hard = soft_dtw(torch.from_numpy(x), torch.from_numpy(y), 1e-4, band=2, backend=backend)
    ref = np.array(
        [
            [
                tslearn_metrics.dtw(x[i, k][:, None], y[i, k][:, None], global_constraint="sakoe_chiba", sakoe_chiba_radius=2)
                ** 2
                for k in range(2)
            ]
            for i in range(2)
        ]
    )
    np.testing.assert_allclose(hard.numpy(), ref, atol=1e-4 * math.log(3) * 16)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("band", [None, 2])
def test_lengths_equal_trimmed_inputs(backend, band):
    gen = torch.Generator().manual_seed(9)
    x = torch.randn(5, 2, 14, dtype=torch.float64, generator=gen)
    y = torch.randn(5, 2, 11, dtype=torch.float64, generator=gen)
    n1 = torch.tensor([14, 9, 5, 12, 1])
    n2 = torch.tensor([11, 11, 7, 3, 4])
    xg = x.clone().requires_grad_()
    yg = y.clone().requires_grad_()
    v = soft_dtw(xg, yg, 0.4, band, backend, lengths=n1, y_lengths=n2)
    v.sum().backward()
    for b in range(5):
        xb = x[b : b + 1, :, : n1[b]].clone().requires_grad_()
        yb = y[b : b + 1, :, : n2[b]].clone().requires_grad_()
        ref = soft_dtw(xb, yb, 0.4, band, backend)
        ref.sum().backward()
        torch.testing.assert_close(v[b : b + 1].detach(), ref.detach(), rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(xg.grad[b, :, : n1[b]], xb.grad[0], rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(yg.grad[b, :, : n2[b]], yb.grad[0], rtol=1e-10, atol=1e-12)
        assert (xg.grad[b, :, n1[b] :] == 0).all() and (yg.grad[b, :, n2[b] :] == 0).all()
    with pytest.raises(ECGError, match="lengths"):
        soft_dtw(x, y, lengths=torch.tensor([15, 1, 1, 1, 1]))


def test_divergence_zero_on_identical_and_nonnegative():
    gen = torch.Generator().manual_seed(6)
    x = torch.randn(6, 2, 15, dtype=torch.float64, generator=gen)
    y = torch.randn(6, 2, 11, dtype=torch.float64, generator=gen)
    for gamma in (1.0, 0.1):
        same = soft_dtw_divergence(x, x, gamma)
        torch.testing.assert_close(same, torch.zeros_like(same), atol=1e-10, rtol=0)
        d = soft_dtw_divergence(x, y, gamma)
        assert (d > 0).all()
        # against the definition, term by term, with the reference recursion
        i, k = 3, 1
        ref = reference_soft_dtw(x[i, k].numpy(), y[i, k].numpy(), gamma) - 0.5 * (
            reference_soft_dtw(x[i, k].numpy(), x[i, k].numpy(), gamma)
            + reference_soft_dtw(y[i, k].numpy(), y[i, k].numpy(), gamma)
        )
        assert d[i, k].item() == pytest.approx(ref, rel=1e-10)


def test_divergence_equals_tslearn_normalized_loss():
    tslearn_metrics = pytest.importorskip("tslearn.metrics")
    gen = torch.Generator().manual_seed(7)
    x = torch.randn(8, 1, 20, dtype=torch.float64, generator=gen)
    y = torch.randn(8, 1, 20, dtype=torch.float64, generator=gen)
    loss = tslearn_metrics.SoftDTWLossPyTorch(gamma=0.5, normalize=True)
    ref = loss(x.transpose(1, 2), y.transpose(1, 2))
    ours = soft_dtw_divergence(x, y, 0.5)[:, 0]
    torch.testing.assert_close(ours, ref.to(ours.dtype), rtol=1e-5, atol=1e-5)


def test_bad_inputs_raise_clear_errors():
    x = torch.zeros(2, 3, 5)
    with pytest.raises(ECGError, match="leads"):
        soft_dtw(x, torch.zeros(1, 2, 5))
    with pytest.raises(ECGError, match="batch"):
        soft_dtw(x, torch.zeros(3, 3, 5))
    with pytest.raises(ECGError, match="dtype"):
        soft_dtw(x, torch.zeros(1, 3, 5, dtype=torch.float64))
    with pytest.raises(ConfigError, match="gamma"):
        soft_dtw(x, x, gamma=0.0)
    with pytest.raises(ConfigError, match="band"):
        soft_dtw(x, x, band=-1)
    with pytest.raises(ConfigError, match="backend"):
        soft_dtw(x, x, backend="fortran")
