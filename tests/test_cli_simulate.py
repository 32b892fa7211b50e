"""`purkinfer simulate`: outputs, their contents, and PARAMS.json validation."""

import json

import meshio
import numpy as np
import pytest
from box_meshes import box_heart
from ecg_reference import standard_electrodes

from purkinfer.cli import main
from purkinfer.errors import ConfigError, InputFileError
from purkinfer.pipeline.simulate import load_parameters, simulate_to_folder
from purkinfer.signals import ECG, STANDARD_LEADS
from purkinfer.subjects import Subject

SPEEDS = {"fibre": 0.5, "sheet": 0.5, "normal": 0.5, "endo_dense": 0.5, "endo_sparse": 0.5}


@pytest.fixture(scope="module")
def subject():
    h = box_heart((12, 8, 6), spacing=1.0, electrodes=standard_electrodes((6, 4, 3), 80.0))
    return Subject("box", h, None, "test")


def write_params(tmp_path, speeds=SPEEDS, roots=({"node": 0, "time": 2.0},), **extra):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"speeds": speeds, "roots": list(roots), **extra}))
    return path


def test_simulate_writes_activation_ecg_figure_and_summary(tmp_path, subject):
    far = int(np.argmax(np.linalg.norm(subject.heart.nodes, axis=1)))
    params = write_params(tmp_path, roots=[{"node": 0, "time": 2.0}, {"node": far, "time": 7.5}])
    out = tmp_path / "run"
    summary = simulate_to_folder(subject, params, out, duration_ms=60)
    mesh = meshio.read(out / "activation.vtu")
    lat = np.asarray(mesh.point_data["lat"])
    np.testing.assert_allclose(mesh.points, subject.heart.nodes)
    # isotropic 0.5 mm/ms from two point sources (shifted so the first fires at 0): analytic
    # times within the graph's metrication error (a few %), and the roots keep their times
    x = subject.heart.nodes
    exact = np.minimum(np.linalg.norm(x - x[0], axis=1) / 0.5, 5.5 + np.linalg.norm(x - x[far], axis=1) / 0.5)
    assert lat[0] == 0.0 and lat[far] == pytest.approx(5.5, abs=1e-4)
    assert np.abs(lat - exact).mean() < 0.04 * exact.mean()
    ecg = ECG.from_csv(out / "ecg.csv")
    assert ecg.leads == STANDARD_LEADS and ecg.samples == 60 and ecg.sampling_hz == 1000
    assert (out / "ecg.png").stat().st_size > 10_000
    saved = json.loads((out / "summary.json").read_text())
    assert saved == summary
    assert saved["max_lat_ms"] == pytest.approx(lat.max(), abs=1e-4)
    assert saved["qrs_duration_ms"] == pytest.approx(lat.max(), abs=1e-4)  # earliest root at 0
    assert saved["backend"] == "numba" and saved["wall_time_s"] > 0


@pytest.mark.parametrize(
    "change, field",
    [
        ({"speeds": {**SPEEDS, "sheet": -0.1}}, "speeds.sheet"),
        ({"speeds": {k: v for k, v in SPEEDS.items() if k != "normal"}}, "speeds"),
        ({"speeds": {**SPEEDS, "transmural": 0.3}}, "speeds"),
        ({"roots": [{"node": 10**6, "time": 0.0}]}, "roots[0].node"),
        ({"roots": [{"node": 3, "time": "soon"}]}, "roots[0].time"),
        ({"roots": [{"node": 3}]}, "roots[0]"),
        ({"roots": []}, "roots"),
        ({"purkinje": 1}, "purkinje"),
    ],
)
def test_bad_params_name_the_file_and_key(tmp_path, subject, change, field):
    path = write_params(tmp_path, **change)
    with pytest.raises(ConfigError) as info:
        load_parameters(path, subject.heart)
    assert str(path) in str(info.value) and f"'{field}'" in str(info.value)


def test_unreadable_params_are_input_errors(tmp_path, subject):
    with pytest.raises(InputFileError, match="not found"):
        load_parameters(tmp_path / "missing.json", subject.heart)
    bad = tmp_path / "bad.json"
    bad.write_text("{speeds: 1")
    with pytest.raises(InputFileError, match="not valid JSON"):
        load_parameters(bad, subject.heart)


@pytest.mark.slow  # building the synthetic biventricle takes ~40 s on a busy 2-core machine
def test_cli_end_to_end_on_the_synthetic_heart(tmp_path, capsys):
    try:
        from purkinfer.subjects import load_subject

        heart = load_subject("synthetic").heart
    except ImportError as exc:
        pytest.skip(f"synthetic heart not available yet ({exc})")
    lv = int(np.flatnonzero(heart.lv_endocardium)[0])
    rv = int(np.flatnonzero(heart.rv_endocardium)[0])
    params = write_params(
        tmp_path,
        speeds={**SPEEDS, "fibre": 0.65, "endo_dense": 1.5, "endo_sparse": 1.0},
        roots=[{"node": lv, "time": 0.0}, {"node": rv, "time": 5.0}],
    )
    out = tmp_path / "synthetic"
    assert main(["simulate", "synthetic", "--params", str(params), "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert 20 < summary["qrs_duration_ms"] < 200 and summary["unreached_nodes"] == 0
    for name in ("activation.vtu", "ecg.csv", "ecg.png", "summary.json"):
        assert (out / name).is_file()
    bad = write_params(tmp_path, roots=[{"node": heart.n_nodes, "time": 0.0}])
    assert main(["simulate", "synthetic", "--params", str(bad), "--out", str(out)]) == 2
    assert "roots[0].node" in capsys.readouterr().err
