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
        raise ConfigError(f"{where(source, 'ordering')}: expected 'a >= b' or 'a <= b', "
                          f"got {text!r}")
    for name in (left, right):
        if name not in names:
            raise ConfigError(f"{where(source, 'ordering')}: {name!r} in {text!r} is not an "
                              f"inferred parameter; have {list(names)}")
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

    def __init__(self, low, high, orderings: Sequence[tuple[int, int]] = (), names=None,
                 validate_args=None):
        low = torch.as_tensor(low, dtype=torch.float64).reshape(-1)
        high = torch.as_tensor(high, dtype=torch.float64).reshape(-1)
        src = "BoxPrior"
        if low.shape != high.shape or low.numel() == 0:
            raise ConfigError(f"{where(src, 'low/high')}: expected equal non-empty shapes, got "
                              f"{tuple(low.shape)} and {tuple(high.shape)}")
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (high > low).all()):
            raise ConfigError(f"{where(src, 'low/high')}: expected finite low < high, got "
                              f"{low.tolist()} / {high.tolist()}")
        self.low, self.high = low, high
        self.names = tuple(names) if names is not None else tuple(f"x{i}" for i in range(len(low)))
        used: set[int] = set()
        log_volume = float(torch.log(high - low).sum())
        for big, small in orderings:
            if big in used or small in used or big == small:
                raise ConfigError(f"{where(src, 'orderings')}: ordering pairs must not share "
                                  f"parameters; got {list(orderings)}")
            used.update((big, small))
            p = _prob_ge(float(low[big]), float(high[big]), float(low[small]), float(high[small]))
            if p <= 0:
                raise ConfigError(f"{where(src, 'orderings')}: {self.names[big]} >= "
                                  f"{self.names[small]} is impossible inside the box")
            log_volume += math.log(p)
        self.orderings = tuple((int(a), int(b)) for a, b in orderings)
        self.log_volume = log_volume
        super().__init__(torch.Size(), torch.Size([len(low)]), validate_args=validate_args)

    @property
    def support(self):
        return tc.independent(tc.interval(self.low, self.high), 1)

    def inside(self, x: torch.Tensor) -> torch.Tensor:
        """Bool (...,): x lies in the box and satisfies the orderings."""
        ok = ((x >= self.low) & (x <= self.high)).all(-1)
        for big, small in self.orderings:
            ok = ok & (x[..., big] >= x[..., small])
        return ok

    def log_prob(self, x):
        x = torch.as_tensor(x, dtype=torch.float64)
        inside = self.inside(x)
        return torch.where(inside, torch.full(inside.shape, -self.log_volume, dtype=torch.float64),
                           torch.full(inside.shape, -math.inf, dtype=torch.float64))

    def sample(self, sample_shape=(), generator: torch.Generator | None = None):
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


def count_pmf(count_min: int, count_max: int, mean: float, std: float) -> torch.Tensor:
    """Discretised normal over the root count: p(n) ∝ N(n; mean, std) for n in [min, max].

    Returns a float64 tensor of length ``count_max - count_min + 1``; entry ``n - count_min`` is
    p(n) (the authors' code read ``pdf[n - 1 - min]``, an off-by-one; here the index is exact).
    """
    if not (1 <= count_min <= count_max):
        raise ConfigError(f"{where('root prior', 'count_min/count_max')}: expected 1 <= min <= "
                          f"max, got {count_min}, {count_max}")
    if not (std > 0 and math.isfinite(mean)):
        raise ConfigError(f"{where('root prior', 'count_std')}: expected > 0, got {std}")
    n = torch.arange(count_min, count_max + 1, dtype=torch.float64)
    logits = -0.5 * ((n - mean) / std) ** 2
    return torch.softmax(logits, 0)


class RootSetPrior(dist.TorchDistribution):
    """A distribution over subsets of K candidate roots, as (..., K) 0/1 indicators.

    The count n follows :func:`count_pmf` on ``[count_min, count_max]``; given n, the set is
    uniform over the C(K, n) subsets, so ``log_prob(S) = log p(|S|) - log C(K, |S|)``.
    Any range works (no cap at 9 roots).
    """

    arg_constraints: ClassVar[dict] = {}
    has_rsample = False
    support = tc.independent(tc.boolean, 1)

    def __init__(self, n_candidates: int, count_min: int = 3, count_max: int = 9,
                 count_mean: float = 6.0, count_std: float = 1.0, validate_args=None):
        if count_max > n_candidates:
            raise ConfigError(f"{where('root prior', 'count_max')}: {count_max} exceeds the "
                              f"{n_candidates} candidate roots")
        self.n_candidates = int(n_candidates)
        self.count_min, self.count_max = int(count_min), int(count_max)
        self.count_mean, self.count_std = float(count_mean), float(count_std)
        self.pmf = count_pmf(self.count_min, self.count_max, self.count_mean, self.count_std)
        k = torch.arange(self.n_candidates + 1, dtype=torch.float64)
        log_binom = (torch.lgamma(torch.tensor(self.n_candidates + 1.0, dtype=torch.float64))
                     - torch.lgamma(k + 1) - torch.lgamma(self.n_candidates - k + 1))
        log_count = torch.full((self.n_candidates + 1,), -math.inf, dtype=torch.float64)
        log_count[self.count_min: self.count_max + 1] = torch.log(self.pmf)
        #: log p(set | its size is n), indexed by n = 0..K.
        self.log_prob_by_count = log_count - log_binom
        self.log_count_pmf = log_count
        super().__init__(torch.Size(), torch.Size([self.n_candidates]),
                         validate_args=validate_args)

    def log_prob(self, x):
        x = torch.as_tensor(x)
        binary = ((x == 0) | (x == 1)).all(-1)
        counts = (x > 0.5).sum(-1)
        lp = self.log_prob_by_count[counts]
        return torch.where(binary, lp, torch.full_like(lp, -math.inf))

    def sample(self, sample_shape=(), generator: torch.Generator | None = None):
        shape = torch.Size(sample_shape)
        n = int(math.prod(shape)) if len(shape) else 1
        u = torch.rand(n, dtype=torch.float64, generator=generator)
        cdf = torch.cumsum(self.pmf, 0)
        counts = self.count_min + torch.searchsorted(cdf, u * cdf[-1]).clamp(max=len(cdf) - 1)
        keys = torch.rand(n, self.n_candidates, dtype=torch.float64, generator=generator)
        ranks = torch.argsort(torch.argsort(keys, dim=1), dim=1)
        out = (ranks < counts[:, None]).to(torch.float64)
        return out.reshape(*shape, self.n_candidates)


class JointPrior(dist.TorchDistribution):
    """The prior over the flat ``theta`` (B, D + K): a continuous prior times a root-set prior."""

    arg_constraints: ClassVar[dict] = {}
    has_rsample = False

    def __init__(self, layout: ParameterLayout, continuous: dist.TorchDistribution,
                 roots: RootSetPrior | None = None, validate_args=None):
        shape = tuple(getattr(continuous, "event_shape", ())) or tuple(
            continuous.sample((1,)).shape[1:])
        if shape != (layout.n_continuous,):
            raise ConfigError(f"{where('JointPrior', 'continuous')}: event shape "
                              f"{shape} != ({layout.n_continuous},)")
        if (roots is None) != (layout.n_roots == 0) or (
                roots is not None and roots.n_candidates != layout.n_roots):
            raise ConfigError(f"{where('JointPrior', 'roots')}: root prior does not match the "
                              f"layout's {layout.n_roots} candidates")
        self.layout, self.continuous, self.roots = layout, continuous, roots
        super().__init__(torch.Size(), torch.Size([layout.width]), validate_args=validate_args)

    @property
    def support(self):
        return tc.independent(tc.real, 1)

    def sample(self, sample_shape=(), generator: torch.Generator | None = None):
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
        theta = torch.as_tensor(theta, dtype=torch.float64)
        d = self.layout.n_continuous
        lp = self.continuous.log_prob(theta[..., :d]).to(torch.float64)
        if self.roots is not None:
            lp = lp + self.roots.log_prob(theta[..., d:])
        return lp
