"""Model choice from separate SMC-ABC runs (purkinfer.infer.model_choice) against the exact ABC
evidence of toy models, and the compare-models job on a coarse synthetic heart.

Toy models (independent truth in closed form): data y0 = 2, discrepancy |y − y0|.
"two": θ ~ N(0, 1), y ~ N(θ, 1), so y ~ N(0, 2); "one": y ~ N(0, 1); "far": y ~ N(8, 0.3²).
Each draws its normals as Φ⁻¹ of uniform parameters, so the models have different parameter
spaces (2, 1 and 1 dimensions) and deterministic simulators. For every ε the ABC evidence is
exactly P(|y − y0| ≤ ε) = Φ((y0 + ε − μ)/σ) − Φ((y0 − ε − μ)/σ).
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.stats import norm

from purkinfer.errors import ConfigError, InputFileError, SimulationError
from purkinfer.infer import SMCABC, BoxPrior, JointPrior, ParameterLayout, Problem, make_sampler, run
from purkinfer.infer.model_choice import log_evidence, model_probabilities

Y0 = 2.0
MODELS = {"two": (2, 0.0, 1.0), "one": (1, 0.0, 1.0), "far": (1, 8.0, 0.3)}


def toy(name):
    k, loc, scale = MODELS[name]
    layout = ParameterLayout(tuple(f"u{i}" for i in range(k)))
    prior = JointPrior(layout, BoxPrior([0.0] * k, [1.0] * k, names=layout.continuous))
    return Problem(prior, lambda theta: loc + scale * torch.special.ndtri(theta).sum(1), lambda y: (y - Y0).abs(), name=name)


def exact_evidence(name, eps):
    k, loc, scale = MODELS[name]
    sd = scale * math.sqrt(k)
    return norm.cdf((Y0 + eps - loc) / sd) - norm.cdf((Y0 - eps - loc) / sd)


def toy_run(name, seed, stop=None):
    sampler = SMCABC(stop=stop or {"target_discrepancy": 0.05}, particles=500, keep_fraction=0.5, max_mcmc_steps=20)
    return run(toy(name), sampler, seed=seed, progress="off")


@pytest.fixture(scope="module")
def runs():
    return {name: [toy_run(name, seed) for seed in range(3)] for name in ("two", "one")}


def exact_probabilities(names, eps):
    z = {n: exact_evidence(n, eps) for n in names}
    return {n: z[n] / sum(z.values()) for n in names}


@pytest.mark.parametrize("epsilon", [None, "min", 0.3])
def test_probabilities_match_the_exact_ones_within_their_mc_error(runs, epsilon):
    choice = model_probabilities(runs, epsilon=epsilon)
    finals = [p.history[-1]["tolerance"] for ps in runs.values() for p in ps]
    want_eps = {None: max(finals), "min": min(finals), 0.3: 0.3}[epsilon]
    assert choice.epsilon == pytest.approx(want_eps)
    exact = exact_probabilities(runs, choice.epsilon)
    assert sum(choice.probabilities.values()) == pytest.approx(1.0)
    for n in runs:
        assert 0 < choice.mc_error[n] < 0.05
        assert abs(choice.probabilities[n] - exact[n]) < 3 * choice.mc_error[n], (n, choice, exact)
        z = exact_evidence(n, choice.epsilon)
        assert abs(choice.evidence[n] - z) < 3 * choice.evidence_mc_error[n], (n, choice.evidence, z)
    assert exact["two"] > 0.6  # the comparison is not a coin toss


def test_evidence_of_one_run_tracks_the_exact_curve(runs):
    """log Z(ε) of a single run within its binomial error of the exact value at tolerances
    inside the run (bracketing populations) and just below its end (final population)."""
    post = runs["one"][0]
    for eps in (1.5, 0.5, 0.2, post.history[-1]["tolerance"] * 0.8):
        lz, var = log_evidence(post, eps)
        assert abs(lz - math.log(exact_evidence("one", eps))) < 4 * math.sqrt(var) + 1e-9, eps


def test_a_model_that_cannot_fit_gets_probability_zero(runs):
    far = toy_run("far", 0, stop={"target_discrepancy": 0.05, "max_iterations": 12})
    models = {**runs, "far": [far]}
    choice = model_probabilities(models)  # ε is far's final tolerance: the others fit it easily
    assert choice.epsilon == pytest.approx(far.history[-1]["tolerance"])
    exact = exact_probabilities(models, choice.epsilon)
    assert exact["far"] < 1e-3 and choice.probabilities["far"] < 1e-3
    assert abs(choice.probabilities["two"] - exact["two"]) < 3 * choice.mc_error["two"] + 1e-3
    tight = model_probabilities(models, epsilon=0.1)  # no particle of far within 0.1
    assert tight.probabilities["far"] == 0.0 and tight.log_evidence["far"] == [-math.inf]
    assert tight.to_dict()["log_evidence"]["far"] == [None]
    assert abs(tight.probabilities["two"] - exact_probabilities(models, 0.1)["two"]) < 3 * tight.mc_error["two"]


def test_model_prior_multiplies_the_evidence(runs):
    even = model_probabilities(runs)
    tilted = model_probabilities(runs, prior={"two": 1.0, "one": 3.0})
    odds = lambda c: c.probabilities["two"] / c.probabilities["one"]
    assert odds(tilted) == pytest.approx(odds(even) / 3.0)


def test_bad_inputs_are_named(runs):
    post = runs["one"][0]
    with pytest.raises(ConfigError, match="'models'.*at least 2"):
        model_probabilities({"one": runs["one"]})
    with pytest.raises(ConfigError, match="'prior'.*missing"):
        model_probabilities(runs, prior={"two": 1.0})
    with pytest.raises(ConfigError, match="'epsilon'"):
        model_probabilities(runs, epsilon=-1.0)
    with pytest.raises(ConfigError, match="'epsilon'.*no run"):
        model_probabilities(runs, epsilon=1e-9)
    rejection = run(
        toy("one"), make_sampler("rejection", {"particles": 20, "stop": {"max_simulations": 40}}), seed=0, progress="off"
    )
    with pytest.raises(ConfigError, match="'sampler'"):
        model_probabilities({"one": rejection, "two": runs["two"]})
    old = replace(post, history=[{k: v for k, v in e.items() if k != "survivors"} for e in post.history])
    with pytest.raises(ConfigError, match=r"'history\[0\]'.*run it again"):
        model_probabilities({"one": old, "two": runs["two"]})


def test_a_checkpoint_without_evidence_records_still_resumes(tmp_path):
    """Checkpoints written before the sampler recorded its evidence resume; the resumed run's
    history is reported as incomplete by the model choice, never misread."""
    ckpt = tmp_path / "state.pt"
    sampler = lambda n: SMCABC(stop={"max_iterations": n}, particles=40, keep_fraction=0.5)
    run(toy("one"), sampler(2), seed=0, checkpoint=ckpt, progress="off")
    payload = torch.load(ckpt, weights_only=True)
    for entry in payload["state"]["history"]:
        for key in ("survivors", "population", "dropped_discrepancies"):
            entry.pop(key)
    torch.save(payload, ckpt)
    post = run(toy("one"), sampler(4), seed=0, checkpoint=ckpt, resume=True, progress="off")
    assert post.iterations == 4 and "survivors" in post.history[-1]
    with pytest.raises(ConfigError, match="history"):
        log_evidence(post, 1.0)


# ---------------------------------------------------------------------- the job, on a heart
@pytest.fixture(scope="module")
def tiny(tiny_recipe):
    """The tiny recipe (24 simulations) as a dict."""
    import tomllib

    return tomllib.loads(tiny_recipe(24))


def test_compare_models_errors_before_any_work(tiny):
    from purkinfer.pipeline.model_choice import compare_models
    from purkinfer.pipeline.recipes import Recipe

    recipe = Recipe.from_dict(tiny, "tiny")
    with pytest.raises(ConfigError, match="'conduction'.*no shipped conduction"):
        compare_models("no-such-subject", ["pk200", "nonsense"], recipe)
    with pytest.raises(ConfigError, match="'conduction'.*at least 2"):
        compare_models("no-such-subject", ["pk200"], recipe)
    with pytest.raises(ConfigError, match="'conduction'.*distinct"):
        compare_models("no-such-subject", ["pk200", "pk200"], recipe)
    with pytest.raises(ConfigError, match="'seeds'"):
        compare_models("no-such-subject", ["pk200", "pk400"], recipe, seeds=[1, 1])
    with pytest.raises(ConfigError, match="'prior'"):
        compare_models("no-such-subject", ["pk200", "pk400"], recipe, model_prior={"lbbb": 1.0})
    other = Recipe.from_dict({**tiny, "sampler": {"name": "rejection", "particles": 8}}, "rej")
    with pytest.raises(ConfigError, match="'sampler.name'"):
        compare_models("no-such-subject", ["pk200", "pk400"], other)


@pytest.mark.parametrize("seeds", [[0], pytest.param([0, 1], marks=pytest.mark.slow)])
def test_compare_models_on_the_synthetic_heart(tmp_path, seeds, tiny, synthetic_subject, synthetic_truth):
    from purkinfer.pipeline.model_choice import compare_models, model_choice_from_folders
    from purkinfer.pipeline.recipes import Recipe
    from purkinfer.pipeline.simulate import simulated_qrs

    out = tmp_path / "models"
    summary = compare_models(
        synthetic_subject,
        ["pk200", "simultaneous"],
        Recipe.from_dict(tiny, "tiny"),
        target=simulated_qrs(synthetic_subject.heart, synthetic_truth),
        seeds=seeds,
        out=out,
        progress="off",
    )
    saved = json.loads((out / "summary.json").read_text())
    assert saved == json.loads(json.dumps(summary))
    assert (out / "probabilities.png").stat().st_size > 0
    assert set(saved["probabilities"]) == {"pk200", "simultaneous"}
    assert sum(saved["probabilities"].values()) == pytest.approx(1.0)
    assert all(e >= 0 for e in saved["mc_error"].values())
    for name in ("pk200", "simultaneous"):
        runs = [json.loads((out / rel / "summary.json").read_text()) for rel in saved["runs"][name]]
        assert saved["final_tolerances"][name] == [r["final_tolerance"] for r in runs]
        assert saved["best_pcc"][name] == max(r["best_pcc"] for r in runs)
        assert saved["lv_rv_delay_ms"][name]["best"] == pytest.approx(
            np.mean([r["activation"]["best"]["lv_rv_delay_ms"] for r in runs])
        )
        assert len(saved["evidence"][name]["log_evidence_per_seed"]) == len(seeds)
    assert saved["epsilon"] == max(t for v in saved["final_tolerances"].values() for t in v)
    assert saved["seeds"] == {"pk200": seeds, "simultaneous": seeds}
    folders = {n: [out / rel for rel in saved["runs"][n]] for n in saved["runs"]}
    again = model_choice_from_folders(folders, epsilon="min")
    assert again["epsilon"] == min(t for v in saved["final_tolerances"].values() for t in v)
    assert sum(again["probabilities"].values()) == pytest.approx(1.0)
    moved = tmp_path / "moved"
    shutil.copytree(out / saved["runs"]["pk200"][0], moved)
    info = json.loads((moved / "summary.json").read_text())
    (moved / "summary.json").write_text(json.dumps({**info, "window_ms": info["window_ms"] + 10}))
    with pytest.raises(SimulationError, match="'window_ms'.*not comparable"):
        model_choice_from_folders({**folders, "pk200": [moved]})
    with pytest.raises(InputFileError, match="posterior"):
        model_choice_from_folders({**folders, "pk200": [tmp_path]})


def test_job_inputs_are_checked_before_any_work(tmp_path):
    from purkinfer.pipeline.model_choice import compare_models_to_folder

    args = {
        "subject": "no-such-subject",
        "configurations": ["pk200", "pk400"],
        "recipe": "quick",
        "seeds": None,
        "target_ecg": None,
        "epsilon": None,
        "model_prior": None,
        "out": str(tmp_path / "o"),
        "progress": "off",
    }
    with pytest.raises(ConfigError, match="'--epsilon'.*'max'"):
        compare_models_to_folder(**{**args, "epsilon": "large"})
    with pytest.raises(ConfigError, match="'--model-prior'.*NAME=PROBABILITY"):
        compare_models_to_folder(**{**args, "model_prior": ["pk200:1"]})
    with pytest.raises(ConfigError, match="'prior'.*missing"):
        compare_models_to_folder(**{**args, "model_prior": ["pk200=1"]})
    with pytest.raises(ConfigError, match="'conduction'.*at least 2"):
        compare_models_to_folder(**{**args, "configurations": ["pk200"]})
    assert not (tmp_path / "o").exists()
