"""Simulator against a dense, independently written pipeline and the analytic Eikonal of a box."""

import numpy as np
import pytest
import torch
from box_meshes import box_heart
from ecg_reference import direct_tet_integral, standard_electrodes, textbook_leads

from purkinfer.errors import ECGError, SimulationError
from purkinfer.forward.simulator import Simulator, available_leads
from purkinfer.signals import ECG, STANDARD_ELECTRODES, STANDARD_LEADS


class PointSourceEikonal:
    """Exact homogeneous isotropic Eikonal in a convex box: LAT = min_r t_r + |x - x_r| / v,
    with v the fibre speed, rounded to whole ms (as the authors' code does) so that the dense
    reference below can sample a plain step; continuous LATs are tested in test_ecg.py."""

    backend = "analytic"

    def __init__(self, heart):
        self.nodes = torch.as_tensor(np.array(heart.nodes))

    def __call__(self, speeds, root_nodes, root_times):
        x = self.nodes
        d = torch.cdist(x[root_nodes.clamp(min=0)], x[None].expand(len(root_nodes), -1, -1))
        t = root_times[..., None] + d / speeds[:, :1, None]
        t = torch.where((root_nodes >= 0)[..., None], t, torch.full_like(t, torch.inf))
        return t.amin(dim=1).round().float()


def dense_reference(heart, lat, leads, n_samples, target):
    """Dense Vm = H(t - LAT) per sample, tet-integral electrode potentials, textbook leads, then
    the authors' normalisation written out: onset zero-align, target polarity, group means."""
    t = np.arange(n_samples)
    out = []
    for item in lat:
        phi = {
            name: np.array(
                [direct_tet_integral(heart.nodes, heart.tetrahedra, (k >= item).astype(float), heart.electrodes[name]) for k in t]
            )
            for name in STANDARD_ELECTRODES
        }
        lead = textbook_leads(phi)
        out.append(np.stack([lead[name] for name in leads]))
    x = np.stack(out)
    x = x - x[..., :1]
    ref = target.select(leads).data[0]
    ref = ref - ref[:, :1]
    positive = np.abs(ref.max(1)) >= np.abs(ref.min(1))
    amp = np.where(positive, np.abs(x.max(-1)), np.abs(x.min(-1)))
    limb = [i for i, n in enumerate(leads) if not n.startswith("V")]
    prec = [i for i, n in enumerate(leads) if n.startswith("V")]
    for group in (limb, prec):
        x[:, group] /= amp[:, group].mean(axis=1)[:, None, None]
    return x


@pytest.fixture(scope="module")
def heart():
    return box_heart((8, 6, 5), spacing=1.5, jitter=0.2, electrodes=standard_electrodes((6.0, 4.5, 3.75), radius=60.0))


def test_simulator_equals_dense_independent_pipeline(heart):
    rng = np.random.default_rng(0)
    target = ECG(rng.normal(size=(12, 40)).cumsum(-1), STANDARD_LEADS, 1000.0, "target.csv")
    sim = Simulator(heart, STANDARD_LEADS, target, duration_ms=40, eikonal=PointSourceEikonal(heart), dtype=torch.float64)
    speeds = torch.tensor([[0.6, 0.4, 0.3, 1.5, 1.0], [0.4, 0.4, 0.3, 1.5, 1.0]])
    roots = torch.tensor([[0, 300, -1], [150, -1, -1]])
    times = torch.tensor([[5.0, 9.0, -1.0], [2.0, -1.0, -1.0]])
    run = sim.simulate(speeds, roots, times)
    # earliest root fires at 0: the analytic LAT shifted by each item's first root time
    lat_true = PointSourceEikonal(heart)(speeds, roots, times).double() - torch.tensor([[5.0], [2.0]])
    torch.testing.assert_close(run.lat.double(), lat_true, rtol=0, atol=1e-5)
    expected = dense_reference(heart, np.round(lat_true.numpy(), 9), STANDARD_LEADS, 40, target)
    np.testing.assert_allclose(run.ecg.data.numpy(), expected, rtol=0, atol=1e-6)
    torch.testing.assert_close(run.qrs_duration_ms.double(), lat_true.amax(1), atol=1e-5, rtol=0)
    assert run.ecg.leads == STANDARD_LEADS and run.ecg.data.shape == (2, 12, 40)
    # the normalised target has mean reference amplitude 1 in each lead group
    t = sim.target.data[0]
    pos = np.abs(t.max(1)) >= np.abs(t.min(1))
    amp = np.where(pos, np.abs(t.max(1)), np.abs(t.min(1)))
    assert amp[:6].mean() == pytest.approx(1.0) and amp[6:].mean() == pytest.approx(1.0)
    ecg, lat = sim(speeds, roots, times, return_lat=True)
    torch.testing.assert_close(ecg.data, run.ecg.data)
    torch.testing.assert_close(lat, run.lat)


def test_simulator_defaults_and_validation(heart):
    assert available_leads(heart) == STANDARD_LEADS
    limb_only = heart.replace(electrodes={k: heart.electrodes[k] for k in ("RA", "LA", "LL")})
    assert available_leads(limb_only) == STANDARD_LEADS[:6]
    sim = Simulator(heart, ("I", "V2"), eikonal=PointSourceEikonal(heart), duration_ms=30, lowpass_hz=150.0)
    out = sim(torch.tensor([0.5, 0.4, 0.3, 1.0, 1.0]), torch.tensor([0]), torch.tensor([0.0]))
    assert out.data.shape == (1, 2, 30) and sim.target is None
    with pytest.raises(SimulationError, match="'speeds'"):
        sim(torch.ones(2, 4), torch.zeros(2, 1, dtype=torch.long), torch.zeros(2, 1))
    with pytest.raises(SimulationError, match="'root_nodes'"):
        sim(torch.ones(2, 5), torch.zeros(3, 1, dtype=torch.long), torch.zeros(3, 1))
    with pytest.raises(SimulationError, match="no root"):
        sim(torch.ones(1, 5), torch.full((1, 2), -1), torch.zeros(1, 2))
    with pytest.raises(ECGError, match="sampling_hz"):
        Simulator(heart, target=ECG(np.ones((12, 40)), STANDARD_LEADS, 500.0), eikonal=PointSourceEikonal(heart))


def test_simulator_with_the_project_eikonal_matches_it():
    pytest.importorskip("purkinfer.forward.eikonal", reason="Eikonal module not available yet")
    from purkinfer.forward.eikonal import Eikonal

    h = box_heart((10, 6, 5), spacing=1.2, electrodes=standard_electrodes((6, 3.6, 3), 60.0))
    eik = Eikonal(h)
    sim = Simulator(h, eikonal=eik, duration_ms=60)
    speeds = torch.tensor([[0.6, 0.4, 0.3, 1.5, 1.0]] * 2)
    roots = torch.tensor([[0, -1], [5, 40]])
    times = torch.tensor([[0.0, -1.0], [0.0, 3.0]])
    ecg, lat = sim(speeds, roots, times, return_lat=True)
    torch.testing.assert_close(lat, eik(speeds, roots, times).to(lat.dtype))
    assert ecg.data.shape == (2, 12, 60) and torch.isfinite(ecg.data).all()
