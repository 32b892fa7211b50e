"""Population Monte Carlo ABC with an adaptive tolerance (Beaumont et al. 2009; the tolerance
schedule follows the quantile rule common since Del Moral et al. 2012 / Lenormand et al. 2013).

Generation t: ε_t = the ``quantile`` of the previous generation's discrepancies. Particles are
drawn from the previous weighted population, perturbed (continuous: Gaussian with covariance
``covariance_scale`` × the weighted covariance, 2 by Beaumont's rule; roots: stay with
probability ``root_stay``, else one add/remove/move/swap proposal) and kept when D ≤ ε_t, until
``particles`` are accepted. Weights are w_i ∝ π(θ_i) / Σ_j w_j K(θ_i | θ_j), with K the exact
density of the mixed continuous × root-set kernel.
"""

from __future__ import annotations

import math

import torch

from ...errors import ConfigError, where
from ..moves import gaussian_log_density, proposal_covariance, safe_cholesky, small_matvec
from ..problem import Problem
from .base import Sampler, StopRule, _fraction, _positive, population_weights, register


@register
class ABCPMC(Sampler):
    """``particles``; ``quantile`` (α of the tolerance schedule); ``covariance_scale`` (2);
    ``root_stay``: probability the root set is left unchanged by the perturbation;
    ``root_moves``: add/remove/move/swap probabilities; ``population_informed``;
    ``max_batch``: most proposals simulated per batch (multiple of ``particles``);
    ``min_acceptance``: stop when a generation's acceptance rate falls below it."""

    name = "abc-pmc"

    def __init__(
        self,
        stop: StopRule,
        particles: int = 512,
        quantile: float = 0.5,
        covariance_scale: float = 2.0,
        root_stay: float = 0.5,
        root_moves: dict | None = None,
        population_informed: float = 0.5,
        max_batch: int = 8,
        min_acceptance: float = 0.0,
    ):
        super().__init__(stop)
        src = f"sampler {self.name}"
        self.particles = _positive(particles, "particles", src, integer=True)
        self.quantile = _fraction(quantile, "quantile", src, open_right=True)
        if self.quantile <= 0:
            raise ConfigError(f"{where(src, 'quantile')}: expected in (0, 1)")
        self.covariance_scale = _positive(covariance_scale, "covariance_scale", src)
        self.root_stay = _fraction(root_stay, "root_stay", src, open_right=True)
        self.root_moves = dict(root_moves or {})
        self.population_informed = _fraction(population_informed, "population_informed", src, open_right=True)
        self.max_batch = _positive(max_batch, "max_batch", src, integer=True)
        self.min_acceptance = _fraction(min_acceptance, "min_acceptance", src)

    def initial_state(self, problem: Problem, generator) -> dict:
        """Initial population: ``particles`` prior draws with equal weights; the tolerance is their
        largest discrepancy.
        """
        theta = problem.prior.sample((self.particles,), generator=generator)
        d = problem.discrepancies(theta, generator)
        return {
            "theta": theta,
            "discrepancy": d,
            "tolerance": float(d.max()),
            "weights": torch.full((self.particles,), 1.0 / self.particles, dtype=torch.float64),
            "acceptance": 1.0,
        }

    def current_tolerance(self, state) -> float:
        """The tolerance ε_t of the current generation."""
        return state["tolerance"]

    def stop_reason(self, state):
        """See :meth:`Sampler.stop_reason`; also stops once a generation's acceptance rate falls below
        ``min_acceptance``.
        """
        if state["iteration"] > 0 and state["acceptance"] < self.min_acceptance:
            return f"acceptance {state['acceptance']:.4f} < {self.min_acceptance}"
        return super().stop_reason(state)

    def _next_tolerance(self, d, w):
        order = torch.sort(d).indices
        cdf = torch.cumsum(w[order], 0)
        k = int(torch.searchsorted(cdf, torch.tensor(self.quantile * float(cdf[-1]), dtype=torch.float64)))
        return float(d[order][min(k, len(d) - 1)])

    def iterate(self, problem: Problem, state: dict, generator) -> dict:
        """See :meth:`Sampler.iterate`: one PMC generation at the weighted ``quantile`` of the current
        discrepancies. When the simulation budget runs out before ``particles`` are accepted, the
        previous generation is kept (history entry ``complete = False``).
        """
        layout = problem.layout
        theta, w, d = state["theta"], state["weights"], state["discrepancy"]
        eps = self._next_tolerance(d, w)
        dc = layout.n_continuous
        chol = None
        if dc:
            cov = proposal_covariance(layout.continuous_part(theta), w, self.covariance_scale)
            chol = safe_cholesky(cov)
        kernel = self.root_kernel(problem, self.root_moves)
        if kernel is not None:
            kernel = kernel.with_weights(population_weights(layout.roots_part(theta), self.population_informed))
        need = self.particles
        acc_theta, acc_d = [], []
        proposed = 0
        spent = 0
        rate = max(state["acceptance"], 1e-3)
        budget = self.stop.max_simulations
        while need > 0:
            n = int(min(math.ceil(1.2 * need / rate), self.max_batch * self.particles))
            n = max(n, need)
            parents = torch.multinomial(w, n, replacement=True, generator=generator)
            prop = theta[parents].clone()
            if dc:
                z = torch.randn(n, dc, dtype=torch.float64, generator=generator)
                prop[:, :dc] = prop[:, :dc] + small_matvec(z, chol)
            if kernel is not None:
                old = layout.roots_part(prop)
                new, _, _ = kernel.propose(old, generator)
                stay = torch.rand(n, dtype=torch.float64, generator=generator) < self.root_stay
                prop[:, dc:] = torch.where(stay[:, None], old, new).to(torch.float64)
            ok = torch.isfinite(problem.prior.log_prob(prop))
            cand = prop[ok]
            if budget is not None:
                cand = cand[: max(budget - int(state["simulations"]) - spent, 0)]
            dd = problem.discrepancies(cand, generator)
            spent += cand.shape[0]
            proposed += n
            good = dd <= eps
            acc_theta.append(cand[good][:need])
            acc_d.append(dd[good][:need])
            need -= int(acc_theta[-1].shape[0])
            rate = max(sum(t.shape[0] for t in acc_theta) / proposed, 1e-3)
            if budget is not None and int(state["simulations"]) + spent >= budget and need > 0:
                break
        if need > 0:  # budget exhausted mid-generation: keep the previous generation
            state["acceptance"] = rate
            return {
                "tolerance": state["tolerance"],
                "acceptance": rate,
                "complete": False,
                "ess": float(1 / (w**2).sum()),
                "best_discrepancy": float(d.min()),
            }
        new_theta = torch.cat(acc_theta)
        new_d = torch.cat(acc_d)
        log_k = torch.zeros(new_theta.shape[0], theta.shape[0], dtype=torch.float64)
        if dc:
            log_k = log_k + gaussian_log_density(new_theta[:, None, :dc], theta[None, :, :dc], chol)
        if kernel is not None:
            log_k = log_k + kernel.log_transition(layout.roots_part(new_theta), layout.roots_part(theta), self.root_stay)
        log_w = problem.prior.log_prob(new_theta) - torch.logsumexp(torch.log(w)[None, :] + log_k, dim=1)
        new_w = torch.softmax(log_w, 0)
        state.update(theta=new_theta, discrepancy=new_d, weights=new_w, tolerance=eps, acceptance=self.particles / proposed)
        return {
            "tolerance": eps,
            "acceptance": self.particles / proposed,
            "complete": True,
            "ess": float(1 / (new_w**2).sum()),
            "best_discrepancy": float(new_d.min()),
        }
