"""Monodomain: operator vs independent assemblies and analytic fields, diffusion vs the exact
discrete heat-equation decay, cable CV vs an independent numpy reference (notes §2.4), CV ∝ √σ,
calibration re-simulated, Niederer benchmark (coarse check by default, full at dx 0.5 slow),
bad input and divergence errors, voxelisation, VTU output."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import torch
from single_cell import Passive

from purkinfer.errors import ConfigError, SimulationError
from purkinfer.monodomain import (
    CHI,
    CM,
    Conductivity,
    MonodomainSolver,
    VoxelGrid,
    box,
    build_operator,
    get_cell_model,
    sphere,
)
from purkinfer.monodomain.calibration import (
    PAPER_CONTROL1,
    cable_speed,
    calibrate_cable,
    calibrate_slab,
    load_calibration,
    slab_speeds,
)
from purkinfer.monodomain.operators import stiffness_matrix
from purkinfer.monodomain.stimuli import Stimulus, StimulusSchedule

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def one_thread():
    """Small grids: intra-op threads only add OpenMP synchronisation (the solver no longer sets
    the thread count itself)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _neumann_1d(n, h):
    main = np.full(n, 2.0)
    main[0] = main[-1] = 1.0
    return sp.diags([main, -np.ones(n - 1), -np.ones(n - 1)], [0, -1, 1]) / h**2


# ------------------------------------------------------------------ operator
def test_axis_aligned_operator_equals_kronecker_laplacian():
    g = VoxelGrid.box((3.0, 2.0, 1.5), 0.5)
    sig = Conductivity(0.3, 0.1, 0.05)
    a = build_operator(g, sig).matrix.to_dense().numpy()
    nx, ny, nz = g.shape
    ix, iy, iz = sp.identity(nx), sp.identity(ny), sp.identity(nz)
    k = (
        0.3 * sp.kron(sp.kron(_neumann_1d(nx, 0.5), iy), iz)
        + 0.1 * sp.kron(sp.kron(ix, _neumann_1d(ny, 0.5)), iz)
        + 0.05 * sp.kron(sp.kron(ix, iy), _neumann_1d(nz, 0.5))
    )
    np.testing.assert_allclose(a, k.toarray() / (CHI * CM), atol=1e-12)


def test_rotated_tensor_is_exact_on_quadratics_and_conservative():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    g = VoxelGrid.box((4.0, 4.0, 4.0), 0.25, fibre=q[:, 0], sheet=q[:, 1])
    sig = Conductivity(0.4, 0.15, 0.05)
    k = stiffness_matrix(g, sig)
    assert abs(k - k.T).max() < 1e-12
    np.testing.assert_allclose(np.asarray(k.sum(axis=1)).ravel(), 0.0, atol=1e-12)
    tensor = (
        0.4 * np.outer(g.fibre[0], g.fibre[0])
        + 0.15 * np.outer(g.sheet[0], g.sheet[0])
        + 0.05 * np.outer(g.normal[0], g.normal[0])
    )
    b = rng.normal(size=(3, 3))
    b = b + b.T
    x = g.centres
    v = np.einsum("ni,ij,nj->n", x, b, x) + x @ rng.normal(size=3)
    a = build_operator(g, sig).matrix
    lap = -(a @ torch.from_numpy(v)).numpy()  # = div(σ∇V)/(χCm)
    interior = np.all((g.ijk >= 2) & (g.ijk < np.array(g.shape) - 2), axis=1)
    np.testing.assert_allclose(lap[interior], 2 * np.trace(tensor @ b) / (CHI * CM), rtol=1e-9)


@pytest.mark.parametrize("diffusion", ["implicit", "explicit"])
def test_cosine_mode_decays_as_the_exact_discrete_solution(diffusion):
    n, h, sigma, dt, steps, mode = 40, 0.25, 0.2, 0.01, 300, 3
    g = VoxelGrid.cable(n * h, h)
    solver = MonodomainSolver(g, Passive(), Conductivity.isotropic(sigma), dt=dt, diffusion=diffusion, cg_rtol=1e-12)
    v0 = np.cos(np.pi * mode * (np.arange(n) + 0.5) / n)
    res = solver.run(steps * dt, state=torch.from_numpy(v0)[None])
    lam = 4 * sigma / (CHI * CM) / h**2 * math.sin(math.pi * mode / (2 * n)) ** 2
    factor = (1 / (1 + dt * lam)) ** steps if diffusion == "implicit" else (1 - dt * lam) ** steps
    np.testing.assert_allclose(res.state[0].numpy(), v0 * factor, atol=1e-9)


# ------------------------------------------------------------------ stimuli
def test_sphere_and_schedule():
    g = VoxelGrid.box((6.0, 6.0, 6.0), 0.5)
    s = sphere(g, (3.0, 3.0, 3.0), 2.0, start=1.0, duration=4.0, amplitude=53.0)
    brute = np.flatnonzero(np.linalg.norm(g.centres - 3.0, axis=1) <= 2.0)
    np.testing.assert_array_equal(s.cells, brute)
    sched = StimulusSchedule([s, box(g, (0, 0, 0), (1, 1, 1), start=0.0, duration=2.0, amplitude=10.0)], g.n_cells)
    assert float(sched.current(0.5).sum()) == pytest.approx(10.0 * 8)
    assert float(sched.current(1.5).sum()) == pytest.approx(10.0 * 8 + 53.0 * len(brute))
    assert float(sched.current(5.0).sum()) == 0.0
    with pytest.raises(ConfigError, match="duration"):
        sphere(g, (3, 3, 3), 1.0, duration=0.0)


def test_schedule_current_matches_brute_force_at_any_time_order():
    """The schedule reuses its last field while the set of active pulses is unchanged; it must still
    equal a from-scratch sum at every time, queried forwards, backwards and at the pulse edges."""
    g = VoxelGrid.box((4.0, 4.0, 2.0), 0.5)
    rng = np.random.default_rng(3)
    stims = [
        Stimulus(np.sort(rng.choice(g.n_cells, 20, replace=False)), float(s), float(d), float(a), f"s{i}")
        for i, (s, d, a) in enumerate([(0.0, 2.0, 10.0), (1.0, 0.5, 53.0), (1.5, 3.0, 7.0), (1.0, 0.5, 2.0)])
    ]
    sched = StimulusSchedule(stims, g.n_cells)
    times = np.concatenate([np.arange(0.0, 5.0, 0.01), [1.0, 1.5, 2.0, 4.5, 0.0, 1.49, 4.49], np.arange(5.0, -0.1, -0.07)])
    for t in times:
        want = np.zeros(g.n_cells)
        for s in stims:
            if s.start <= t < s.start + s.duration:
                np.add.at(want, s.cells, s.amplitude)
        np.testing.assert_array_equal(sched.current(float(t)).numpy(), want, err_msg=f"t={t}")


# ------------------------------------------------------------------ cable CV (Bueno-Orovio)
BO_SIGMA = 0.1171 * CHI * CM  # D = 0.1171 mm²/ms


def _bo_cv(dx, scale=1.0, length=20.0, segment=10.0):
    return cable_speed(
        get_cell_model("bo:epi"),
        BO_SIGMA * scale,
        dx,
        0.01,
        length=length,
        stim_length=1.5,
        stim_amplitude=0.5 * 85.7,
        segment=segment,
        threshold=-40.0,
        diffusion="explicit",
    )


def test_cable_cv_matches_independent_reference_at_fine_dx():
    # Notes §2.4: independent numpy 3-point FD, same scheme and probes: 0.787 m/s at dx 0.1 mm.
    assert _bo_cv(0.1) == pytest.approx(0.787, rel=0.03)


@pytest.mark.slow
def test_cable_cv_converges_with_dx_like_the_reference():
    # Reference 0.573 / 0.747 / 0.787 m/s at 0.5 / 0.2 / 0.1 mm.
    cv = {dx: _bo_cv(dx) for dx in (0.5, 0.2, 0.1, 0.05)}
    for dx, ref in ((0.5, 0.573), (0.2, 0.747), (0.1, 0.787)):
        assert cv[dx] == pytest.approx(ref, rel=0.03)
    assert cv[0.5] < cv[0.2] < cv[0.1] < cv[0.05]
    assert cv[0.05] - cv[0.1] < cv[0.1] - cv[0.2] < cv[0.2] - cv[0.5]


def test_cable_cv_scales_as_sqrt_sigma():
    # Short cable (10 mm, probes 3-7 mm) at dx 0.1 mm, fine enough for the √ law (notes §2.4).
    base = _bo_cv(0.1, 1.0, 10.0, 4.0)
    assert _bo_cv(0.1, 2.0, 10.0, 4.0) == pytest.approx(base * math.sqrt(2.0), rel=0.05)


@pytest.mark.slow
def test_cable_cv_sqrt_law_half_and_quarter_sigma():
    base = _bo_cv(0.1)
    assert _bo_cv(0.1, 0.5) == pytest.approx(base * math.sqrt(0.5), rel=0.05)
    # D/4 gives 0.373 m/s in the reference (the √ rule would say 0.394: 5 % off at this ratio).
    assert _bo_cv(0.1, 0.25) == pytest.approx(0.373, rel=0.02)


# ------------------------------------------------------------------ calibration
def test_cable_calibration_reproduces_target_when_resimulated():
    model = get_cell_model("bo:epi")
    sigma, cv, rows = calibrate_cable(model, 0.5, 0.25, tol=0.001)
    assert abs(cv - 0.5) <= 0.001 and len(rows) <= 8
    # Re-simulated independently: explicit diffusion, longer cable.
    again = cable_speed(model, sigma, 0.25, length=30.0, diffusion="explicit")
    assert again == pytest.approx(0.5, abs=0.005)


@pytest.mark.slow
def test_slab_calibration_reproduces_targets():
    model = get_cell_model("bo:epi")
    targets = {"fibre": 0.6, "sheet": 0.4, "normal": 0.3}
    cond, _speeds, _ = calibrate_slab(model, targets, 0.5, tol=0.01)
    again = slab_speeds(model, cond, 0.5, dt=0.005)
    for k, v in targets.items():
        assert abs(again[k] - v) <= 0.015


def test_shipped_calibration_tomls_are_valid():
    files = sorted((ROOT / "models" / "calibrations").glob("*.toml"))
    assert files, "models/calibrations/ should ship at least one calibration"
    for f in files:
        cal = load_calibration(f)
        for k, target in cal.get("target", {}).items():
            assert abs(cal["measured"][k] - target) <= 0.011, (f.name, k)


@pytest.mark.slow
def test_shipped_tt06_calibration_resimulated():
    cal = load_calibration(ROOT / "models" / "calibrations" / "tt06_epi_dx0.5_control1.toml")
    speeds = slab_speeds(get_cell_model("tt06:epi"), cal["conductivity"].with_(endo_factor=1.0), 0.5, compile=True)
    for k in ("fibre", "sheet", "normal"):
        assert abs(speeds[k] - cal["target"][k]) <= 0.01


@pytest.mark.slow
def test_tor_ord_at_the_papers_conductivities_gives_the_papers_speeds():
    """Published truth: Table A1 lists, for Control-1, the conductivities MonoAlg3D's finite volumes
    needed at 0.5 mm with ToR-ORd for 0.65 / 0.53 / 0.48 m/s; ours on the same slab give those
    speeds within 5 % (the paper measures speed from the mean front displacement, we fit a line)."""
    speeds = slab_speeds(get_cell_model("tor_ord:endo"), PAPER_CONTROL1, 0.5, t_end=80.0, compile=True)
    for k, paper in (("fibre", 0.65), ("sheet", 0.53), ("normal", 0.48)):
        assert speeds[k] == pytest.approx(paper, rel=0.05), k


def test_calibration_toml_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[calibration]\ncell_model = "tt06"\ndx_mm = 0.5\ndt_ms = 0.01\n[conductivity]\nfibre = -0.1\nsheet = 0.1\nnormal = 0.1\n'
    )
    with pytest.raises(ConfigError, match="fibre"):
        load_calibration(bad)


def test_cli_calibrate_purkinje_cable(tmp_path, capsys):
    from purkinfer.cli import main

    out = tmp_path / "pk.toml"
    assert main(["calibrate", "--cell-model", "ms", "--speeds", "purkinje=0.4", "--purkinje-dx", "0.5", "--out", str(out)]) == 0
    cal = load_calibration(out)
    assert abs(cal["measured"]["purkinje"] - 0.4) <= 0.001 and cal["purkinje"] > 0
    assert main(["calibrate", "--speeds", "fibre=abc"]) == 2
    assert main(["calibrate", "--speeds", "fibre=0.5"]) == 2  # sheet and normal missing


# ------------------------------------------------------------------ Niederer benchmark
def _niederer():
    spec = importlib.util.spec_from_file_location("niederer", ROOT / "experiments" / "niederer_benchmark.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_niederer_corner_activation_coarse():
    # First 5 ms of the dx = 0.5 mm benchmark: P1 activates at ~1.2 ms in every reference code
    # (FV 1.195, FEM 1.22), and the wave has reached neither P3 nor P2 yet.
    mod = _niederer()
    g = VoxelGrid.box((20, 7, 3), 0.5)
    stim = box(g, (0, 0, 0), (1.5, 1.5, 1.5), 0.0, 2.0, 50 / 1.4)
    res = MonodomainSolver(
        g, get_cell_model("tt06:epi"), Conductivity(mod.SIGMA_L, mod.SIGMA_T, mod.SIGMA_T), [stim], threshold=0.0
    ).run(5.0)
    at = res.activation_times[g.nearest_cell([mod.POINTS["P1"], mod.POINTS["P2"], mod.POINTS["P3"]])]
    assert 1.1 < at[0] < 1.4
    assert np.isinf(at[1:]).all()


@pytest.mark.slow
def test_niederer_p8_at_half_mm_within_fv_band_and_dt_converged():
    mod = _niederer()
    a = mod.run(0.5, 0.01, compile=True)
    b = mod.run(0.5, 0.005, compile=True)
    assert 120.0 < a["P8"] < 160.0  # finite-volume reference ~142 ms (notes, table B)
    assert abs(a["P8"] - b["P8"]) < 0.5
    assert a["P1"] < a["P5"] < a["P3"] < a["P2"] and a["P8"] == max(a[f"P{i}"] for i in range(1, 10))


# ------------------------------------------------------------------ errors
def test_bad_inputs_raise_clear_errors():
    g = VoxelGrid.cable(5.0, 0.1)
    with pytest.raises(ConfigError, match="fibre"):
        Conductivity(-0.1, 0.1, 0.1)
    op = build_operator(g, Conductivity.isotropic(2.0))
    with pytest.raises(SimulationError, match="unstable.*limit"):
        MonodomainSolver(g, Passive(), op, dt=1.01 * op.explicit_dt_limit, diffusion="explicit")
    MonodomainSolver(g, Passive(), op, dt=1.01 * op.explicit_dt_limit, diffusion="implicit")
    with pytest.raises(ConfigError, match="dt"):
        MonodomainSolver(g, Passive(), op, dt=-0.01)
    solver = MonodomainSolver(g, get_cell_model("ms"), op)
    state = solver.initial_state()
    state[1, 4] = float("nan")
    with pytest.raises(SimulationError, match="'h' of cell 4"):
        solver.run(1.0, state=state)


def test_divergence_stops_with_time_and_cell():
    g = VoxelGrid.cable(2.0, 0.1)
    model = get_cell_model("tt06:epi")
    solver = MonodomainSolver(g, model, Conductivity.isotropic(0.1))
    state = solver.initial_state()
    state[model.state_index("Ki"), 7] = 0.0  # finite but unphysical: E_K blows up
    with pytest.raises(SimulationError, match=r"diverged between t=0\.000 and t=0\.010 ms at cell 7"):
        solver.run(1.0, state=state)


@pytest.mark.parametrize("bad_step", [0, 2, 4])
def test_divergence_in_diffusion_names_its_step_and_cell(bad_step):
    """A non-finite V produced by the diffusion solve (injected here) is reported after diffusion,
    in the window of the step that produced it, also when it is the run's last step."""
    g = VoxelGrid.cable(2.0, 0.1)
    solver = MonodomainSolver(g, get_cell_model("ms"), Conductivity.isotropic(0.1))
    calls = []
    diffuse = solver._diffuse

    def faulty(v):
        out, it = diffuse(v)
        if len(calls) == bad_step:
            out = out.clone()
            out[6] = math.nan
        calls.append(1)
        return out, it

    solver._diffuse = faulty
    t0, t1 = f"{bad_step * 0.01:.3f}", f"{(bad_step + 1) * 0.01:.3f}"
    with pytest.raises(SimulationError, match=rf"between t={t0} and t={t1} ms at cell 6 .*after diffusion"):
        solver.run(0.05)


# ------------------------------------------------------------------ geometry and output
def test_heart_voxelisation_keeps_volume_fibres_and_endocardium():
    from purkinfer.geometry.synthetic import synthetic_biventricle

    heart = synthetic_biventricle(4.0)
    g = VoxelGrid.from_heart(heart, 2.0)
    assert g.n_cells * g.cell_volume / 1000.0 == pytest.approx(heart.volume_ml, rel=0.1)
    assert 0 < g.endocardium.sum() < g.n_cells
    np.testing.assert_allclose(np.einsum("ni,ni->n", g.fibre, g.sheet), 0.0, atol=1e-9)
    assert set(g.coords) >= {"ab", "rt", "tm", "tv"}
    # Endocardial cubes sit at the endocardium: tm (endo 1) is high there.
    assert g.coords["tm"][g.endocardium].mean() > g.coords["tm"][~g.endocardium].mean()
    op = build_operator(g, Conductivity(0.3, 0.2, 0.1, endo_factor=4.0))
    assert op.matrix.shape == (g.n_cells, g.n_cells)


def test_voxelisation_is_exact_rasterisation_with_one_element_endocardium():
    """Cube centres inside the tetrahedra, checked by brute force on a sample of lattice points;
    the voxel volume equals the mesh volume to 1 %; the fast layer is one cube thick (every
    endocardial cube touches the outside) and lies against the endocardium (tm high)."""
    from purkinfer.geometry.synthetic import synthetic_biventricle

    heart = synthetic_biventricle(4.0)
    g = VoxelGrid.from_heart(heart, 1.0)
    assert g.n_cells * g.cell_volume / 1000.0 == pytest.approx(heart.volume_ml, rel=0.01)
    rng = np.random.default_rng(0)
    lattice = np.stack([rng.integers(0, n, 1500) for n in g.shape], 1)
    centres = g.origin + (lattice + 0.5) * g.dx
    x = heart.nodes[heart.tetrahedra]
    tinv = np.linalg.inv(np.transpose(x[:, 1:] - x[:, :1], (0, 2, 1)))
    inside = np.zeros(len(centres), bool)
    for i in range(0, len(centres), 50):
        lam = np.einsum("mij,pmj->pmi", tinv, centres[i : i + 50, None, :] - x[None, :, 0])
        inside[i : i + 50] = ((lam >= -1e-9).all(2) & (lam.sum(2) <= 1 + 1e-9)).any(1)
    active = g.lattice_index[tuple(lattice.T)] >= 0
    assert inside.sum() > 100 and np.array_equal(active, inside)
    endo = np.flatnonzero(g.endocardium)
    assert endo.size > 0
    touches = np.zeros(g.n_cells, bool)
    for off in np.vstack([np.eye(3, dtype=np.int64), -np.eye(3, dtype=np.int64)]):
        touches |= g.neighbour(off) < 0
    assert touches[endo].all()
    assert np.median(g.coords["tm"][endo]) > 0.8 > np.median(g.coords["tm"][touches & ~g.endocardium])


@pytest.mark.slow
def test_dti004_voxelisation_keeps_the_mesh_volume():
    data = ROOT.parent / "shared" / "data" / "camps-dti004-biv-clinical-ecg"
    if not data.exists():
        pytest.skip(f"DTI004 data not found at {data}")
    from purkinfer.subjects import load_subject

    heart = load_subject("dti004").heart
    g = VoxelGrid.from_heart(heart, 0.5)
    assert g.n_cells * g.cell_volume / 1000.0 == pytest.approx(heart.volume_ml, rel=0.005)
    assert 0.03 < g.endocardium.mean() < 0.15


def test_vtu_snapshot_roundtrip(tmp_path):
    meshio = pytest.importorskip("meshio")
    from purkinfer.monodomain.outputs import write_vtu

    g = VoxelGrid.box((2.0, 1.0, 1.0), 0.5)
    values = np.arange(g.n_cells, dtype=float)
    path = write_vtu(tmp_path / "v.vtu", g, {"Vm": values})
    mesh = meshio.read(path)
    assert mesh.cells[0].data.shape == (g.n_cells, 8)
    np.testing.assert_allclose(mesh.cell_data["Vm"][0], values)
    centres = mesh.points[mesh.cells[0].data].mean(1)
    np.testing.assert_allclose(centres, g.centres, atol=1e-12)


def test_pseudo_ecg_from_voxel_vm_uses_the_eikonal_lead_field():
    from purkinfer.forward.ecg import PseudoECG
    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.monodomain.outputs import pseudo_ecg

    heart = synthetic_biventricle(4.0)
    g = VoxelGrid.from_heart(heart, 2.0)
    op = PseudoECG(heart)
    t = np.arange(6) * 1.0
    uniform = pseudo_ecg(op, g, heart, np.full((6, g.n_cells), -85.0), t)
    rng = np.random.default_rng(1)
    vm = rng.normal(-40.0, 30.0, size=(6, g.n_cells))
    ecg = pseudo_ecg(op, g, heart, vm, t)
    # Independent mapping: brute-force nearest voxel centre of each heart node.
    from scipy.spatial.distance import cdist

    nearest = np.concatenate([cdist(chunk, g.centres).argmin(1) for chunk in np.array_split(heart.nodes, 20)])
    node_vm = vm[:, nearest]
    direct = op.from_vm(node_vm).data
    np.testing.assert_allclose(np.asarray(ecg.data), np.asarray(direct), rtol=1e-5, atol=1e-4)
    assert np.abs(np.asarray(uniform.data)).max() < 1e-4 * np.abs(np.asarray(ecg.data)).max()
    assert ecg.sampling_hz == pytest.approx(1000.0)
    with pytest.raises(ConfigError, match="uniformly"):
        pseudo_ecg(op, g, heart, vm, np.array([0.0, 1.0, 3.0, 4.0, 5.0, 6.0]))


@pytest.mark.slow
def test_fast_endocardial_factor_reaches_target():
    from purkinfer.monodomain.calibration import calibrate_endo_factor

    model = get_cell_model("bo:epi")
    k, cv, _ = calibrate_endo_factor(model, 0.15, 1.2, 0.5, tol=0.01)
    assert k > 1.0 and abs(cv - 1.2) <= 0.01
    assert cable_speed(model, 0.15 * k, 0.5, length=30.0) == pytest.approx(1.2, abs=0.02)


def test_ionic_chunks_give_the_unchunked_run_exactly():
    grid = VoxelGrid.box((4.0, 2.0, 1.0), 0.5)  # 64 cells: chunks of 24 (the last one overlaps)
    stim = box(grid, (0, 0, 0), (1.0, 2.0, 1.0), 0.0, 2.0, 50.0)
    runs = [
        MonodomainSolver(
            grid, get_cell_model("tt06:epi"), Conductivity(0.13, 0.017, 0.017), [stim], dt=0.02, ionic_chunk=chunk
        ).run(4.0)
        for chunk in (None, 24)
    ]
    assert torch.equal(runs[0].state, runs[1].state)
    assert np.array_equal(runs[0].activation_times, runs[1].activation_times)
    assert np.isfinite(runs[0].activation_times).any()
    with pytest.raises(ConfigError, match="ionic_chunk"):
        MonodomainSolver(grid, get_cell_model("ms"), Conductivity(0.13, 0.017, 0.017), [stim], ionic_chunk=0)


def test_building_operators_and_solvers_gives_no_sparse_csr_warning():
    """torch warns once per process when a CSR tensor is first built; the package filters that
    notice where it builds them (no global filter), so a fresh process building the operator, a
    tissue solver and a coupled solver records none."""
    import subprocess
    import sys

    code = """
import warnings
import numpy as np
from purkinfer.monodomain import (Conductivity, CoupledSolver, MonodomainSolver, PurkinjeDomain, VoxelGrid,
                                  build_operator, get_cell_model)
def global_filters():
    return [f for f in warnings.filters if f[0] == "ignore" and issubclass(UserWarning, f[2])
            and (f[1] is None or f[1].match("Sparse CSR tensor support is in beta state"))]
import purkinfer.pipeline  # noqa: F401 -- importing the whole package installs no filter
assert not global_filters(), global_filters()
with warnings.catch_warnings(record=True) as seen:
    warnings.simplefilter("always")
    grid = VoxelGrid.box((2.0, 1.0, 1.0), 0.5)
    model = get_cell_model("mitchell_schaeffer")
    build_operator(grid, Conductivity(0.2, 0.1, 0.1)).implicit_system(0.05)
    MonodomainSolver(grid, model, Conductivity(0.2, 0.1, 0.1), dt=0.05).run(0.1)
    cable = PurkinjeDomain.cable((0.5, 0.5, 3.0), (0.5, 0.5, 1.1), dx=0.1, sigma=1.0)
    CoupledSolver(grid, model, Conductivity.isotropic(0.2), cable, model, r_pmj=500.0, n_pmj=2,
                  dt=0.01).run(0.05)
sparse = [str(w.message) for w in seen if "Sparse" in str(w.message)]
assert not sparse, sparse
assert not global_filters(), global_filters()
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_run_sets_its_threads_only_while_it_runs():
    """``threads`` holds during the run (seen from inside the ionic step) and the previous count
    comes back afterwards, for the tissue and the coupled solver."""
    from purkinfer.monodomain import CoupledSolver, PurkinjeDomain

    class Counting(Passive):
        def step(self, state, i_stim, dt):
            seen.append(torch.get_num_threads())
            return super().step(state, i_stim, dt)

    grid = VoxelGrid.box((2.0, 1.0, 1.0), 0.5)
    torch.set_num_threads(2)
    seen = []
    MonodomainSolver(grid, Counting(), Conductivity(0.2, 0.1, 0.1), dt=0.05, threads=1).run(0.1)
    assert set(seen) == {1} and torch.get_num_threads() == 2
    cable = PurkinjeDomain.cable((0.5, 0.5, 3.0), (0.5, 0.5, 1.1), dx=0.1, sigma=1.0)
    seen = []
    CoupledSolver(grid, Counting(), Conductivity.isotropic(0.2), cable, Counting(), r_pmj=500.0, n_pmj=2, dt=0.01).run(
        0.03, threads=1
    )
    assert set(seen) == {1} and torch.get_num_threads() == 2
    with pytest.raises(ConfigError, match="threads"):
        MonodomainSolver(grid, Counting(), Conductivity(0.2, 0.1, 0.1), threads=0)
