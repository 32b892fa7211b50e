"""``purkinfer synthesize``: the measured tissue speeds against the calibration's targets on a slab,
noise at the requested SNR, electrodes moved by the requested distance, options refused before any
work, and (slow) a monodomain virtual patient on the synthetic heart."""

from __future__ import annotations

import json

import numpy as np
import pytest

from purkinfer.errors import ConfigError
from purkinfer.forward.activation import Activation
from purkinfer.signals import ECG

SPEEDS = {"fibre": 0.6, "sheet": 0.42, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}


def _activation(heart):
    lv = np.flatnonzero(heart.lv_endocardium)
    rv = np.flatnonzero(heart.rv_endocardium)
    return Activation(SPEEDS, [int(lv[len(lv) // 2]), int(rv[len(rv) // 3])], [0.0, 4.0])


def test_measured_speeds_agree_with_the_calibration_on_a_slab(tmp_path):
    """The twin's calibrated conductivities (Mitchell–Schaeffer, dx 1 mm) on the calibration's
    20 × 7 × 7 mm slab, stimulated at a corner as it is: the speeds :func:`tissue_velocities`
    measures (cells beyond 3 mm of the stimulus, as the calibration probes) are the calibration's
    targets within 5 % along the fibre and the sheet. Along the normal the tissue is faster than
    its target: the calibration measures that speed 3–6 mm from the corner, where the front is
    still curved and slow, so its conductivity carries a flatter front faster than asked."""
    from purkinfer.monodomain import Conductivity, MonodomainSolver, VoxelGrid, get_cell_model
    from purkinfer.monodomain.stimuli import box
    from purkinfer.pipeline.twin import TwinOptions
    from purkinfer.pipeline.twin.calibration import conductivity_calibration
    from purkinfer.pipeline.virtual_patient import source_cells, tissue_velocities

    options = TwinOptions(cell_model="ms", purkinje_model="ms", dx=1.0, dt=0.05)
    target = {"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endocardial": 1.2}
    c = conductivity_calibration(options, target, tmp_path / "cache")["conductivity"]
    grid = VoxelGrid.box((20.0, 7.0, 7.0), 1.0)
    stim = box(grid, (0, 0, 0), (1.5,) * 3, start=0.0, duration=2.0, amplitude=50.0)
    sigma = Conductivity(c["fibre"], c["sheet"], c["normal"])
    solver = MonodomainSolver(grid, get_cell_model("ms"), sigma, [stim], dt=0.05, threshold=-50.0, threads=1)
    lat = solver.run(150.0, stop_when_activated=True).activation_times
    got = tissue_velocities(grid, lat, source_cells(grid, [(0.0, 0.0, 0.0)], 3.0))
    for axis in ("fibre", "sheet"):
        assert got[f"{axis}_cells"] >= 5
        assert got[axis] == pytest.approx(target[axis], rel=0.05), (axis, got)
    assert target["normal"] < got["normal"] < 1.2 * target["normal"], got


def test_tissue_velocities_of_a_plane_eikonal_field_are_exact():
    """LAT of plane fronts in an analytic anisotropic medium (T = x·n / v(n)) gives each speed back."""
    from purkinfer.monodomain import VoxelGrid
    from purkinfer.pipeline.virtual_patient import tissue_velocities

    grid = VoxelGrid.box((10.0, 10.0, 10.0), 1.0)
    x = grid.centres
    for axis, e, v in (("fibre", [1, 0, 0], 0.6), ("sheet", [0, 1, 0], 0.4), ("normal", [0, 0, 1], 0.25)):
        got = tissue_velocities(grid, x @ np.asarray(e, float) / v)
        assert got[axis] == pytest.approx(v, rel=1e-9)


@pytest.fixture(scope="module")
def noisy_patient(tmp_path_factory, synthetic_heart):
    from purkinfer.pipeline.virtual_patient import VirtualPatientOptions, synthesize

    folder = tmp_path_factory.mktemp("vp") / "noisy"
    options = VirtualPatientOptions(model="eikonal", snr_db=15.0, electrode_shift_mm=12.0, seed=4)
    synthesize("synthetic:4", params=_activation(synthetic_heart), out=folder, options=options)
    return folder


def test_noise_has_the_requested_snr(noisy_patient):
    ecg, clean = ECG.from_csv(noisy_patient / "ecg.csv"), ECG.from_csv(noisy_patient / "ecg_clean.csv")
    x, s = np.asarray(ecg.data)[0], np.asarray(clean.data)[0]
    noise = x - s
    snr = 10 * np.log10((s**2).mean(1) / (noise**2).mean(1))
    np.testing.assert_allclose(snr, 15.0, atol=0.5)
    assert np.abs(noise).max() > 0 and abs(float(np.corrcoef(noise[0], noise[1])[0, 1])) < 0.5  # noise, not a copy


def test_electrodes_move_by_the_requested_distance(noisy_patient, synthetic_heart, tmp_path):
    from purkinfer.forward import Simulator
    from purkinfer.forward.activation import batch

    truth = json.loads((noisy_patient / "truth.json").read_text())
    moved, mesh = truth["electrodes_mm"], truth["electrodes_mesh_mm"]
    centre = synthetic_heart.nodes.mean(0)
    assert set(moved) == set(mesh) == set(synthetic_heart.electrodes)
    for name in mesh:
        step = np.subtract(moved[name], mesh[name])
        assert np.linalg.norm(step) == pytest.approx(12.0, abs=1e-9)
        radial = np.subtract(mesh[name], centre)
        assert abs(step @ radial) / (np.linalg.norm(step) * np.linalg.norm(radial)) < 1e-9  # tangent
    # the ECG is that of the moved electrodes (lead field recomputed), not of the mesh's
    clean = np.asarray(ECG.from_csv(noisy_patient / "ecg_clean.csv").data)[0]
    act = Activation.from_dict(truth["activation"])
    at = synthetic_heart.replace(electrodes={k: np.asarray(v) for k, v in moved.items()})
    for heart, same in ((at, True), (synthetic_heart, False)):
        run = Simulator(heart, ECG.from_csv(noisy_patient / "ecg.csv").leads, normalise=False, duration_ms=300).simulate(
            *batch([act])
        )
        ref = run.ecg.data.detach().numpy()[0][:, : clean.shape[1]]
        assert np.allclose(ref, clean, rtol=1e-5, atol=1e-6 * np.abs(clean).max()) == same


@pytest.mark.parametrize(
    ("flag", "value", "field"),
    [("--snr-db", "nan", "--snr-db"), ("--electrode-shift-mm", "-1", "--electrode-shift-mm"), ("--model", "bidomain", "--model")],
)
def test_bad_options_are_one_error_line_before_any_work(tmp_path, capsys, flag, value, field):
    from purkinfer.cli import main

    params = tmp_path / "p.json"
    Activation(SPEEDS, [10], [0.0]).write(params)
    out = tmp_path / "out"
    assert main(["synthesize", "synthetic:4", "--params", str(params), flag, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("purkinfer synthesize: error:") and field in err[0]
    assert not out.exists()


def test_options_are_checked():
    from purkinfer.pipeline.virtual_patient import VirtualPatientOptions

    with pytest.raises(ConfigError, match="--sampling-hz"):
        VirtualPatientOptions(sampling_hz=100.0)
    with pytest.raises(ConfigError, match="--conduction-system"):
        VirtualPatientOptions(conduction_system="his")
    with pytest.raises(ConfigError, match="--baseline-wander-mv"):
        VirtualPatientOptions(baseline_wander_mv=-0.1)


def test_a_block_drops_the_roots_it_affects(synthetic_heart):
    from purkinfer.pipeline.recipes import load_conduction
    from purkinfer.pipeline.virtual_patient import blocked_activation

    act = _activation(synthetic_heart)
    lbbb = blocked_activation(synthetic_heart, act, load_conduction("lbbb"))
    assert lbbb.root_nodes.tolist() == [act.root_nodes[1]]  # the RV root only
    assert blocked_activation(synthetic_heart, act, load_conduction("pk200")) is act
    with pytest.raises(ConfigError, match="blocks every root"):
        blocked_activation(synthetic_heart, Activation(SPEEDS, [act.root_nodes[1]], [0.0]), load_conduction("rbbb"))


@pytest.mark.slow
def test_a_monodomain_virtual_patient_on_the_synthetic_heart(tmp_path, synthetic_heart):
    """Roots stimulated in Mitchell–Schaeffer tissue at dx 2 mm: QRS matched to the Eikonal's, an
    ECG holding QRS and ST start at the requested rate, LAT on every node, the breakthroughs at the
    roots, and the same files for the same seed."""
    from purkinfer.pipeline.twin import TwinOptions
    from purkinfer.pipeline.virtual_patient import VirtualPatientOptions, synthesize

    twin = TwinOptions(cell_model="ms", purkinje_model="ms", dx=2.0, purkinje_dx=0.2, endo_layer_cubes=1, max_runs=6)
    options = VirtualPatientOptions(
        conduction_system="roots", twin=twin, snr_db=20.0, sampling_hz=500.0, calibration_cache=str(tmp_path / "cache")
    )
    act = _activation(synthetic_heart)
    s = synthesize("synthetic:4", params=act, out=tmp_path / "a", options=options)
    truth = json.loads((tmp_path / "a" / "truth.json").read_text())
    assert s["kind"] == "virtual_patient" and truth["monodomain"]["qrs_matched"]
    ecg = ECG.from_csv(tmp_path / "a" / "ecg.csv")
    assert ecg.sampling_hz == pytest.approx(500.0) and ecg.duration_ms >= truth["qrs_duration_ms"] + 35.0
    sites = np.array([x["position_mm"] for x in truth["breakthrough_sites"]])
    roots = synthetic_heart.nodes[act.root_nodes]
    assert np.sqrt(((roots[:, None] - sites[None]) ** 2).sum(-1)).min(1).max() < 6.0  # a site at each root
    assert truth["lat_ms"]["unactivated_nodes"] == 0
    synthesize("synthetic:4", params=act, out=tmp_path / "b", options=options)
    assert (tmp_path / "a" / "ecg.csv").read_bytes() == (tmp_path / "b" / "ecg.csv").read_bytes()
