"""Root-set prior and discrete-move kernel: exact normalisation, exact transition densities and
invariance of the set prior under the kernel when the likelihood is flat."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy import stats

from purkinfer.errors import ConfigError
from purkinfer.infer.moves import RootKernel
from purkinfer.infer.priors import BoxPrior, RootSetPrior, count_pmf


def ring(k, reach=1):
    adj = torch.zeros(k, k, dtype=torch.bool)
    for i in range(k):
        for r in range(1, reach + 1):
            adj[i, (i + r) % k] = adj[(i + r) % k, i] = True
    return adj


def all_subsets(k):
    return torch.tensor(list(itertools.product([0, 1], repeat=k)), dtype=torch.bool)


def test_count_pmf_matches_normal_density_without_off_by_one():
    pmf = count_pmf(3, 9, 6.0, 1.0)
    n = np.arange(3, 10)
    expected = stats.norm.pdf(n, 6, 1) / stats.norm.pdf(n, 6, 1).sum()
    np.testing.assert_allclose(pmf.numpy(), expected, rtol=1e-12)
    # The lowest count gets its own mass (the authors' pdf[n-1-min] wrapped it to pdf[-1]).
    assert pmf[0] == pytest.approx(expected[0]) and pmf[0] != pytest.approx(expected[-1] * 1.5)


def test_root_prior_log_prob_is_normalised_over_all_subsets():
    prior = RootSetPrior(8, count_min=2, count_max=5, count_mean=3.0, count_std=1.3)
    subsets = all_subsets(8)
    total = torch.logsumexp(prior.log_prob(subsets.double()), 0).exp()
    assert float(total) == pytest.approx(1.0, abs=1e-12)
    # uniform given the count
    lp = prior.log_prob(subsets.double())
    sizes = subsets.sum(1)
    for n in range(2, 6):
        assert torch.allclose(lp[sizes == n], lp[sizes == n][0].expand((sizes == n).sum()))
    assert torch.isinf(lp[sizes == 1]).all() and torch.isinf(lp[sizes == 6]).all()


def test_root_prior_sample_frequencies():
    prior = RootSetPrior(10, 3, 9, 6.0, 1.0)
    g = torch.Generator().manual_seed(0)
    x = prior.sample((20000,), generator=g).bool()
    counts = np.bincount(x.sum(1).numpy(), minlength=10)[3:10]
    chi = stats.chisquare(counts, 20000 * prior.pmf.numpy())
    assert chi.pvalue > 1e-3
    incl = x.double().mean(0)
    expected = float((prior.pmf * torch.arange(3, 10)).sum()) / 10
    assert torch.allclose(incl, torch.full_like(incl, expected), atol=0.015)


def test_box_prior_with_ordering_has_exact_volume():
    prior = BoxPrior([0.25, 1.0, 0.7], [0.6, 1.9, 1.5], orderings=[(1, 2)])
    g = torch.Generator().manual_seed(1)
    u = torch.rand(400000, 2, dtype=torch.float64, generator=g)
    dense, sparse = 1.0 + 0.9 * u[:, 0], 0.7 + 0.8 * u[:, 1]
    p_mc = float((dense >= sparse).double().mean())
    volume = 0.35 * 0.9 * 0.8 * p_mc
    assert math.exp(-float(prior.log_prob(torch.tensor([0.4, 1.5, 1.0])))) == pytest.approx(volume, rel=5e-3)
    assert torch.isinf(prior.log_prob(torch.tensor([0.4, 1.1, 1.2])))
    s = prior.sample((5000,), generator=g)
    assert bool(prior.inside(s).all())
    with pytest.raises(ConfigError):
        BoxPrior([0, 0, 0], [1, 1, 1], orderings=[(0, 1), (1, 2)])


@pytest.mark.parametrize("p_stay", [0.0, 0.3])
def test_transition_density_sums_to_one_and_matches_sampling(p_stay):
    k = 8
    prior = RootSetPrior(k, 1, 8, 4.0, 2.0)
    weights = torch.linspace(0.5, 2.0, k, dtype=torch.float64)
    kernel = RootKernel(prior, ring(k), weights=weights)
    subsets = all_subsets(k)
    old = torch.tensor([[1, 1, 0, 0, 1, 0, 0, 0], [1] * 8, [0, 0, 0, 1, 0, 0, 0, 0]], dtype=torch.bool)
    logk = kernel.log_transition(subsets, old, p_stay)
    assert torch.allclose(logk.exp().sum(0), torch.ones(3, dtype=torch.float64), atol=1e-12)
    g = torch.Generator().manual_seed(3)
    n = 20000
    start = old[0].expand(n, k)
    new, _, _ = kernel.propose(start, g)
    stay = torch.rand(n, generator=g) < p_stay
    new = torch.where(stay[:, None], start, new)
    codes = (new.long() * (2 ** torch.arange(k - 1, -1, -1))).sum(1)
    freq = np.bincount(codes.numpy(), minlength=2**k)
    expected = logk[:, 0].exp().numpy() * n
    mask = expected > 0
    assert freq[~mask].sum() == 0
    assert stats.chisquare(freq[mask], expected[mask]).pvalue > 1e-3


def _run_flat_chain(kernel, start, steps, generator):
    x = start.clone()
    for _ in range(steps):
        new, log_ratio, _ = kernel.propose(x, generator)
        u = torch.rand(x.shape[0], dtype=torch.float64, generator=generator)
        accept = torch.log(u) < log_ratio
        x = torch.where(accept[:, None], new, x)
    return x


@pytest.mark.parametrize(
    "k,cmin,cmax,mean,sd,from_prior,steps",
    [
        (12, 3, 9, 6.0, 1.0, False, 100),  # convergence from one fixed set
        (40, 10, 30, 18.0, 4.0, True, 80),  # stationarity with up to 30 roots (no k! cap)
    ],
)
def test_moves_leave_set_prior_invariant_under_flat_likelihood(k, cmin, cmax, mean, sd, from_prior, steps):
    """After many flat-likelihood MH steps the count and the location frequencies must be those
    of the prior."""
    prior = RootSetPrior(k, cmin, cmax, mean, sd)
    g = torch.Generator().manual_seed(7)
    weights = 0.5 + torch.rand(k, dtype=torch.float64, generator=g)  # non-uniform proposals
    kernel = RootKernel(prior, ring(k, 2), weights=weights)
    chains = 2500
    if from_prior:
        start = prior.sample((chains,), generator=g).bool()
    else:
        start = torch.zeros(chains, k, dtype=torch.bool)
        start[:, :cmin] = True
    x = _run_flat_chain(kernel, start, steps, g)
    counts = np.bincount(x.sum(1).numpy(), minlength=k + 1)
    assert counts[:cmin].sum() == 0 and counts[cmax + 1 :].sum() == 0
    expected = chains * prior.pmf.numpy()
    keep = expected >= 5
    chi = stats.chisquare(
        counts[cmin : cmax + 1][keep], expected[keep] * counts[cmin : cmax + 1][keep].sum() / expected[keep].sum()
    )
    assert chi.pvalue > 1e-3, (counts, expected)
    incl = x.double().mean(0).numpy()
    p = float((prior.pmf * torch.arange(cmin, cmax + 1)).sum()) / k
    z = (incl - p) / math.sqrt(p * (1 - p) / chains)
    assert np.abs(z).max() < 4.5, z


def test_missing_hastings_correction_would_be_detected():
    """Negative control: the same chain with the proposal ratio dropped (prior ratio only) has a
    visibly wrong count distribution, so the invariance test has power."""
    k = 12
    prior = RootSetPrior(k, 3, 9, 6.0, 1.0)
    kernel = RootKernel(prior, ring(k), probabilities={"add": 0.5, "remove": 0.5, "move": 0, "swap": 0})
    g = torch.Generator().manual_seed(7)
    x = prior.sample((4000,), generator=g).bool()
    for _ in range(150):
        new, _, valid = kernel.propose(x, g)
        lpc = prior.log_prob_by_count
        wrong = lpc[new.sum(1)] - lpc[x.sum(1)]  # prior ratio without q(S'→S)/q(S→S')
        u = torch.rand(x.shape[0], dtype=torch.float64, generator=g)
        x = torch.where((valid & (torch.log(u) < wrong))[:, None], new, x)
    counts = np.bincount(x.sum(1).numpy(), minlength=10)[3:10]
    assert stats.chisquare(counts, 4000 * prior.pmf.numpy()).pvalue < 1e-6
