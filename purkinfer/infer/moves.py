"""Proposal kernels shared by the samplers.

Root-set moves (:class:`RootKernel`) act on (B, K) bool indicators and come with an exact,
O(K)-per-particle Metropolis–Hastings ratio for any number of roots. Derivation, with S the
current set, k = |S|, K candidates, w > 0 per-candidate weights, W(S) = Σ_{j∉S} w_j and the move
type chosen with state-independent probabilities p_add, p_remove, p_move, p_swap:

* add j ∉ S, j ∝ w:      q(S→S∪j) = p_add w_j / W(S);     reverse (remove, uniform):
  q(S∪j→S) = p_remove / (k+1).
* remove i ∈ S, uniform: q = p_remove / k;                 reverse: p_add w_i / (W(S) + w_i).
* move i ∈ S to a free neighbouring candidate j (uniform over the n(i, S) free neighbours of i):
  q = p_move / (k n(i, S)); the reverse move picks j in S' = S−i+j and i among its free
  neighbours: p_move / (k n(j, S')). Ratio n(i, S) / n(j, S') (neighbours must be symmetric).
* swap i ∈ S (uniform) with j ∉ S (∝ w): q = p_swap w_j / (k W(S)); reverse
  p_swap w_i / (k W(S')), W(S') = W(S) − w_j + w_i.

Each (S, S') pair is reached by exactly one (type, i, j) within a type, and every type is paired
with its own reverse, so each type is reversible on its own and their mixture is too. The
proposal ignores the prior; the prior ratio π(S')/π(S) is the set prior's (p(k')/p(k) ·
C(K,k)/C(K,k') for one count; per-group counts and binomials for a per-group prior), so a
proposal outside the prior's support (e.g. a group's count out of range) has ratio 0 and is
rejected before anything is simulated. No k! orderings are ever enumerated (the authors'
Dirichlet–multinomial proposal summed over all of them, capping roots at 9). A proposal that
cannot be made (no free neighbour, empty complement) is a rejection.
"""

from __future__ import annotations

import math

import torch

from ..errors import ConfigError, where
from .priors import RootSetPrior

MOVE_TYPES = ("add", "remove", "move", "swap")


def choose(weights: torch.Tensor, u: torch.Tensor):
    """Draw one column per row with probability ∝ ``weights`` (B, K) >= 0, using ``u`` (B,).

    Returns (index (B,) int64, ok (B,) bool) where ok is False for rows whose weights are all 0.
    """
    weights = weights.to(torch.float64)
    cdf = torch.cumsum(weights, 1)
    total = cdf[:, -1] if weights.shape[1] else torch.zeros(weights.shape[0], dtype=torch.float64)
    target = (u * total)[:, None]
    idx = torch.searchsorted(cdf, target, right=True).squeeze(1).clamp(max=weights.shape[1] - 1)
    return idx, total > 0


def _rows(x, idx):
    return x.gather(1, idx[:, None]).squeeze(1)


class RootKernel:
    """Discrete moves on root sets: add / remove / move-to-neighbour / swap.

    ``prior``: the :class:`RootSetPrior` (its log_prob enters the MH ratio); ``neighbours``:
    (K, K) symmetric bool matrix or None (then the "move" probability goes to "swap");
    ``probabilities``: dict of the four move-type probabilities (normalised here);
    ``weights``: (K,) positive weights for choosing the candidate to add / swap in (default
    uniform; samplers set population-informed weights per iteration with :meth:`with_weights`).
    """

    def __init__(
        self,
        prior: RootSetPrior,
        neighbours: torch.Tensor | None = None,
        probabilities: dict | None = None,
        weights: torch.Tensor | None = None,
    ):
        self.prior = prior
        self.K = prior.n_candidates
        probs = {"add": 0.2, "remove": 0.2, "move": 0.4, "swap": 0.2}
        if probabilities:
            unknown = set(probabilities) - set(MOVE_TYPES)
            if unknown:
                raise ConfigError(
                    f"{where('root moves', 'probabilities')}: unknown move types {sorted(unknown)}; expected {list(MOVE_TYPES)}"
                )
            probs.update({k: float(v) for k, v in probabilities.items()})
        if neighbours is None:
            probs["swap"] += probs["move"]
            probs["move"] = 0.0
        if any(v < 0 for v in probs.values()) or sum(probs.values()) <= 0:
            raise ConfigError(f"{where('root moves', 'probabilities')}: expected non-negative, not all zero, got {probs}")
        if (probs["add"] > 0) != (probs["remove"] > 0):
            raise ConfigError(
                f"{where('root moves', 'probabilities')}: add and remove must both "
                "be zero or both positive (each is the other's reverse)"
            )
        total = sum(probs.values())
        self.probabilities = {k: probs[k] / total for k in MOVE_TYPES}
        self._p = torch.tensor([self.probabilities[k] for k in MOVE_TYPES], dtype=torch.float64)
        self.neighbours = torch.zeros(self.K, self.K, dtype=torch.bool) if neighbours is None else neighbours.to(torch.bool)
        self.weights = self._check_weights(weights)

    def _check_weights(self, weights):
        if weights is None:
            return torch.ones(self.K, dtype=torch.float64)
        weights = torch.as_tensor(weights, dtype=torch.float64).reshape(-1)
        if weights.shape[0] != self.K or not (weights > 0).all() or not torch.isfinite(weights).all():
            raise ConfigError(f"{where('root moves', 'weights')}: expected {self.K} finite positive weights")
        return weights

    def with_weights(self, weights) -> RootKernel:
        """A copy of this kernel with new candidate weights (K,) > 0."""
        other = object.__new__(RootKernel)
        other.__dict__.update(self.__dict__)
        other.weights = self._check_weights(weights)
        return other

    # ------------------------------------------------------------------ proposals
    def propose(self, roots: torch.Tensor, generator: torch.Generator | None = None):
        """Propose one move per row of ``roots`` (B, K) bool.

        Returns ``(new_roots (B, K) bool, log_ratio (B,) float64, valid (B,) bool)`` where
        ``log_ratio`` = log[π(S') q(S'→S) / (π(S) q(S→S'))] under the root-set prior and
        ``valid`` is False where the chosen move could not be made (then new = old).
        """
        roots = roots.bool()
        B = roots.shape[0]
        u = torch.rand(5, B, dtype=torch.float64, generator=generator)
        kind, _ = choose(self._p.expand(B, -1), u[0])
        k = roots.sum(1)
        free = ~roots
        w = self.weights
        wfree = free.to(torch.float64) * w
        big_w = wfree.sum(1)
        i, has_root = choose(roots.to(torch.float64), u[1])
        j, has_free = choose(wfree, u[2])
        nb_free = self.neighbours[i] & free
        n_nb = nb_free.sum(1)
        jm, has_nb = choose(nb_free.to(torch.float64), u[3])

        is_add, is_rm, is_mv, is_sw = (kind == t for t in range(4))
        j_in = torch.where(is_mv, jm, j)
        add_j = is_add | is_mv | is_sw
        rm_i = is_rm | is_mv | is_sw
        valid = (is_add & has_free) | (is_rm & has_root) | (is_mv & has_root & has_nb) | (is_sw & has_root & has_free)
        new = roots.clone()
        rows = torch.arange(B)
        m = valid & rm_i
        new[rows[m], i[m]] = False
        m = valid & add_j
        new[rows[m], j_in[m]] = True

        log = torch.log
        kf = k.to(torch.float64)
        p = self.probabilities
        lp = {t: (math.log(p[t]) if p[t] > 0 else -math.inf) for t in MOVE_TYPES}
        w_i, w_j = w[i], w[j]
        safe_big_w = big_w.clamp(min=1e-300)
        h_add = (lp["remove"] - log(kf + 1)) - (lp["add"] + log(w_j) - log(safe_big_w))
        h_rm = (lp["add"] + log(w_i) - log(big_w + w_i)) - (lp["remove"] - log(kf.clamp(min=1)))
        n_nb_rev = (self.neighbours[jm] & ~new).sum(1)
        h_mv = log(n_nb.clamp(min=1).to(torch.float64)) - log(n_nb_rev.clamp(min=1).to(torch.float64))
        h_sw = (log(w_i) - log((big_w - w_j + w_i).clamp(min=1e-300))) - (log(w_j) - log(safe_big_w))
        hastings = torch.where(is_add, h_add, torch.where(is_rm, h_rm, torch.where(is_mv, h_mv, h_sw)))
        log_prior = self.prior.log_prob(new) - self.prior.log_prob(roots)  # -inf outside the support
        log_ratio = torch.where(valid, log_prior + hastings, torch.full_like(hastings, -math.inf))
        return new, log_ratio, valid

    # ------------------------------------------------------------------ densities
    def _stay_probability(self, old: torch.Tensor) -> torch.Tensor:
        """P(a proposal cannot be made) for each set in ``old`` (N, K)."""
        k = old.sum(1)
        free_w = ((~old).to(torch.float64) * self.weights).sum(1)
        p = self.probabilities
        nfree = (self.neighbours[None] & ~old[:, None, :]).sum(-1)  # (N, K): free nbrs of i
        stuck = ((nfree == 0) & old).sum(1).to(torch.float64) / k.clamp(min=1)
        stuck = torch.where(k == 0, torch.ones_like(stuck), stuck)
        return p["add"] * (free_w <= 0) + p["remove"] * (k == 0) + p["move"] * stuck + p["swap"] * ((k == 0) | (free_w <= 0))

    def log_transition(self, new: torch.Tensor, old: torch.Tensor, p_stay: float = 0.0) -> torch.Tensor:
        """Log K(new | old) for all pairs: ``new`` (M, K), ``old`` (N, K) bool -> (M, N).

        K is "stay with probability p_stay, otherwise one proposal (a proposal that cannot be
        made also stays)". Used for importance weights (ABC-PMC).
        """
        new, old = new.bool(), old.bool()
        added = new[:, None, :] & ~old[None]
        removed = old[None] & ~new[:, None, :]
        na, nr = added.sum(-1), removed.sum(-1)
        k = old.sum(1).to(torch.float64)[None]  # (1, N)
        w = self.weights
        big_w = ((~old).to(torch.float64) * w).sum(1)[None]
        j = added.to(torch.int8).argmax(-1)
        i = removed.to(torch.int8).argmax(-1)
        w_j = w[j]
        p = self.probabilities
        nfree = (self.neighbours[None] & ~old[:, None, :]).sum(-1)  # (N, K)
        nf_i = nfree[torch.arange(old.shape[0])[None, :].expand_as(i), i].to(torch.float64)
        adj = self.neighbours[i, j].to(torch.float64)
        kk = k.clamp(min=1)
        add = p["add"] * w_j / big_w.clamp(min=1e-300)
        rm = p["remove"] / kk
        swap1 = p["move"] * adj / (kk * nf_i.clamp(min=1)) + p["swap"] * w_j / (kk * big_w.clamp(min=1e-300))
        prob = torch.zeros(added.shape[:2], dtype=torch.float64)
        prob = torch.where((na == 1) & (nr == 0), add, prob)
        prob = torch.where((na == 0) & (nr == 1), rm.expand_as(prob), prob)
        prob = torch.where((na == 1) & (nr == 1), swap1, prob)
        prob = (1.0 - p_stay) * prob
        stay = p_stay + (1.0 - p_stay) * self._stay_probability(old)
        prob = torch.where((na == 0) & (nr == 0), stay[None].expand_as(prob), prob)
        return torch.log(prob)


def proposal_covariance(x: torch.Tensor, weights: torch.Tensor | None = None, scale: float | None = None) -> torch.Tensor:
    """Scaled (weighted) sample covariance of ``x`` (n, D): ``scale`` · Σ, default 2.38²/D.

    A small diagonal jitter keeps it positive definite when particles coincide.
    """
    n, d = x.shape
    if weights is None:
        weights = torch.full((n,), 1.0 / max(n, 1), dtype=torch.float64)
    weights = weights / weights.sum()
    mean = (weights[:, None] * x).sum(0)
    dx = x - mean
    cov = (weights[:, None, None] * dx[:, :, None] * dx[:, None, :]).sum(0)
    ess_corr = 1.0 - (weights**2).sum()
    if ess_corr > 0:
        cov = cov / ess_corr  # unbiased weighted covariance
    scale = 2.38**2 / d if scale is None else scale
    jitter = 1e-10 * (torch.diagonal(cov).max().clamp(min=0) + 1e-12)
    return scale * cov + jitter * torch.eye(d, dtype=torch.float64)


def safe_cholesky(cov: torch.Tensor) -> torch.Tensor:
    """Cholesky factor of a symmetric PSD matrix, clamping eigenvalues if needed."""
    chol, info = torch.linalg.cholesky_ex(cov)
    if int(info) == 0:
        return chol
    vals, vecs = torch.linalg.eigh(0.5 * (cov + cov.T))
    vals = vals.clamp(min=1e-12 * max(float(vals.max()), 1e-12))
    return torch.linalg.cholesky(vecs @ torch.diag(vals) @ vecs.T)


def small_matvec(x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """``x @ m.T`` for a small (D, D) matrix by broadcasting, (..., D) -> (..., D).

    For the few-parameter matrices here this avoids a BLAS call per step, whose thread start-up
    dominates (tens of ms on an oversubscribed machine) for such tiny products.
    """
    return (x.unsqueeze(-2) * m).sum(-1)


def gaussian_log_density(x: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """Log N(x; mean, L Lᵀ) for broadcastable (..., D) x and mean."""
    d = x.shape[-1]
    inv = torch.linalg.solve_triangular(chol, torch.eye(d, dtype=chol.dtype), upper=False)
    z = small_matvec(x - mean, inv)
    return -0.5 * (z**2).sum(-1) - torch.log(torch.diagonal(chol)).sum() - 0.5 * d * math.log(2 * math.pi)
