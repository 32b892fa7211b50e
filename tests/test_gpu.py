"""The CUDA paths against the CPU ones: the Eikonal's torch backend, the pseudo-ECG simulator, soft-DTW
and the monodomain solver give on a GPU what they give on the CPU (within float rounding).

Every test here carries the ``gpu`` marker and skips where ``torch.cuda.is_available()`` is false
(``tests/conftest.py``); ``python -m pytest -m gpu`` runs only these on a machine with a device.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.gpu


@pytest.fixture(scope="module")
def batch(synthetic_heart):
    """Eight activations on the coarse synthetic heart: speeds (8, 5) mm/ms, 3 endocardial roots each
    with times 0–20 ms."""
    rng = np.random.default_rng(4)
    endo = np.flatnonzero(synthetic_heart.endocardium)
    low, high = np.array([0.5, 0.3, 0.3, 1.2, 0.8]), np.array([0.8, 0.5, 0.5, 2.0, 1.5])
    speeds = rng.uniform(low, high, (8, 5)).astype(np.float32)
    roots = np.stack([rng.choice(endo, 3, replace=False) for _ in range(8)]).astype(np.int64)
    times = rng.uniform(0.0, 20.0, (8, 3)).astype(np.float32)
    times[:, 0] = 0.0
    return torch.from_numpy(speeds), torch.from_numpy(roots), torch.from_numpy(times)


def test_eikonal_torch_backend_on_cuda_equals_numba_on_cpu(synthetic_heart, batch):
    from purkinfer.forward import Eikonal

    speeds, roots, times = batch
    cpu = Eikonal(synthetic_heart, backend="numba")(speeds, roots, times)
    gpu = Eikonal(synthetic_heart, backend="auto")(speeds.cuda(), roots.cuda(), times.cuda())
    assert gpu.is_cuda
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=1e-5, atol=1e-3)


def test_simulator_ecg_on_cuda_equals_cpu(synthetic_subject, batch):
    from purkinfer.forward import Simulator

    speeds, roots, times = batch
    out = {}
    for device in ("cpu", "cuda"):
        sim = Simulator(synthetic_subject.heart, target=synthetic_subject.ecg, device=device)
        out[device] = sim(speeds.to(device), roots.to(device), times.to(device))
    assert out["cuda"].data.is_cuda
    torch.testing.assert_close(out["cuda"].data.cpu(), out["cpu"].data, rtol=1e-4, atol=1e-4)


def test_soft_dtw_on_cuda_equals_cpu_with_gradients():
    from purkinfer.discrepancy import soft_dtw

    gen = torch.Generator().manual_seed(8)
    x = torch.randn(16, 4, 40, dtype=torch.float64, generator=gen)
    y = torch.randn(1, 4, 33, dtype=torch.float64, generator=gen)
    out = []
    for dev in ("cpu", "cuda"):
        xg = x.to(dev).requires_grad_()
        v = soft_dtw(xg, y.to(dev), 0.2, band=5)
        v.sum().backward()
        out.append((v.detach().cpu(), xg.grad.cpu()))
    torch.testing.assert_close(out[0][0], out[1][0], rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(out[0][1], out[1][1], rtol=1e-9, atol=1e-10)


def test_monodomain_slab_on_cuda_equals_cpu():
    from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, box, get_cell_model

    grid = VoxelGrid.box((10, 4, 2), 0.5)
    stim = box(grid, (0, 0, 0), (1.0, 1.0, 1.0), 0.0, 2.0, 50 / 1.4)
    lat = {}
    for device in ("cpu", "cuda"):
        solver = MonodomainSolver(
            grid, get_cell_model("tt06:epi"), Conductivity(0.17, 0.019, 0.019), [stim], dt=0.02, threshold=0.0, device=device
        )
        lat[device] = solver.run(8.0).activation_times
    reached = np.isfinite(lat["cpu"])
    assert reached.sum() > 10
    np.testing.assert_array_equal(np.isfinite(lat["cuda"]), reached)
    np.testing.assert_allclose(lat["cuda"][reached], lat["cpu"][reached], atol=0.02)
