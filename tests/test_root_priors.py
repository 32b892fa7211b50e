"""Per-group root-set priors (per ventricle, a group may have no roots): exact normalisation by
enumeration, sampling frequencies against the pmf computed here from the normal density, the
root kernel's invariance of the per-group count distribution under a flat likelihood, and the
recipe's ``[prior.roots.lv]`` / ``[prior.roots.rv]`` tables with their errors."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy import stats

from purkinfer.errors import ConfigError
from purkinfer.infer.moves import RootKernel
from purkinfer.infer.priors import RootSetPrior
from purkinfer.pipeline.recipes import Recipe
from purkinfer.pipeline.root_prior import root_set_prior


def normal_pmf(lo, hi, mean, std):
    n = np.arange(lo, hi + 1)
    p = stats.norm.pdf(n, mean, std)
    return p / p.sum()


def joint_pmf(specs, total_min, total_max):
    """{(n_0, n_1, ...): p} computed independently: product of the groups' pmfs, restricted to the
    total range and renormalised."""
    table = {}
    ranges = [range(lo, hi + 1) for lo, hi, _ in specs]
    for n in itertools.product(*ranges):
        if total_min <= sum(n) <= total_max:
            table[n] = math.prod(p[c - lo] for c, (lo, _, p) in zip(n, specs))
    z = sum(table.values())
    return {n: v / z for n, v in table.items()}


GROUPS = torch.tensor([0, 1, 0, 1, 1, 0, 1, 2])  # sizes 3, 4, 1
COUNTS = [
    {"count_min": 0, "count_max": 2, "count_mean": 0.5, "count_std": 1.0},
    {"count_min": 1, "count_max": 3},  # uniform
    {"count_min": 0, "count_max": 1, "count_mean": 1.0, "count_std": 0.7},
]


def independent_specs():
    return [(0, 2, normal_pmf(0, 2, 0.5, 1.0)), (1, 3, np.full(3, 1 / 3)), (0, 1, normal_pmf(0, 1, 1.0, 0.7))]


def test_log_prob_is_exact_and_normalised_by_enumeration():
    prior = RootSetPrior.per_group(GROUPS, COUNTS, total_min=2, total_max=5)
    subsets = torch.tensor(list(itertools.product([0, 1], repeat=8)), dtype=torch.float64)
    lp = prior.log_prob(subsets)
    assert float(torch.logsumexp(lp, 0).exp()) == pytest.approx(1.0, abs=1e-12)
    truth = joint_pmf(independent_specs(), 2, 5)
    sizes = [3, 4, 1]
    g = GROUPS.numpy()
    for s, v in zip(subsets.numpy().astype(bool), lp.numpy()):
        n = tuple(int(s[g == k].sum()) for k in range(3))
        if n in truth:
            expected = math.log(truth[n]) - sum(math.log(math.comb(sz, c)) for sz, c in zip(sizes, n))
            assert v == pytest.approx(expected, abs=1e-10)
        else:  # a group's count or the total outside its range
            assert v == -math.inf
    assert prior.log_prob(torch.tensor([0.5, 1, 0, 0, 0, 0, 0, 0])) == -math.inf  # not 0/1


def test_sampled_group_counts_follow_the_pmf():
    prior = RootSetPrior.per_group(GROUPS, COUNTS, total_min=2, total_max=5)
    n = 20000
    x = prior.sample((n,), generator=torch.Generator().manual_seed(0))
    assert bool((prior.log_prob(x) > -math.inf).all())
    g = GROUPS.numpy()
    counts = [tuple(int(row[g == k].sum()) for k in range(3)) for row in x.numpy()]
    truth = joint_pmf(independent_specs(), 2, 5)
    keys = sorted(truth)
    observed = np.array([sum(c == k for c in counts) for k in keys])
    assert observed.sum() == n  # nothing outside the support
    assert stats.chisquare(observed, n * np.array([truth[k] for k in keys])).pvalue > 1e-3
    # uniform within a group given its count: every member of group 1 equally often
    incl = x.numpy()[:, g == 1].mean(0)
    p = sum(truth[k] * k[1] for k in keys) / 4
    assert np.abs(incl - p).max() < 4.5 * math.sqrt(p * (1 - p) / n)


def test_a_group_can_be_forced_empty_or_full():
    prior = RootSetPrior.per_group([0, 0, 1, 1, 1], [{"count_min": 0, "count_max": 0}, {"count_min": 3, "count_max": 3}])
    x = prior.sample((50,), generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(x, torch.tensor([[0.0, 0, 1, 1, 1]], dtype=torch.float64).expand(50, 5))
    assert float(prior.log_prob(torch.tensor([0.0, 0, 1, 1, 1]))) == pytest.approx(0.0, abs=1e-12)
    assert prior.log_prob(torch.tensor([1.0, 0, 1, 1, 1])) == -math.inf


def test_per_group_errors():
    with pytest.raises(ConfigError, match=r"groups\[1\].count_max.*exceeds"):
        RootSetPrior.per_group([0, 1], [{"count_min": 0, "count_max": 1}, {"count_min": 0, "count_max": 2}])
    with pytest.raises(ConfigError, match="labels in 0..1"):
        RootSetPrior.per_group([0, 2], [{"count_min": 0, "count_max": 1}, {"count_min": 0, "count_max": 1}])
    with pytest.raises(ConfigError, match="total_min/total_max"):
        RootSetPrior.per_group([0, 1], [{"count_min": 0, "count_max": 0}, {"count_min": 0, "count_max": 0}])


def ring_within_groups(groups, reach=1):
    """Neighbours: a ring inside each group (symmetric), none across groups."""
    k = len(groups)
    adj = torch.zeros(k, k, dtype=torch.bool)
    for label in torch.unique(groups):
        idx = torch.nonzero(groups == label).squeeze(1).tolist()
        for a, i in enumerate(idx):
            for r in range(1, reach + 1):
                j = idx[(a + r) % len(idx)]
                if j != i:
                    adj[i, j] = adj[j, i] = True
    return adj


def test_root_kernel_leaves_per_group_counts_invariant_under_a_flat_likelihood():
    """Prior-only problem (constant discrepancy): a long chain of root-kernel MH steps from a
    fixed start must reach the per-group count distribution of the prior, never leave its support,
    and keep every candidate's inclusion frequency at its prior value."""
    groups = torch.tensor([0] * 7 + [1] * 9)
    counts = [
        {"count_min": 0, "count_max": 3, "count_mean": 1.0, "count_std": 1.0},
        {"count_min": 1, "count_max": 5, "count_mean": 3.0, "count_std": 1.5},
    ]
    prior = RootSetPrior.per_group(groups, counts, total_min=2, total_max=6)
    gen = torch.Generator().manual_seed(11)
    weights = 0.5 + torch.rand(len(groups), dtype=torch.float64, generator=gen)  # non-uniform proposals
    kernel = RootKernel(prior, ring_within_groups(groups, 2), weights=weights)
    chains = 3000
    x = torch.zeros(chains, len(groups), dtype=torch.bool)
    x[:, 7:9] = True  # 0 LV, 2 RV roots
    for _ in range(150):
        new, log_ratio, _ = kernel.propose(x, gen)
        accept = torch.log(torch.rand(chains, dtype=torch.float64, generator=gen)) < log_ratio
        x = torch.where(accept[:, None], new, x)
        assert bool((prior.log_prob(x) > -math.inf).all())
    truth = joint_pmf([(0, 3, normal_pmf(0, 3, 1.0, 1.0)), (1, 5, normal_pmf(1, 5, 3.0, 1.5))], 2, 6)
    keys = sorted(truth)
    n_lv, n_rv = x[:, :7].sum(1).numpy(), x[:, 7:].sum(1).numpy()
    observed = np.array([np.sum((n_lv == a) & (n_rv == b)) for a, b in keys])
    expected = chains * np.array([truth[k] for k in keys])
    keep = expected >= 5
    chi = stats.chisquare(observed[keep], expected[keep] * observed[keep].sum() / expected[keep].sum())
    assert chi.pvalue > 1e-3, (observed, expected)
    incl = x.double().mean(0).numpy()
    p_lv = sum(truth[k] * k[0] for k in keys) / 7
    p_rv = sum(truth[k] * k[1] for k in keys) / 9
    p = np.r_[np.full(7, p_lv), np.full(9, p_rv)]
    z = (incl - p) / np.sqrt(p * (1 - p) / chains)
    assert np.abs(z).max() < 4.5, z


def test_out_of_support_proposals_are_rejected_before_simulation():
    """A proposal that breaks a group's range has ratio exactly 0 (log -inf): the samplers'
    MH pre-screen then never simulates it."""
    prior = RootSetPrior.per_group([0, 0, 0, 1, 1, 1], [{"count_min": 1, "count_max": 1}, {"count_min": 0, "count_max": 3}])
    kernel = RootKernel(prior, None, probabilities={"add": 0.5, "remove": 0.5, "move": 0, "swap": 0})
    start = torch.tensor([[True, False, False, False, False, False]]).expand(4000, 6)
    new, log_ratio, valid = kernel.propose(start, torch.Generator().manual_seed(2))
    bad = valid & (prior.log_prob(new) == -math.inf)
    assert bad.any()
    assert bool((log_ratio[bad] == -math.inf).all())
    assert bool(torch.isfinite(log_ratio[valid & ~bad]).all())


# ---------------------------------------------------------------- recipe
def recipe(roots, source="r.toml"):
    return Recipe.from_dict({"prior": {"roots": roots}}, source)


def test_recipe_per_ventricle_tables_build_the_prior():
    r = recipe(
        {
            "count_max": 5,
            "lv": {"count_min": 0, "count_max": 3, "count_mean": 1.0, "count_std": 1.0},
            "rv": {"count_min": 1, "count_max": 4},
        }
    )
    ventricle = np.array([0] * 6 + [1] * 2)  # only 2 RV candidates: its max is capped at 2
    prior = root_set_prior(r.roots, ventricle, r.source)
    truth = joint_pmf([(0, 3, normal_pmf(0, 3, 1.0, 1.0)), (1, 2, np.full(2, 0.5))], 1, 5)
    for (a, b), p in truth.items():
        s = torch.zeros(8)
        s[:a] = 1
        s[6 : 6 + b] = 1
        assert float(prior.log_prob(s)) == pytest.approx(math.log(p) - math.log(math.comb(6, a) * math.comb(2, b)), abs=1e-10)
    one = root_set_prior(recipe({"count_min": 2, "count_max": 4}).roots, ventricle, "r.toml")
    assert one.n_groups == 1 and (one.count_min, one.count_max) == (2, 4)


def test_shipped_lbbb_recipe_has_no_lv_roots_under_lbbb_and_both_under_pk200():
    from purkinfer.pipeline import load_recipe

    r = load_recipe("lbbb")
    rv_only = torch.zeros(20)
    rv_only[12] = 1
    # lbbb removes the LV candidates: the prior builds and an RV-only set is the support
    lbbb = root_set_prior(r.roots, np.ones(20, dtype=int), r.source)
    assert torch.isfinite(lbbb.log_prob(rv_only))
    # with both ventricles' candidates (pk200) every ventricle has a root: pk200 does not nest LBBB
    normal = root_set_prior(r.roots, np.array([0] * 10 + [1] * 10), r.source)
    assert normal.log_prob(rv_only) == -math.inf
    both = rv_only.clone()
    both[3] = 1
    assert torch.isfinite(normal.log_prob(both))


@pytest.mark.parametrize(
    "roots,match",
    [
        ({"lv": {"count_min": 0, "count_max": 2}}, r"r.toml: field 'prior.roots.rv': missing"),
        ({"lv": {"count_min": 0, "count_max": 2}, "rv": {"count_max": 2}}, r"field 'prior.roots.rv.count_min': required"),
        (
            {"lv": {"count_min": 0, "count_max": 2, "mean": 1}, "rv": {"count_min": 0, "count_max": 2}},
            r"field 'prior.roots.lv.mean': unknown",
        ),
        (
            {"lv": {"count_min": -1, "count_max": 2}, "rv": {"count_min": 0, "count_max": 2}},
            r"field 'prior.roots.lv.count_min': expected an integer >= 0",
        ),
        (
            {"lv": {"count_min": 3, "count_max": 2}, "rv": {"count_min": 0, "count_max": 2}},
            r"field 'prior.roots.lv': count_min 3 > count_max 2",
        ),
        (
            {"lv": {"count_min": 0, "count_max": 2, "count_mean": 1.0}, "rv": {"count_min": 0, "count_max": 2}},
            r"field 'prior.roots.lv.count_std': give count_mean and count_std together",
        ),
        (
            {"count_mean": 3.0, "lv": {"count_min": 0, "count_max": 2}, "rv": {"count_min": 0, "count_max": 2}},
            r"field 'prior.roots.count_mean': with per-ventricle counts",
        ),
        (
            {"count_min": 5, "lv": {"count_min": 0, "count_max": 2}, "rv": {"count_min": 0, "count_max": 2}},
            r"field 'prior.roots.count_min': 5 is above",
        ),
        ({"lv": 3, "rv": {"count_min": 0, "count_max": 2}}, r"field 'prior.roots.lv': expected a table"),
        ({"la": {"count_min": 0, "count_max": 2}}, r"field 'prior.roots.la': unknown"),
    ],
)
def test_recipe_root_errors_name_file_and_field(roots, match):
    with pytest.raises(ConfigError, match=match):
        recipe(roots)


def test_a_completely_blocked_ventricle_has_no_roots_whatever_its_minimum():
    """Under a complete block the configuration leaves a ventricle no candidates: its count is 0 and
    the other ventricle's pmf is the whole prior (here uniform on [1, 3] over 5 RV candidates)."""
    r = recipe({"lv": {"count_min": 1, "count_max": 3}, "rv": {"count_min": 1, "count_max": 3}})
    prior = root_set_prior(r.roots, np.ones(5, dtype=int), r.source)
    for n in range(6):
        s = torch.zeros(5)
        s[:n] = 1
        expected = math.log(1 / 3) - math.log(math.comb(5, n)) if 1 <= n <= 3 else -math.inf
        assert float(prior.log_prob(s)) == pytest.approx(expected, abs=1e-12)
    # with candidates in both ventricles the minimum holds: no RV-only set
    both = root_set_prior(r.roots, np.array([0, 0, 1, 1, 1]), r.source)
    assert both.log_prob(torch.tensor([0.0, 0, 1, 0, 0])) == -math.inf


def test_a_ventricle_minimum_above_its_candidates_names_the_field():
    r = recipe({"lv": {"count_min": 2, "count_max": 3}, "rv": {"count_min": 0, "count_max": 2}})
    with pytest.raises(ConfigError, match=r"r.toml: field 'prior.roots.lv.count_min': 2 roots but .* only 1 LV"):
        root_set_prior(r.roots, np.array([0, 1, 1]), r.source)
