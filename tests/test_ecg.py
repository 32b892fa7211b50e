"""Pseudo-ECG against independent truth: analytic potentials, textbook leads, direct sums, scipy."""

import numpy as np
import pytest
import torch
from box_meshes import box_heart
from ecg_reference import direct_tet_integral, standard_electrodes, textbook_leads
from scipy.signal import butter, filtfilt

from purkinfer.errors import ECGError, GeometryError, PurkinferError
from purkinfer.forward.ecg import (
    PseudoECG,
    ecg_from_lat,
    ecg_from_vm,
    lead_field,
    lsq_lead_field,
    p1_lead_field,
    zero_phase_lowpass,
)
from purkinfer.forward.ecg_kernels import _bin_backward_torch, _bin_forward_torch
from purkinfer.signals import STANDARD_ELECTRODES, STANDARD_LEADS


def test_p1_lead_field_equals_direct_tet_integral_on_random_field():
    h = box_heart((6, 5, 4), jitter=0.25)
    rng = np.random.default_rng(1)
    vm = rng.normal(size=h.n_nodes)
    el = np.array([[40.0, 3, 2], [-30, 20, 10], [3, -25, 50]])
    lf = p1_lead_field(h.nodes, h.tetrahedra, el)
    for e in range(3):
        assert lf[e] @ vm == pytest.approx(direct_tet_integral(h.nodes, h.tetrahedra, vm, el[e]), rel=1e-10)
    # constant Vm has no gradient
    assert np.abs(lf.sum(axis=1)).max() < 1e-12 * np.abs(lf).sum()


@pytest.mark.parametrize("method", ["p1", "lsq"])
def test_linear_vm_in_a_cube_matches_the_analytic_dipole_potential(method):
    """Vm = a·x in a cube centred at 0: phi(e) = ∫ a·(x-e)/|x-e|³ dV = a·∇_e ∫ dV/|x-e|, and a
    cube's potential is V/|e| up to O((s/r)⁴) (no quadrupole moment), so phi = -V a·e / |e|³."""
    h = box_heart((10, 10, 10), spacing=1.0, origin=(-5, -5, -5))
    a = np.array([0.3, -0.8, 0.5])
    vm = h.nodes @ a
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(8, 3))
    el = 70.0 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    lf = p1_lead_field(h.nodes, h.tetrahedra, el) if method == "p1" else lsq_lead_field(h.nodes, el, h.node_volumes)
    exact = -1000.0 * (el @ a) / np.linalg.norm(el, axis=1) ** 3
    np.testing.assert_allclose(lf @ vm, exact, rtol=0, atol=1e-3 * np.abs(exact).max())


def plane_wave(h, speed=0.5):
    return (h.nodes[:, 0] - h.nodes[:, 0].min()) / speed  # ms


def test_plane_wave_is_positive_ahead_and_negative_behind_with_dipole_amplitude():
    h = box_heart((20, 10, 10))
    ahead, behind = np.array([210.0, 5, 5]), np.array([-190.0, 5, 5])
    op = PseudoECG(
        h.replace(electrodes={**standard_electrodes((10, 5, 5)), "V1": ahead, "V2": behind}),
        leads=("V1", "V2"),
        duration_ms=60,
        dtype=torch.float64,
    )
    phi = lead_field(h.replace(electrodes={"A": ahead, "B": behind}), ["A", "B"])
    lat = torch.as_tensor(plane_wave(h))
    sig = ecg_from_lat(torch.as_tensor(phi), lat, 60).numpy()[0]
    t_mid = slice(5, 35)  # front well inside the slab (it crosses 20 mm in 40 ms)
    assert (sig[0, t_mid] > 0).all() and (sig[1, t_mid] < 0).all()
    # far field: the front is a dipole layer of area A = 100 mm² at x = f(t) = 0.5 t:
    # phi ≈ A / (e_x - f)² ahead, -A / (f - e_x)² behind
    t = np.arange(60.0)[t_mid]
    front = 0.5 * t
    np.testing.assert_allclose(sig[0, t_mid], 100.0 / (210 - front) ** 2, rtol=0.03)
    np.testing.assert_allclose(sig[1, t_mid], -100.0 / (front + 190) ** 2, rtol=0.03)
    # the ECG operator with the Wilson terminal keeps the sign of the huge ahead/behind contrast
    out = op.from_lat(lat).data.numpy()[0]
    assert out[0, t_mid].mean() > 0 > out[1, t_mid].mean()


def test_lsq_on_a_node_cloud_tracks_p1():
    h = box_heart((16, 8, 8), jitter=0.2)
    el = np.array([[120.0, 4, 4], [8, 100, 4], [-60, -60, 40]])
    p1 = p1_lead_field(h.nodes, h.tetrahedra, el)
    cloud = lsq_lead_field(h.nodes, el)  # estimated node volumes, no mesh
    lat = torch.as_tensor(np.linalg.norm(h.nodes - h.nodes[0], axis=1) / 0.6)
    a = ecg_from_lat(torch.as_tensor(p1), lat, 50).numpy()[0]
    b = ecg_from_lat(torch.as_tensor(cloud), lat, 50).numpy()[0]
    for e in range(3):
        assert np.corrcoef(a[e], b[e])[0, 1] > 0.98


def test_node_cloud_heart_uses_lsq_and_p1_needs_tetrahedra():
    h = box_heart((4, 4, 4), electrodes={"V1": [30.0, 0, 0]})
    cloud = h.replace(tetrahedra=None)
    np.testing.assert_allclose(lead_field(cloud, ["V1"]), lsq_lead_field(cloud.nodes, [[30.0, 0, 0]]))
    with pytest.raises(GeometryError, match="tetrahedra"):
        lead_field(cloud, ["V1"], method="p1")


# ----------------------------------------------------------------------------- leads
def test_twelve_leads_match_textbook_definitions_and_identities():
    h = box_heart((12, 8, 6), jitter=0.2, electrodes=standard_electrodes((6, 4, 3)))
    rng = np.random.default_rng(3)
    lat = torch.as_tensor(rng.uniform(0, 70, size=(3, h.n_nodes)))
    op = PseudoECG(h, STANDARD_LEADS, duration_ms=80, dtype=torch.float64)
    ecg = op.from_lat(lat)
    assert ecg.leads == STANDARD_LEADS and ecg.data.shape == (3, 12, 80)
    phi_w = torch.as_tensor(lead_field(h, STANDARD_ELECTRODES))
    phi = ecg_from_lat(phi_w, lat, 80).numpy()
    expected = textbook_leads(dict(zip(STANDARD_ELECTRODES, np.moveaxis(phi, 1, 0))))
    x = ecg.data.numpy()
    for i, name in enumerate(STANDARD_LEADS):
        np.testing.assert_allclose(x[:, i], expected[name], atol=1e-12 * np.abs(x).max())
    np.testing.assert_allclose(x[:, 2], x[:, 1] - x[:, 0], atol=1e-12 * np.abs(x).max())
    np.testing.assert_allclose(x[:, 3] + x[:, 4] + x[:, 5], 0, atol=1e-12 * np.abs(x).max())
    # any subset and order
    sub = PseudoECG(h, ("aVF", "V3", "III"), duration_ms=80, dtype=torch.float64).from_lat(lat)
    np.testing.assert_allclose(sub.data.numpy(), x[:, [5, 8, 2]], atol=1e-12 * np.abs(x).max())


def test_ecg_from_vm_is_linear_and_matches_the_step_ecg():
    h = box_heart((8, 6, 5), electrodes=standard_electrodes((4, 3, 2.5)))
    op = PseudoECG(h, ("I", "II", "V2"), duration_ms=40, dtype=torch.float64)
    rng = np.random.default_rng(4)
    v1, v2 = rng.normal(size=(40, h.n_nodes)), rng.normal(size=(40, h.n_nodes))
    a = op.from_vm(2.0 * v1 - 3.0 * v2).data
    b = 2.0 * op.from_vm(v1).data - 3.0 * op.from_vm(v2).data
    torch.testing.assert_close(a, b)
    lat = rng.integers(0, 45, size=h.n_nodes).astype(float)
    vm = (np.arange(40)[:, None] >= lat[None]).astype(float)  # dense step, Vm(LAT) = 1
    torch.testing.assert_close(op.from_vm(vm).data, op.from_lat(lat).data)


def test_invariant_to_node_and_tetrahedron_order():
    h = box_heart((10, 6, 5), jitter=0.2, electrodes=standard_electrodes((5, 3, 2.5)))
    rng = np.random.default_rng(5)
    perm = rng.permutation(h.n_nodes)  # new node k is old node perm[k]
    inv = np.argsort(perm)
    tets = inv[h.tetrahedra][rng.permutation(h.n_tetrahedra)]
    tets = np.take_along_axis(tets, rng.permuted(np.tile(np.arange(4), (len(tets), 1)), axis=1), 1)
    h2 = h.replace(
        nodes=h.nodes[perm],
        tetrahedra=tets,
        tm=h.tm[perm],
        ab=h.ab[perm],
        lv_endocardium=h.lv_endocardium[perm],
        rv_endocardium=h.rv_endocardium[perm],
    )
    lat = rng.uniform(0, 50, size=(2, h.n_nodes))
    a = PseudoECG(h, duration_ms=60, dtype=torch.float64).from_lat(lat).data
    b = PseudoECG(h2, duration_ms=60, dtype=torch.float64).from_lat(lat[:, perm]).data
    torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12 * float(a.abs().max()))


# ----------------------------------------------------------------------------- binning
def dense_step_ecg(w, lat, n_samples, dt=1.0):
    t = np.arange(n_samples) * dt
    vm = (t[None, :, None] >= lat[:, None, :]).astype(float)  # (B, T, N)
    return np.einsum("kn,btn->bkt", w, vm)


def test_binned_cumsum_equals_dense_step_sum_on_integer_lat():
    rng = np.random.default_rng(6)
    w = rng.normal(size=(5, 300))
    lat = rng.integers(-3, 70, size=(4, 300)).astype(float)  # includes pre-window and late nodes
    got = ecg_from_lat(torch.as_tensor(w), torch.as_tensor(lat), 60).numpy()
    np.testing.assert_allclose(got, dense_step_ecg(w, lat, 60), rtol=1e-12, atol=1e-12)
    got2 = ecg_from_lat(torch.as_tensor(w), torch.as_tensor(lat * 0.5), 60, dt_ms=0.5).numpy()
    np.testing.assert_allclose(got2, dense_step_ecg(w, lat * 0.5, 60, 0.5), atol=1e-12)


def test_continuous_lat_gives_the_sample_interval_average_of_the_step():
    rng = np.random.default_rng(7)
    w = rng.normal(size=(3, 200))
    lat = rng.uniform(0, 45, size=(2, 200))
    got = ecg_from_lat(torch.as_tensor(w), torch.as_tensor(lat), 50).numpy()
    # truth: average of the dense step over 1000 sub-samples of each [t_k, t_k + 1)
    sub = np.arange(1000) / 1000.0
    acc = np.zeros_like(got)
    for s in sub:
        acc += dense_step_ecg(w, lat - s, 50)
    np.testing.assert_allclose(got, acc / len(sub), atol=2e-3 * np.abs(w).sum(1).max())
    # and it is much closer to the continuous-time step than rounding the LAT would be
    shift = 0.3
    a = ecg_from_lat(torch.as_tensor(w), torch.as_tensor(lat + shift), 50).numpy()
    b = ecg_from_lat(torch.as_tensor(w), torch.as_tensor(lat), 50).numpy()
    assert np.abs(a - b).max() > 0  # sub-sample shifts are visible


def test_lat_gradient_matches_finite_differences_and_torch_path_matches_numba():
    rng = np.random.default_rng(8)
    w = torch.as_tensor(rng.normal(size=(3, 40)))
    lat = torch.as_tensor(rng.uniform(0.5, 25, size=(2, 40)), dtype=torch.float64)
    lat = lat.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: ecg_from_lat(w, x, 30), (lat,), eps=1e-4)
    expand = torch.as_tensor(rng.normal(size=(5, 3)))
    assert torch.autograd.gradcheck(lambda x: ecg_from_lat(w, x, 30, expand=expand), (lat,), eps=1e-4)
    torch.testing.assert_close(
        ecg_from_lat(w, lat, 30, expand=expand), torch.einsum("lk,bkt->blt", expand, ecg_from_lat(w, lat, 30))
    )
    wt = w.t().contiguous()
    lat2 = torch.cat([lat.detach(), torch.tensor([[-2.0] * 40, [31.0] * 40], dtype=torch.float64)])
    from purkinfer.forward.ecg_kernels import _BinLAT

    numba_bins = _BinLAT.apply(lat2, wt, 30, 1.0)
    torch.testing.assert_close(_bin_forward_torch(lat2, wt, 30, 1.0), numba_bins)
    g = torch.as_tensor(rng.normal(size=(4, 31, 3)))
    lat_req = lat2.clone().requires_grad_(True)
    (_BinLAT.apply(lat_req, wt, 30, 1.0) * g).sum().backward()
    torch.testing.assert_close(_bin_backward_torch(lat2, wt, 30, 1.0, g), lat_req.grad)


def test_templated_upstroke_equals_dense_template_sum():
    rng = np.random.default_rng(9)
    w = rng.normal(size=(4, 150))
    lat = rng.integers(2, 50, size=(3, 150)).astype(float)
    template = np.array([-85.0, -84.0, -70.0, -20.0, 15.0, 22.0, 20.0, 18.0])
    onset = 3  # template[3] is the sample at LAT
    got = ecg_from_lat(torch.as_tensor(w), torch.as_tensor(lat), 60, template=template, template_onset=onset).numpy()
    t = np.arange(60)
    lag = t[None, :, None] - lat[:, None, :] + onset  # template index of each (t, node)
    vm = np.where(lag < 0, template[0], template[np.clip(lag, 0, len(template) - 1).astype(int)])
    expected = np.einsum("kn,btn->bkt", w, vm - template[0])
    np.testing.assert_allclose(got, expected, atol=1e-9 * np.abs(expected).max())


def test_bad_lat_shape_is_a_clear_error():
    with pytest.raises(ECGError, match="'lat'"):
        ecg_from_lat(torch.zeros(2, 10), torch.zeros(3, 9), 20)
    with pytest.raises(PurkinferError, match="'vm'"):
        ecg_from_vm(torch.zeros(2, 10), np.zeros((5, 9)))


# ----------------------------------------------------------------------------- filter
def test_zero_phase_lowpass_equals_scipy_filtfilt_for_numpy_and_torch():
    rng = np.random.default_rng(10)
    x = rng.normal(size=(3, 8, 150)).cumsum(-1)
    b, a = butter(4, 150 / 500, btype="low")
    expected = filtfilt(b, a, x, axis=-1)
    np.testing.assert_allclose(zero_phase_lowpass(x, 150, 1000), expected, atol=1e-10)
    got = zero_phase_lowpass(torch.as_tensor(x), 150, 1000).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-10)
    with pytest.raises(ECGError, match="lowpass_hz"):
        zero_phase_lowpass(x, 600, 1000)


def test_complete_limb_leads_derives_the_missing_limb_leads():
    from purkinfer.forward.ecg import complete_limb_leads
    from purkinfer.signals import ECG

    rng = np.random.default_rng(11)
    phi = {name: rng.normal(size=(2, 30)) for name in STANDARD_ELECTRODES}
    full = textbook_leads(phi)
    for have in (("I", "II"), ("II", "aVF"), ("aVL", "III")):
        leads = (*have, "V1", "V2")
        ecg = ECG(np.stack([full[n] for n in leads], 1), leads)
        done = complete_limb_leads(ecg)
        assert done.leads == (*STANDARD_LEADS[:6], "V1", "V2")
        for i, name in enumerate(done.leads):
            np.testing.assert_allclose(done.data[:, i], full[name], atol=1e-12)
