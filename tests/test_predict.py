"""Posterior predictive: weighted quantiles against an analytic distribution, LAT uncertainty
where particles agree and where they do not, and the files `purkinfer predict` writes."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch
from scipy import stats

from purkinfer.infer import ParameterLayout, Posterior
from purkinfer.pipeline.predict import predictive, run_predict, weighted_quantiles
from purkinfer.subjects import Subject


def test_weighted_quantiles_match_the_analytic_target_distribution():
    """Importance-weighted draws of N(0, 2^2) towards N(1, 1): the weighted quantiles are those of
    N(1, 1) within Monte Carlo error."""
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 2.0, 200_000)
    w = stats.norm(1.0, 1.0).pdf(x) / stats.norm(0.0, 2.0).pdf(x)
    q = [0.05, 0.5, 0.95]
    got = weighted_quantiles(x[:, None], q, w / w.sum())[:, 0]
    np.testing.assert_allclose(got, stats.norm(1.0, 1.0).ppf(q), atol=0.02)


@pytest.fixture(scope="module")
def heart(synthetic_heart):
    return synthetic_heart


BASE = (0.65, 0.42, 0.48, 1.5, 1.0)  # fibre, sheet, normal, endo_dense, endo_sparse (mm/ms)


def _posterior(scales, root):
    """A population with one root set (``root`` at 0 ms) and all five speeds scaled by ``scales``."""
    layout = ParameterLayout(("fibre", "sheet", "normal", "endo_dense", "endo_sparse"), 1)
    theta = torch.tensor([[*(v * s for v in BASE), 1.0] for s in scales], dtype=torch.float64)
    n = len(scales)
    return Posterior(
        layout=layout,
        theta=theta,
        discrepancy=torch.zeros(n, dtype=torch.float64),
        weights=torch.full((n,), 1.0 / n, dtype=torch.float64),
        candidate_nodes=np.array([root]),
        candidate_times=np.array([0.0]),
    )


def test_lat_std_is_zero_where_particles_agree_and_grows_away_from_the_root(heart):
    """One root set: identical particles give LAT std 0 everywhere; speeds scaled by s give
    LAT_i / s exactly (shortest paths scale with 1/speed), so std_i = mean_i * std(1/s)/mean(1/s):
    zero at the root, growing with the activation time (and so with distance)."""
    root = int(np.flatnonzero(heart.lv_endocardium)[0])
    same = predictive(heart, _posterior([1.0] * 6, root))
    assert float(np.abs(same["lat_std"]).max()) == 0.0
    np.testing.assert_allclose(same["ecg_quantiles"][0], same["ecg_quantiles"][2], atol=0)
    scales = np.linspace(0.85, 1.15, 8)
    spread = predictive(heart, _posterior(scales, root))
    assert spread["lat_std"][root] == 0.0  # the root fires at its own time in every particle
    ratio = np.std(1 / scales) / np.mean(1 / scales)
    np.testing.assert_allclose(spread["lat_std"], ratio * spread["lat_mean"], rtol=1e-4, atol=1e-4)
    distance = np.linalg.norm(heart.nodes - heart.nodes[root], axis=1)
    assert stats.spearmanr(distance, spread["lat_std"]).statistic > 0.8
    assert (spread["lat_q05"] <= spread["lat_mean"] + 1e-9).all() and (spread["lat_mean"] <= spread["lat_q95"] + 1e-9).all()


def test_predict_writes_its_files(tmp_path, heart):
    root = int(np.flatnonzero(heart.rv_endocardium)[3])
    post = _posterior(np.linspace(0.9, 1.1, 5), root)
    post.save(tmp_path / "run")
    s = run_predict(Subject("synthetic:4", heart), tmp_path / "run", tmp_path / "pred", particles=16, seed=1)
    for name in (
        "ecg_band.csv",
        "ecg_band.png",
        "lat_uncertainty.vtu",
        "lat_std.png",
        "root_probability.vtp",
        "roots.png",
        "speeds.png",
        "summary.json",
    ):
        assert (tmp_path / "pred" / name).is_file(), name
    with open(tmp_path / "pred" / "ecg_band.csv") as fh:
        header = next(csv.reader(fh))
    assert header[0] == "time_ms" and {"I_median", "I_q05", "I_q95", "V6_q95"} <= set(header)
    assert s["particles"] == 16 and s["root_count_probability"] == {1: 1.0}
    import meshio

    mesh = meshio.read(tmp_path / "pred" / "lat_uncertainty.vtu")
    assert {"lat_mean", "lat_std", "lat_q05", "lat_q95"} <= set(mesh.point_data)
