"""Priors as pyro distributions: a box over the continuous parameters (with optional pairwise
ordering constraints) and a distribution over root-node sets.

Every ``sample`` here takes an optional ``generator`` (a ``torch.Generator``) so that an inference
is reproducible from one seed and its checkpoint can restore the exact random state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import pyro.distributions as dist
import torch
from torch.distributions import constraints as tc

from ..errors import ConfigError, where
from .parameters import ParameterLayout

_ORDER_OPS = (">=", "<=")


def _clip_antiderivative(t: float, w: float) -> float:
    """Antiderivative of clip(t, 0, w) with value 0 at t <= 0."""
    if t <= 0:
        return 0.0
    if t <= w:
        return 0.5 * t * t
    return 0.5 * w * w + w * (t - w)


def _prob_ge(lo_a, hi_a, lo_b, hi_b) -> float:
    """P(A >= B) for independent A ~ U[lo_a, hi_a], B ~ U[lo_b, hi_b] (exact)."""
    wa, wb = hi_a - lo_a, hi_b - lo_b
    integral = _clip_antiderivative(hi_a - lo_b, wb) - _clip_antiderivative(lo_a - lo_b, wb)
    return integral / (wa * wb)


def parse_ordering(text: str, names: Sequence[str], source: str = "prior") -> tuple[int, int]:
    """Parse ``"a >= b"`` (or ``"a <= b"``) into column indices (big, small)."""
    for op in _ORDER_OPS:
        if op in text:
            left, right = (part.strip() for part in text.split(op, 1))
            break
    else:
        raise ConfigError(f"{where(source, 'ordering')}: expected 'a >= b' or 'a <= b', got {text!r}")
    for name in (left, right):
        if name not in names:
            raise ConfigError(
                f"{where(source, 'ordering')}: {name!r} in {text!r} is not an inferred parameter; have {list(names)}"
            )
    big, small = (left, right) if op == ">=" else (right, left)
    return names.index(big), names.index(small)


class BoxPrior(dist.TorchDistribution):
    """Uniform over a box ``[low, high]`` (D,), optionally restricted by ordering constraints.

    ``orderings``: pairs (i, j) meaning theta[i] >= theta[j] (column indices). Pairs must not
    share a column, so the normalising constant is exact (a product of closed-form terms).
    ``log_prob`` returns ``-log(volume)`` inside the constrained box and ``-inf`` outside.
    """

    arg_constraints: ClassVar[dict] = {}
    has_rsample = False

    def __init__(self, low, high, orderings: Sequence[tuple[int, int]] = (), names=None, validate_args=None):
        low = torch.as_tensor(low, dtype=torch.float64).reshape(-1)
        high = torch.as_tensor(high, dtype=torch.float64).reshape(-1)
        src = "BoxPrior"
        if low.shape != high.shape or low.numel() == 0:
            raise ConfigError(
                f"{where(src, 'low/high')}: expected equal non-empty shapes, got {tuple(low.shape)} and {tuple(high.shape)}"
            )
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (high > low).all()):
            raise ConfigError(f"{where(src, 'low/high')}: expected finite low < high, got {low.tolist()} / {high.tolist()}")
        self.low, self.high = low, high
        self.names = tuple(names) if names is not None else tuple(f"x{i}" for i in range(len(low)))
        used: set[int] = set()
        log_volume = float(torch.log(high - low).sum())
        for big, small in orderings:
            if big in used or small in used or big == small:
                raise ConfigError(f"{where(src, 'orderings')}: ordering pairs must not share parameters; got {list(orderings)}")
            used.update((big, small))
            p = _prob_ge(float(low[big]), float(high[big]), float(low[small]), float(high[small]))
            if p <= 0:
                raise ConfigError(
                    f"{where(src, 'orderings')}: {self.names[big]} >= {self.names[small]} is impossible inside the box"
                )
            log_volume += math.log(p)
        self.orderings = tuple((int(a), int(b)) for a, b in orderings)
        self.log_volume = log_volume
        super().__init__(torch.Size(), torch.Size([len(low)]), validate_args=validate_args)

    @property
    def support(self):
        """The box ``[low, high]`` (D,) as a pyro constraint (the orderings are not part of it)."""
        return tc.independent(tc.interval(self.low, self.high), 1)

    def inside(self, x: torch.Tensor) -> torch.Tensor:
        """Bool (...,): x lies in the box and satisfies the orderings."""
        ok = ((x >= self.low) & (x <= self.high)).all(-1)
        for big, small in self.orderings:
            ok = ok & (x[..., big] >= x[..., small])
        return ok

    def log_prob(self, x):
        """Log density of ``x`` (..., D): ``-log(volume)`` inside the constrained box, ``-inf`` outside."""
        x = torch.as_tensor(x, dtype=torch.float64)
        inside = self.inside(x)
        return torch.where(
            inside,
            torch.full(inside.shape, -self.log_volume, dtype=torch.float64),
            torch.full(inside.shape, -math.inf, dtype=torch.float64),
        )

    def sample(self, sample_shape=(), generator: torch.Generator | None = None):
        """Uniform draws (*sample_shape, D) float64 inside the constrained box, by rejection of box
        draws that break an ordering.

        Args:
            sample_shape: leading shape of the draws.
            generator: the random source (None: torch's global generator).

        Raises:
            ConfigError: when 10 000 rounds leave draws that still break an ordering.
        """
        shape = torch.Size(sample_shape)
        n = int(math.prod(shape)) if len(shape) else 1
        d = self.low.numel()
        out = torch.empty(n, d, dtype=torch.float64)
        todo = torch.arange(n)
        for _ in range(10_000):
            u = torch.rand(len(todo), d, dtype=torch.float64, generator=generator)
            out[todo] = self.low + u * (self.high - self.low)
            todo = todo[~self.inside(out[todo])]
            if len(todo) == 0:
                return out.reshape(*shape, d)
        raise ConfigError(f"{where('BoxPrior', 'orderings')}: rejection sampling did not finish")


def count_pmf(count_min: int, count_max: int, mean: float | None, std: float | None, lowest: int = 1) -> torch.Tensor:
    """Discretised normal over the root count: p(n) ∝ N(n; mean, std) for n in [min, max];
    ``mean`` and ``std`` both None: uniform over [min, max]. ``lowest``: the smallest allowed min
    (1 for one count over all candidates, 0 for a group that may have no roots).

    Returns a float64 tensor of length ``count_max - count_min + 1``; entry ``n - count_min`` is
    p(n) (the authors' code read ``pdf[n - 1 - min]``, an off-by-one; here the index is exact).
    """
    if not (lowest <= count_min <= count_max):
        raise ConfigError(
            f"{where('root prior', 'count_min/count_max')}: expected {lowest} <= min <= max, got {count_min}, {count_max}"
        )
    n = torch.arange(count_min, count_max + 1, dtype=torch.float64)
    if mean is None and std is None:
        return torch.full_like(n, 1.0 / len(n))
    if not (std is not None and std > 0 and mean is not None and math.isfinite(mean)):
        raise ConfigError(
            f"{where('root prior', 'count_mean/count_std')}: expected a finite mean and "
            f"std > 0 (or neither, for a uniform count), got {mean}, {std}"
        )
    logits = -0.5 * ((n - mean) / std) ** 2
    return torch.softmax(logits, 0)


class RootSetPrior(dist.TorchDistribution):
    """A distribution over subsets of K candidate roots, as (..., K) 0/1 indicators.

    One count over all candidates (the constructor): n follows :func:`count_pmf` on
    ``[count_min, count_max]``; given n the set is uniform over the C(K, n) subsets, so
    ``log_prob(S) = log p(|S|) - log C(K, |S|)``. Any range works (no cap at 9 roots).

    Per-group counts (:meth:`per_group`): candidates carry group labels (K,) in 0..G-1 and each
    group g its own count pmf on ``[min_g, max_g]`` (min may be 0); the count vector (n_1..n_G)
    has p(n) ∝ Π_g p_g(n_g) restricted to ``total_min <= Σ n_g <= total_max``, and given it the set
    is uniform within each group: ``log_prob(S) = log p(n(S)) - Σ_g log C(K_g, n_g(S))``.
    Sets outside the support have log_prob ``-inf``.
    """

    arg_constraints: ClassVar[dict] = {}
    has_rsample = False
    support = tc.independent(tc.boolean, 1)

    def __init__(
        self,
        n_candidates: int,
        count_min: int = 3,
        count_max: int = 9,
        count_mean: float = 6.0,
        count_std: float = 1.0,
        validate_args=None,
    ):
        if count_max > n_candidates:
            raise ConfigError(f"{where('root prior', 'count_max')}: {count_max} exceeds the {n_candidates} candidate roots")
        self.count_mean, self.count_std = float(count_mean), float(count_std)
        self.pmf = count_pmf(int(count_min), int(count_max), self.count_mean, self.count_std)
        self._setup(
            torch.zeros(int(n_candidates), dtype=torch.int64), [(int(count_min), self.pmf)], 0, int(n_candidates), validate_args
        )
        log_count = torch.full((self.n_candidates + 1,), -math.inf, dtype=torch.float64)
        log_count[self.count_min : self.count_max + 1] = torch.log(self.pmf)
        #: log p(set | its size is n), indexed by n = 0..K (one count over all candidates only).
        self.log_prob_by_count = log_count - _log_binom(self.n_candidates, torch.arange(self.n_candidates + 1))
        self.log_count_pmf = log_count

    @classmethod
    def per_group(cls, groups, counts, total_min: int = 1, total_max: int | None = None, validate_args=None) -> RootSetPrior:
        """Per-group counts. ``groups``: (K,) ints in 0..G-1; ``counts``: G dicts with
        ``count_min``, ``count_max`` (0 <= min <= max <= group size) and optionally ``count_mean``
        and ``count_std`` (both absent: uniform); ``total_min`` / ``total_max`` bound the total
        number of roots (default: at least one, at most K)."""
        groups = torch.as_tensor(groups, dtype=torch.int64).reshape(-1)
        n_groups = len(counts)
        src = "root prior"
        if n_groups == 0 or (len(groups) and (int(groups.min()) < 0 or int(groups.max()) >= n_groups)):
            raise ConfigError(
                f"{where(src, 'groups')}: expected labels in 0..{n_groups - 1} (one count "
                f"table per group), got labels {sorted(set(groups.tolist()))}"
            )
        sizes = torch.bincount(groups, minlength=n_groups)
        spec = []
        for g, c in enumerate(counts):
            lo, hi = int(c["count_min"]), int(c["count_max"])
            if hi > int(sizes[g]):
                raise ConfigError(
                    f"{where(src, f'groups[{g}].count_max')}: {hi} exceeds the group's {int(sizes[g])} candidate roots"
                )
            spec.append((lo, count_pmf(lo, hi, c.get("count_mean"), c.get("count_std"), lowest=0)))
        total_max = len(groups) if total_max is None else int(total_max)
        obj = cls.__new__(cls)
        obj._setup(groups, spec, int(total_min), total_max, validate_args)
        return obj

    def _setup(self, groups, spec, total_min, total_max, validate_args):
        """The joint count table over the groups' ranges (``spec``: (min_g, pmf_g) per group)."""
        self.n_candidates = len(groups)
        self.groups = groups
        self.n_groups = len(spec)
        self.group_sizes = torch.bincount(groups, minlength=self.n_groups)
        self.group_min = torch.tensor([lo for lo, _ in spec], dtype=torch.int64)
        self.group_max = torch.tensor([lo + len(p) - 1 for lo, p in spec], dtype=torch.int64)
        shape = [len(p) for _, p in spec]
        if math.prod(shape) > 10_000_000:
            raise ConfigError(f"{where('root prior', 'groups')}: the joint count table {shape} is too large")
        log_joint = torch.zeros(shape, dtype=torch.float64)
        log_sets = torch.zeros(shape, dtype=torch.float64)
        total = torch.zeros(shape, dtype=torch.int64)
        for g, (lo, p) in enumerate(spec):
            view = [1] * len(spec)
            view[g] = len(p)
            n = torch.arange(lo, lo + len(p))
            log_joint = log_joint + torch.log(p).reshape(view)
            log_sets = log_sets - _log_binom(int(self.group_sizes[g]), n).reshape(view)
            total = total + n.reshape(view)
        inside = (total >= total_min) & (total <= total_max)
        log_joint = torch.where(inside, log_joint, torch.full_like(log_joint, -math.inf))
        log_z = torch.logsumexp(log_joint.reshape(-1), 0)
        if not torch.isfinite(log_z):
            raise ConfigError(
                f"{where('root prior', 'total_min/total_max')}: no count allowed by the "
                f"groups' ranges has a total in [{total_min}, {total_max}]"
            )
        #: log p(n_1..n_G) over the groups' ranges (entry n - group_min), and log p(set) by counts.
        self.log_count_table = log_joint - log_z
        self.log_set_table = self.log_count_table + log_sets
        self._count_probs = (
            spec[0][1]
            if len(spec) == 1 and total_min <= spec[0][0] and total_max >= int(self.group_max[0])
            else self.log_count_table.exp().reshape(-1)
        )
        self._strides = torch.tensor([math.prod(shape[g + 1 :]) for g in range(len(shape))], dtype=torch.int64)
        totals = total.reshape(-1)[torch.isfinite(self.log_count_table.reshape(-1))]
        self.count_min, self.count_max = int(totals.min()), int(totals.max())
        super().__init__(torch.Size(), torch.Size([self.n_candidates]), validate_args=validate_args)

    def group_counts(self, x) -> torch.Tensor:
        """Roots per group (..., G) int64 of indicators ``x`` (..., K)."""
        onehot = torch.nn.functional.one_hot(self.groups, self.n_groups).to(torch.float64)
        return torch.round(torch.as_tensor(x > 0.5, dtype=torch.float64) @ onehot).to(torch.int64)

    def group_count_pmf(self, group: int) -> torch.Tensor:
        """Marginal pmf of group ``group``'s count on its range [min_g, max_g] (float64)."""
        p = self.log_count_table.exp()
        return p.sum(dim=[d for d in range(self.n_groups) if d != group]) if self.n_groups > 1 else p

    def log_prob(self, x):
        """Log probability of root sets ``x`` (..., K): ``log p(n(S)) - Σ_g log C(K_g, n_g(S))``, and
        ``-inf`` for non-0/1 indicators or counts outside the support.
        """
        x = torch.as_tensor(x)
        binary = ((x == 0) | (x == 1)).all(-1)
        counts = self.group_counts(x)
        inside = ((counts >= self.group_min) & (counts <= self.group_max)).all(-1)
        idx = ((counts - self.group_min).clamp(min=0) * self._strides).sum(-1)
        idx = idx.clamp(max=self.log_set_table.numel() - 1)
        lp = self.log_set_table.reshape(-1)[idx]
        return torch.where(binary & inside, lp, torch.full_like(lp, -math.inf))

    def sample(self, sample_shape=(), generator: torch.Generator | None = None):
        """Root sets (*sample_shape, K) as float64 0/1 indicators: a count vector drawn from the joint
        count pmf, then a uniform subset of that size within each group.

        Args:
            sample_shape: leading shape of the draws.
            generator: the random source (None: torch's global generator).
        """
        shape = torch.Size(sample_shape)
        n = int(math.prod(shape)) if len(shape) else 1
        u = torch.rand(n, dtype=torch.float64, generator=generator)
        cdf = torch.cumsum(self._count_probs, 0)
        flat = torch.searchsorted(cdf, u * cdf[-1]).clamp(max=len(cdf) - 1)
        counts = self.group_min + (flat[:, None] // self._strides) % (self.group_max - self.group_min + 1)
        keys = torch.rand(n, self.n_candidates, dtype=torch.float64, generator=generator)
        if self.n_groups > 1:  # sort by group first: ranks within each group
            keys = keys + self.groups.to(torch.float64)
        ranks = torch.argsort(torch.argsort(keys, dim=1), dim=1)
        start = torch.cumsum(self.group_sizes, 0) - self.group_sizes
        out = (ranks - start[self.groups] < counts[:, self.groups]).to(torch.float64)
        return out.reshape(*shape, self.n_candidates)


def _log_binom(k: int, n: torch.Tensor) -> torch.Tensor:
    """Log C(k, n) (float64) for integer tensors 0 <= n <= k."""
    n = n.to(torch.float64)
    return torch.lgamma(torch.tensor(k + 1.0, dtype=torch.float64)) - torch.lgamma(n + 1) - torch.lgamma(k - n + 1)


class JointPrior(dist.TorchDistribution):
    """The prior over the flat ``theta`` (B, D + K): a continuous prior times a root-set prior."""

    arg_constraints: ClassVar[dict] = {}
    has_rsample = False

    def __init__(
        self, layout: ParameterLayout, continuous: dist.TorchDistribution, roots: RootSetPrior | None = None, validate_args=None
    ):
        shape = tuple(getattr(continuous, "event_shape", ())) or tuple(continuous.sample((1,)).shape[1:])
        if shape != (layout.n_continuous,):
            raise ConfigError(f"{where('JointPrior', 'continuous')}: event shape {shape} != ({layout.n_continuous},)")
        if (roots is None) != (layout.n_roots == 0) or (roots is not None and roots.n_candidates != layout.n_roots):
            raise ConfigError(
                f"{where('JointPrior', 'roots')}: root prior does not match the layout's {layout.n_roots} candidates"
            )
        self.layout, self.continuous, self.roots = layout, continuous, roots
        super().__init__(torch.Size(), torch.Size([layout.width]), validate_args=validate_args)

    @property
    def support(self):
        """The whole real space of ``theta`` (D + K,); :meth:`log_prob` gives ``-inf`` outside the prior's support."""
        return tc.independent(tc.real, 1)

    def sample(self, sample_shape=(), generator: torch.Generator | None = None):
        """Particles ``theta`` (*sample_shape, D + K) float64: continuous draws, then root sets.

        A continuous prior whose ``sample`` takes no ``generator`` (a plain pyro distribution) draws in
        a forked torch RNG state seeded from ``generator``, so the result still follows from it and the
        process-wide generator is left as it was.

        Args:
            sample_shape: leading shape of the draws.
            generator: the random source (None: torch's global generator).
        """
        shape = torch.Size(sample_shape)
        n = int(math.prod(shape)) if len(shape) else 1
        try:
            cont = self.continuous.sample((n,), generator=generator)
        except TypeError:  # a plain pyro distribution: it only draws from the global generator,
            # so draw in a forked RNG state seeded from ours (process-wide state is untouched)
            seed = int(torch.randint(0, 2**62, (1,), generator=generator))
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                cont = self.continuous.sample((n,))
        cont = cont.to(torch.float64)
        if self.roots is None:
            return cont.reshape(*shape, self.layout.width)
        roots = self.roots.sample((n,), generator=generator)
        return torch.cat([cont, roots], -1).reshape(*shape, self.layout.width)

    def log_prob(self, theta):
        """Log prior of ``theta`` (..., D + K): the continuous prior's log density plus the root-set
        prior's log probability.
        """
        theta = torch.as_tensor(theta, dtype=torch.float64)
        d = self.layout.n_continuous
        lp = self.continuous.log_prob(theta[..., :d]).to(torch.float64)
        if self.roots is not None:
            lp = lp + self.roots.log_prob(theta[..., d:])
        return lp
