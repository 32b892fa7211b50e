"""``purkinfer score``: its activation error against an independent computation on a hand-built
truth and posterior (the offset as the L1-optimal shift found by scipy, a region by hand), and the
degenerate virtual patient — made by the Eikonal itself and scored against a posterior holding the
same activation — scored with zero error, zero breakthrough distance and PCC 1."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy import optimize

from purkinfer.forward.activation import Activation
from purkinfer.infer import ParameterLayout, Posterior

SPEEDS = ("fibre", "sheet", "normal", "endo_dense", "endo_sparse")


def _posterior(speed_rows, root_nodes, root_times, weights=None, discrepancy=None):
    """A population over one root set (every candidate a root) with the given speed rows."""
    k = len(root_nodes)
    theta = torch.tensor([[*row, *([1.0] * k)] for row in speed_rows], dtype=torch.float64)
    n = len(speed_rows)
    w = torch.full((n,), 1.0 / n, dtype=torch.float64) if weights is None else torch.as_tensor(weights, dtype=torch.float64)
    d = torch.arange(n, dtype=torch.float64) if discrepancy is None else torch.as_tensor(discrepancy, dtype=torch.float64)
    return Posterior(
        layout=ParameterLayout(SPEEDS, k),
        theta=theta,
        discrepancy=d,
        weights=w / w.sum(),
        candidate_nodes=np.asarray(root_nodes),
        candidate_times=np.asarray(root_times, float),
    )


def _roots(heart):
    """One LV and one RV endocardial root far apart (both are breakthrough sites)."""
    lv = np.flatnonzero(heart.lv_endocardium)
    rv = np.flatnonzero(heart.rv_endocardium)
    return [int(lv[len(lv) // 2]), int(rv[len(rv) // 3])], [0.0, 4.0]


@pytest.fixture(scope="module")
def eikonal_patient(tmp_path_factory, synthetic_heart):
    from purkinfer.pipeline.virtual_patient import VirtualPatientOptions, synthesize

    nodes, times = _roots(synthetic_heart)
    act = Activation({"fibre": 0.6, "sheet": 0.42, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}, nodes, times)
    folder = tmp_path_factory.mktemp("vp") / "eikonal"
    synthesize("synthetic:4", params=act, out=folder, options=VirtualPatientOptions(model="eikonal"))
    return folder, act


def test_the_eikonal_virtual_patient_is_scored_with_zero_error(eikonal_patient, tmp_path):
    from purkinfer.pipeline.score import score

    folder, act = eikonal_patient
    truth = json.loads((folder / "truth.json").read_text())
    assert {s["node"] for s in truth["breakthrough_sites"]} == set(act.root_nodes.tolist())
    row = [act.speeds[n] for n in SPEEDS]
    post = _posterior([row, row, row], act.root_nodes, act.root_times)
    post.save(tmp_path / "inf")
    s = score(folder, tmp_path / "inf", out=tmp_path / "score")
    for key in ("best", "posterior_mean"):
        a = s["activation"][key]
        assert a["mae_ms"] == pytest.approx(0.0, abs=1e-3) and a["p90_ms"] == pytest.approx(0.0, abs=1e-3)
        for region in ("lv_endocardium", "rv_endocardium", "septum", "epicardium"):
            assert a["regions"][region]["nodes"] > 0 and a["regions"][region]["mae_ms"] == pytest.approx(0.0, abs=1e-3)
    assert s["breakthrough"]["site_to_root"]["max"] == 0.0 and s["breakthrough"]["root_to_site"]["max"] == 0.0
    assert s["qrs_pcc"]["ecg"]["best"] == pytest.approx(1.0, abs=1e-6)
    assert s["qrs_pcc"]["ecg"]["population"] == pytest.approx(1.0, abs=1e-6)
    assert s["speeds"]["fibre"]["best"] == pytest.approx(s["speeds"]["fibre"]["measured"])
    assert s["calibration"]["coverage_90"] == 1.0  # a degenerate interval that holds the truth exactly
    assert (tmp_path / "score" / "score.png").is_file() and (tmp_path / "score" / "score.json").is_file()
    # Both folders have their report: the virtual patient's, and the score's linking back to it.
    from purkinfer.pipeline.report import folder_kind

    assert folder_kind(folder) == "virtual_patient" and (folder / "report.html").is_file()
    assert folder_kind(tmp_path / "score") == "score"
    page = (tmp_path / "score" / "report.html").read_text()
    assert "Score of the virtual patient" in page and "report.html" in page


def test_activation_error_equals_an_independent_computation(eikonal_patient, synthetic_heart, tmp_path):
    """A hand-built truth (the virtual patient's LAT, perturbed node by node and shifted by 7 ms)
    and a posterior of three particles at other speeds: the score's best-particle and
    posterior-mean errors equal numpy's, with the offset found by scipy as the shift that
    minimises the mean absolute error and the LV endocardium taken from the heart."""
    import meshio

    from purkinfer.pipeline.predict import predictive
    from purkinfer.pipeline.score import score

    folder, act = eikonal_patient
    hand = tmp_path / "truth"
    hand.mkdir()
    for name in ("ecg.csv", "ecg_clean.csv", "truth.json"):
        (hand / name).write_bytes((folder / name).read_bytes())
    mesh = meshio.read(folder / "truth_lat.vtu")
    rng = np.random.default_rng(3)
    true = np.asarray(mesh.point_data["lat"], float) + rng.normal(0.0, 4.0, synthetic_heart.n_nodes) + 7.0
    true = np.clip(true, 0.0, None)
    meshio.write(hand / "truth_lat.vtu", meshio.Mesh(mesh.points, mesh.cells, point_data={"lat": true}))
    rows = [[act.speeds[n] * f for n in SPEEDS] for f in (0.8, 1.1, 1.3)]
    post = _posterior(rows, act.root_nodes, act.root_times, weights=[0.5, 0.3, 0.2], discrepancy=[2.0, 1.0, 3.0])
    post.save(tmp_path / "inf")
    s = score(hand, tmp_path / "inf", out=tmp_path / "score")

    lat = predictive(synthetic_heart, post)["lat"]  # the particles' LAT, from the predictive
    w = np.array([0.5, 0.3, 0.2])
    lv = np.asarray(synthetic_heart.lv_endocardium)
    for key, inferred in (("best", lat[1]), ("posterior_mean", (w[:, None] * lat).sum(0))):
        res = optimize.minimize_scalar(lambda c, x=inferred: np.mean(np.abs(x - c - true)), bounds=(-100, 100), method="bounded")
        err = np.abs(inferred - res.x - true)
        got = s["activation"][key]
        assert got["mae_ms"] == pytest.approx(res.fun, abs=1e-3)
        assert got["p90_ms"] == pytest.approx(np.percentile(err, 90), abs=0.02)
        assert got["regions"]["lv_endocardium"]["mae_ms"] == pytest.approx(err[lv].mean(), abs=0.02)
        assert got["regions"]["lv_endocardium"]["nodes"] == int(lv.sum())
    assert s["activation"]["best"]["mae_ms"] > 1.0  # the errors are not trivially zero


def test_score_refuses_a_folder_that_is_not_a_virtual_patient(tmp_path, eikonal_patient):
    from purkinfer.cli import main

    _, act = eikonal_patient
    row = [act.speeds[n] for n in SPEEDS]
    _posterior([row], act.root_nodes, act.root_times).save(tmp_path / "inf")
    (tmp_path / "empty").mkdir()
    assert (
        main(["score", "--truth", str(tmp_path / "empty"), "--posterior", str(tmp_path / "inf"), "--out", str(tmp_path / "o")])
        == 2
    )
    assert not (tmp_path / "o").exists()
