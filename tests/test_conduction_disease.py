"""Bundle-branch and fascicular blocks: which candidate roots a block removes or delays, the
activation statistics clinicians read LBBB by, and (slow) telling LBBB from normal conduction on
synthetic truths."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from purkinfer.errors import ConfigError
from purkinfer.forward import Activation
from purkinfer.pipeline import HeartProblem, load_conduction
from purkinfer.pipeline.disease import compare_conduction
from purkinfer.pipeline.recipes import Recipe
from purkinfer.pipeline.simulate import simulated_qrs
from purkinfer.pipeline.summaries import SEPTUM_HALF_WIDTH, SEPTUM_RT, activation_statistics

SPEEDS = {"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}


@pytest.fixture(scope="module")
def heart(synthetic_heart):
    return synthetic_heart


@pytest.fixture(scope="module")
def normal_problem(heart):
    target = simulated_qrs(heart, Activation(SPEEDS, [int(np.flatnonzero(heart.rv_endocardium)[0])], [0.0]))
    recipe = Recipe.from_dict({"prior": {"roots": {"count_min": 1, "count_max": 3, "count_mean": 2.0}}})
    return target, recipe, HeartProblem(heart, target, recipe, load_conduction("pk200"))


def test_complete_bundle_blocks_remove_that_ventricles_roots(heart, normal_problem):
    target, recipe, normal = normal_problem
    lv, rv = normal.candidate_ventricle == 0, normal.candidate_ventricle == 1
    lbbb = HeartProblem(heart, target, recipe, load_conduction("lbbb"), system=normal.system)
    rbbb = HeartProblem(heart, target, recipe, load_conduction("rbbb"), system=normal.system)
    np.testing.assert_array_equal(lbbb.candidates, normal.candidates[rv])
    np.testing.assert_array_equal(rbbb.candidates, normal.candidates[lv])
    np.testing.assert_array_equal(lbbb.candidate_times, normal.candidate_times[rv])  # the RV is untouched
    # neighbours of the kept candidates are re-indexed into the kept set
    assert lbbb.root_neighbours.shape == (rv.sum(), rv.sum())


def test_fascicular_blocks_remove_their_rule_regions(heart, normal_problem):
    target, recipe, normal = normal_problem
    ab, rt = np.asarray(heart.ab)[normal.candidates], np.asarray(heart.rt)[normal.candidates]
    lafb = HeartProblem(heart, target, recipe, load_conduction("lafb"), system=normal.system)
    lpfb = HeartProblem(heart, target, recipe, load_conduction("lpfb"), system=normal.system)
    lv = normal.candidate_ventricle == 0
    anterior = lv & (ab >= 0.4) & (rt >= 0.2) & (rt < 0.7)  # paraseptal anterior + free wall boxes
    posterior = lv & (ab >= 0.4) & (rt < 0.2)
    assert anterior.any() and posterior.any()
    assert not set(lafb.candidates) & set(normal.candidates[anterior])
    assert set(lafb.candidates) == set(normal.candidates[~anterior])
    assert set(lpfb.candidates) == set(normal.candidates[~posterior])


def test_partial_block_delays_the_affected_roots_exactly(heart, normal_problem):
    from dataclasses import replace

    target, recipe, normal = normal_problem
    lv = normal.candidate_ventricle == 0
    partial = replace(load_conduction("lbbb"), block_delay_ms=25.0)
    p = HeartProblem(heart, target, recipe, partial, system=normal.system)
    np.testing.assert_array_equal(p.candidates, normal.candidates)
    np.testing.assert_allclose(p.candidate_times - normal.candidate_times, 25.0 * lv, atol=1e-12)
    # the delay as an inferred parameter: each LV root of a particle fires that particle's delay later
    inferred = Recipe.from_dict(
        {"prior": {"bundle_delay_ms": [0.0, 40.0], "roots": {"count_min": 1, "count_max": 3, "count_mean": 2.0}}}
    )
    q = HeartProblem(heart, target, inferred, load_conduction("lbbb"), system=normal.system)
    assert q.layout.continuous[-1] == "bundle_delay_ms"
    theta = q.prior.sample((6,), generator=torch.Generator().manual_seed(0))
    nodes, times = q.roots(theta)
    d = len(normal.layout.continuous)  # the speeds; the delay follows them
    base_nodes, base_times = normal.roots(torch.cat([theta[:, :d], theta[:, d + 1 :]], 1))
    delay = theta[:, d : d + 1]
    is_lv = torch.from_numpy(np.isin(nodes.numpy(), normal.candidates[lv]))
    torch.testing.assert_close(times, base_times + delay * is_lv, rtol=0, atol=1e-9)
    torch.testing.assert_close(nodes, base_nodes)


def test_block_errors_name_the_field(heart, normal_problem):
    target, _, normal = normal_problem
    with pytest.raises(ConfigError, match="prior.bundle_delay_ms.*needs a conduction block"):
        HeartProblem(
            heart,
            target,
            Recipe.from_dict({"prior": {"bundle_delay_ms": [0.0, 30.0]}}, "r.toml"),
            load_conduction("pk200"),
            system=normal.system,
        )
    with pytest.raises(ConfigError, match="field 'block'"):
        from purkinfer.conduction import ConductionConfig

        ConductionConfig(block="lbb")


def test_activation_statistics_on_a_known_map(heart):
    lv, rv = np.asarray(heart.lv_endocardium), np.asarray(heart.rv_endocardium)
    rt = np.asarray(heart.rt)
    septal = lv & (np.abs((rt - SEPTUM_RT + 0.5) % 1 - 0.5) <= SEPTUM_HALF_WIDTH)
    lat = np.full(heart.n_nodes, 70.0)
    lat[rv] = 10.0
    lat[lv] = 60.0
    lat[septal] = 30.0
    s = {k: float(v[0]) for k, v in activation_statistics(heart, torch.tensor(lat[None])).items()}
    n_sep, n_lv = septal.sum(), lv.sum()
    assert s["rv_first_ms"] == 10.0 and s["rv_mean_ms"] == 10.0
    assert s["lv_first_ms"] == 30.0 and s["septal_breakthrough_ms"] == 30.0
    assert s["lv_mean_ms"] == pytest.approx((30.0 * n_sep + 60.0 * (n_lv - n_sep)) / n_lv)
    assert s["lv_rv_delay_ms"] == pytest.approx(s["lv_mean_ms"] - 10.0)


LBBB_RECIPE = {
    "seed": 0,
    "sampler": {"name": "smc-abc", "particles": 48, "keep_fraction": 0.75, "max_mcmc_steps": 6},
    "stop": {"max_simulations": 2500},
    "prior": {
        "speeds": {"fibre": 0.6, "sheet": [0.25, 0.6], "normal": 0.3, "endo_dense": [1.0, 1.9], "endo_sparse": [0.7, 1.5]},
        "orderings": ["endo_dense >= endo_sparse"],
        "roots": {"count_min": 1, "count_max": 4, "count_mean": 2.0, "count_std": 1.0},
    },
    "discrepancy": {"name": "sum", "terms": [{"name": "pcc"}, {"name": "qrs-duration", "weight": 0.01}]},
    "simulator": {"batch_size": 48},
}


@pytest.mark.slow
def test_lbbb_and_normal_truths_are_told_apart(heart, tmp_path):
    """Synthetic LBBB truth (RV roots only): the lbbb configuration recovers its RV roots within
    10 mm and its LV-RV delay within 10 ms, and the comparison prefers it; a normal truth is
    preferred under pk200."""
    from purkinfer.conduction import PurkinjeSystem

    pk200 = load_conduction("pk200")
    system = PurkinjeSystem.from_config(heart, pk200)
    times = system.root_times(pk200)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    pick_rv = [rv[len(rv) // 3], rv[2 * len(rv) // 3]]
    lbbb_truth = Activation(SPEEDS, system.candidates[pick_rv], times[pick_rv])
    target = simulated_qrs(heart, lbbb_truth)
    assert target.duration_ms >= 120
    recipe = Recipe.from_dict(LBBB_RECIPE, "lbbb-test")
    result = compare_conduction(heart, ["pk200", "lbbb"], recipe, target=target, seed=0, out=tmp_path / "lbbb", progress="off")
    assert result["preferred"] == "lbbb", result
    got = result["configurations"]["lbbb"]
    x = np.asarray(heart.nodes)
    found = x[got["best_roots"]]
    miss = np.linalg.norm(x[lbbb_truth.root_nodes][:, None] - found[None], axis=-1).min(1)
    assert miss.max() <= 10.0, miss
    from purkinfer.forward import Simulator
    from purkinfer.forward.activation import batch

    true_lat = Simulator(heart, normalise=False).simulate(*batch([lbbb_truth])).lat
    true_delay = float(activation_statistics(heart, true_lat)["lv_rv_delay_ms"][0])
    assert abs(got["best_lv_rv_delay_ms"] - true_delay) <= 10.0, (got, true_delay)
    normal_truth = Activation(
        SPEEDS, system.candidates[[lv[len(lv) // 2], rv[len(rv) // 2]]], times[[lv[len(lv) // 2], rv[len(rv) // 2]]]
    )
    result = compare_conduction(
        heart,
        ["pk200", "lbbb"],
        recipe,
        target=simulated_qrs(heart, normal_truth),
        seed=0,
        out=tmp_path / "normal",
        progress="off",
    )
    assert result["preferred"] == "pk200", result


@pytest.mark.slow
def test_a_200_hz_target_gives_the_1_khz_result(heart):
    """The same QRS at 200 Hz (resampled explicitly to 1 kHz) and at 1 kHz: the posterior means of
    the speeds agree within their Monte Carlo error (posterior std / sqrt(ESS), both runs)."""
    from purkinfer.pipeline import infer
    from purkinfer.signals import ECG

    target = simulated_qrs(
        heart,
        Activation(
            SPEEDS, [int(np.flatnonzero(heart.lv_endocardium)[7]), int(np.flatnonzero(heart.rv_endocardium)[7])], [0.0, 3.0]
        ),
    )
    x = np.asarray(target.data)
    low = ECG(x[..., ::5], target.leads, 200.0, "200Hz")
    recipe = Recipe.from_dict(LBBB_RECIPE | {"stop": {"max_simulations": 1500}}, "test")
    runs = [infer(heart, recipe, "pk200", target=t, seed=3, progress="off") for t in (target, low)]
    assert runs[1].summary["resampled_from_hz"] == 200.0 and runs[0].summary["resampled_from_hz"] is None
    for name in runs[0].posterior.layout.continuous:
        m = [r.posterior.mean()[name] for r in runs]
        q = [r.posterior.quantiles([0.16, 0.84])[name] for r in runs]
        se = [0.5 * (b - a) / np.sqrt(r.posterior.ess()) for (a, b), r in zip(q, runs)]
        assert abs(m[0] - m[1]) <= 3 * np.hypot(*se) + 0.02, (name, m, se)


WIDE_SPEEDS = {"fibre": 0.5, "sheet": 0.3, "normal": 0.22, "endo_dense": 1.2, "endo_sparse": 0.8}


@pytest.mark.slow
def test_wide_qrs_lbbb_truth_under_the_shipped_lbbb_recipe(heart):
    """The issue's check with the shipped lbbb recipe (per-ventricle root counts, every speed
    inferred): an LBBB truth with a QRS >= 150 ms (RV roots only, slow myocardium); the lbbb
    configuration recovers the RV roots within 10 mm and the LV-RV delay within 10 ms, pk200
    (both bundles conduct: at least one root per ventricle) is clearly worse, the comparison
    prefers lbbb; a normal truth under the same recipe is preferred under pk200."""
    from purkinfer.conduction import PurkinjeSystem
    from purkinfer.forward import Simulator
    from purkinfer.forward.activation import batch
    from purkinfer.pipeline import load_recipe

    pk200 = load_conduction("pk200")
    system = PurkinjeSystem.from_config(heart, pk200)
    times = system.root_times(pk200)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    pick = [rv[len(rv) // 3], rv[2 * len(rv) // 3]]
    truth = Activation(WIDE_SPEEDS, system.candidates[pick], times[pick])
    target = simulated_qrs(heart, truth)
    assert target.duration_ms >= 150
    recipe = load_recipe("lbbb")
    stop = {"max_simulations": 3000}
    result = compare_conduction(heart, ["pk200", "lbbb"], recipe, target=target, seed=0, stop=stop, progress="off")
    rows = result["configurations"]
    assert result["preferred"] == "lbbb", result
    assert rows["pk200"]["median_discrepancy"] >= 3 * rows["lbbb"]["median_discrepancy"], rows
    x = np.asarray(heart.nodes)
    miss = np.linalg.norm(x[truth.root_nodes][:, None] - x[rows["lbbb"]["best_roots"]][None], axis=-1).min(1)
    assert miss.max() <= 10.0, miss
    true_delay = float(
        activation_statistics(heart, Simulator(heart, normalise=False).simulate(*batch([truth])).lat)["lv_rv_delay_ms"][0]
    )
    assert abs(rows["lbbb"]["best_lv_rv_delay_ms"] - true_delay) <= 10.0, (rows["lbbb"], true_delay)
    normal = [lv[len(lv) // 3], lv[2 * len(lv) // 3], rv[len(rv) // 2]]
    normal_target = simulated_qrs(heart, Activation(SPEEDS, system.candidates[normal], times[normal]))
    result = compare_conduction(heart, ["pk200", "lbbb"], recipe, target=normal_target, seed=0, stop=stop, progress="off")
    assert result["preferred"] == "pk200", result
