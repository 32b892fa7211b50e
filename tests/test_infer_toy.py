"""Samplers on a toy problem with a known posterior: the mean of a 2-D Gaussian under a flat prior.

Data: the sample mean y of n = 10 draws from N(μ, I). Simulator: y_sim = μ + Z/√n. Discrepancy:
|y_sim − y|. With a flat prior the exact ABC posterior at tolerance ε is the law of
y + Z/√n + ε V, V uniform in the unit disk (independent truth, sampled directly here); as ε → 0 it
becomes the analytic posterior N(y, I/n).
"""

import math

import numpy as np
import pytest
import torch
from scipy.stats import wasserstein_distance

from purkinfer.errors import ConfigError
from purkinfer.infer import BoxPrior, JointPrior, ParameterLayout, Problem, make_sampler, run

Y = torch.tensor([0.3, -0.5], dtype=torch.float64)
S = 1 / math.sqrt(10)


def toy_problem():
    layout = ParameterLayout(("a", "b"))
    prior = JointPrior(layout, BoxPrior([-5.0, -5.0], [5.0, 5.0], names=layout.continuous))

    def simulate(theta, generator=None):
        return theta + S * torch.randn(theta.shape, dtype=torch.float64, generator=generator)

    return Problem(prior, simulate, lambda x: (x - Y).norm(dim=1), differentiable=True, name="toy")


def exact_abc_sample(eps, n, seed=123):
    rng = np.random.default_rng(seed)
    r = eps * np.sqrt(rng.random(n))
    phi = 2 * np.pi * rng.random(n)
    disk = np.stack([r * np.cos(phi), r * np.sin(phi)], 1)
    return Y.numpy() + S * rng.standard_normal((n, 2)) + disk


def w1(post, reference):
    """Mean over the two coordinates of the weighted 1-Wasserstein distance."""
    x, w = post.continuous.numpy(), post.weights.numpy()
    return float(np.mean([wasserstein_distance(x[:, j], reference[:, j], u_weights=w) for j in range(2)]))


@pytest.mark.parametrize(
    "name,options",
    [
        ("smc-abc", {"particles": 1000, "keep_fraction": 0.5}),
        ("abc-pmc", {"particles": 1000}),
        ("smc-mala", {"particles": 400, "keep_fraction": 0.5}),
        ("rejection", {"particles": 1000, "batch_size": 5000}),
    ],
)
def test_abc_posterior_matches_exact_abc_posterior_at_its_tolerance(name, options):
    budget = 15000 if name == "smc-mala" else 40000
    post = run(toy_problem(), make_sampler(name, {**options, "stop": {"max_simulations": budget}}), seed=0, progress="off")
    eps = post.tolerance
    assert 0 < eps < 1.0
    assert (post.discrepancy <= eps + 1e-12).all()
    ref = exact_abc_sample(eps, 200000)
    dist = w1(post, ref)
    # Monte Carlo noise of W1 for ~1000 (correlated) particles is ~0.01-0.02 at this scale.
    assert dist < 0.035, (name, eps, dist)


def test_smc_abc_approaches_analytic_posterior_as_tolerance_shrinks():
    analytic = Y.numpy() + S * np.random.default_rng(5).standard_normal((200000, 2))
    distances, tolerances = [], []
    for iterations in (1, 3, 12):
        post = run(
            toy_problem(),
            make_sampler("smc-abc", {"particles": 1000, "stop": {"max_iterations": iterations}}),
            seed=2,
            progress="off",
        )
        tolerances.append(post.tolerance)
        distances.append(w1(post, analytic))
    assert tolerances[0] > tolerances[1] > tolerances[2]
    assert distances[0] > distances[1] > distances[2]
    assert distances[-1] < 0.03
    sd = post.continuous.std(0)
    assert torch.allclose(sd, torch.full_like(sd, math.sqrt(S**2 + tolerances[-1] ** 2 / 4)), rtol=0.08)


def test_same_seed_same_result_and_different_seed_differs():
    sampler = {"particles": 200, "stop": {"max_iterations": 4}}
    a = run(toy_problem(), make_sampler("smc-abc", sampler), seed=11, progress="off")
    b = run(toy_problem(), make_sampler("smc-abc", sampler), seed=11, progress="off")
    c = run(toy_problem(), make_sampler("smc-abc", sampler), seed=12, progress="off")
    assert torch.equal(a.theta, b.theta) and torch.equal(a.discrepancy, b.discrepancy)
    assert a.simulations == b.simulations
    assert not torch.equal(a.theta, c.theta)


def test_sampler_options_are_validated():
    with pytest.raises(ConfigError, match="unknown option"):
        make_sampler("smc-abc", {"particle": 10, "stop": {"max_iterations": 1}})
    with pytest.raises(ConfigError, match="keep_fraction"):
        make_sampler("smc-abc", {"keep_fraction": 1.5, "stop": {"max_iterations": 1}})
    with pytest.raises(ConfigError, match="no stopping rule"):
        make_sampler("smc-abc", {"stop": {}})
    with pytest.raises(ConfigError, match="unknown sampler"):
        make_sampler("mcmc", {})


@pytest.mark.parametrize("name", ["smc-abc", "smc-mala", "abc-pmc"])
def test_proposals_outside_the_prior_are_never_simulated(name):
    """A narrow prior whose edge cuts the posterior: the simulator must only ever see particles
    inside the prior (the drift of the gradient sampler pushes many proposals outside)."""
    layout = ParameterLayout(("a", "b"))
    prior = BoxPrior([0.25, -0.6], [0.6, -0.45], names=layout.continuous)
    seen = []

    def simulate(theta, generator=None):
        seen.append(theta.clone())
        return theta + S * torch.randn(theta.shape, dtype=torch.float64, generator=generator)

    problem = Problem(JointPrior(layout, prior), simulate, lambda x: (x - Y).norm(dim=1), differentiable=True)
    post = run(problem, make_sampler(name, {"particles": 100, "stop": {"max_simulations": 3000}}), seed=0, progress="off")
    allx = torch.cat(seen)
    assert bool(prior.inside(allx).all())
    assert bool(prior.inside(post.continuous).all())
