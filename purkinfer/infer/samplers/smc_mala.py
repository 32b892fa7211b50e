"""Gradient-informed SMC-ABC: the replenishment SMC-ABC of :mod:`.smc_abc` whose continuous move
is a preconditioned Metropolis-adjusted Langevin (MALA) proposal, Gibbs-alternating with the
root-set moves.

The proposal drifts down the discrepancy, U(θ) = D(θ)/τ_t with τ_t = ε_t − min D (the
spread of discrepancies inside the ABC region):
    θ' ~ N(θ − (s/2) Σ ∇U(θ), s Σ),   s = 2.38²/d · ``step_scale``,
with Σ the kept particles' covariance. The ABC-MCMC target is still prior × 1[D ≤ ε_t], so the
move is corrected with the full Metropolis–Hastings ratio π(θ') q(θ | θ') / (π(θ) q(θ' | θ)),
whose reverse density needs ∇U(θ') — available because every simulation here runs forward and
backward (autograd through the simulator and discrepancy). The gradient at the current point is
cached per particle (it belongs to the augmented ABC state (θ, simulated data)).
The problem must be ``differentiable``.
"""

from __future__ import annotations

import math

import torch

from ...errors import ConfigError, where
from ..moves import gaussian_log_density, small_matvec
from ..problem import Problem
from .base import StopRule, _positive, register
from .smc_abc import SMCABC, _prior_ratio


@register
class SMCMALA(SMCABC):
    """Options as :class:`SMCABC` plus ``step_scale`` (multiplies s) and ``drift_scale``
    (multiplies the gradient drift; 0 gives a random walk with gradient cost)."""

    name = "smc-mala"

    def __init__(
        self,
        stop: StopRule,
        particles: int = 512,
        keep_fraction: float = 0.5,
        max_mcmc_steps: int = 100,
        move_probability: float = 0.95,
        root_moves: dict | None = None,
        population_informed: float = 0.5,
        step_scale: float = 1.0,
        drift_scale: float = 1.0,
    ):
        super().__init__(
            stop,
            particles=particles,
            keep_fraction=keep_fraction,
            max_mcmc_steps=max_mcmc_steps,
            move_probability=move_probability,
            moves="alternate",
            root_moves=root_moves,
            population_informed=population_informed,
        )
        src = f"sampler {self.name}"
        self.step_scale = _positive(step_scale, "step_scale", src)
        if not (isinstance(drift_scale, (int, float)) and drift_scale >= 0):
            raise ConfigError(f"{where(src, 'drift_scale')}: expected >= 0, got {drift_scale!r}")
        self.drift_scale = float(drift_scale)

    def _population_keys(self):
        return ("theta", "discrepancy", "grad")

    def initial_state(self, problem: Problem, generator) -> dict:
        """See :meth:`SMCABC.initial_state`; also stores each particle's discrepancy gradient (``grad``)
        for the MALA proposals.

        Raises:
            ConfigError: when the problem is not differentiable.
        """
        if not problem.differentiable:
            raise ConfigError(f"{where(problem.name, 'differentiable')}: smc-mala needs a differentiable simulator")
        theta = problem.prior.sample((self.particles,), generator=generator)
        d, g = problem.discrepancies_and_grad(theta, generator)
        return {"theta": theta, "discrepancy": d, "grad": g, "tolerance": math.inf}

    def iterate(self, problem, state, generator):
        """See :meth:`SMCABC.iterate`; first sets the energy scale τ_t = ε_t − min D of the proposals'
        U = D / τ_t.
        """
        # U = D / tau with tau the spread of discrepancies inside the ABC region (scale-free, and
        # valid for discrepancies that can be negative, like plain soft-DTW).
        d = torch.sort(state["discrepancy"]).values
        self._tau = max(float(d[self.n_keep - 1] - d[0]), 1e-12)
        return super().iterate(problem, state, generator)

    def _mcmc_step(self, problem, sub, eps, chol, kernel, generator, stats):
        layout = problem.layout
        m = sub["theta"].shape[0]
        moved = torch.zeros(m, dtype=torch.bool)
        if kernel is not None:
            proposal, log_ratio = self._root_proposal(layout, sub["theta"], kernel, generator)
            u = torch.rand(m, dtype=torch.float64, generator=generator)
            pre = torch.log(u) < log_ratio
            stats["root_proposed"] += m
            if pre.any():
                d_new, g_new = problem.discrepancies_and_grad(proposal[pre], generator)
                ok = d_new <= eps
                idx = torch.nonzero(pre).squeeze(1)[ok]
                sub["theta"][idx] = proposal[idx]
                sub["discrepancy"][idx] = d_new[ok]
                sub["grad"][idx] = g_new[ok]
                moved[idx] = True
                stats["root_accepted"] += int(ok.sum())
        if layout.n_continuous:
            moved |= self._langevin(problem, sub, eps, chol, generator, stats)
        return moved

    def _langevin(self, problem, sub, eps, chol, generator, stats):
        layout = problem.layout
        dc = layout.n_continuous
        theta = sub["theta"]
        m = theta.shape[0]
        cov = small_matvec(chol, chol)  # s Σ = L Lᵀ
        tau = self._tau

        def mean(x, g):
            return x - 0.5 * self.drift_scale * small_matvec(g / tau, cov)

        x = theta[:, :dc]
        mu_f = mean(x, sub["grad"])
        z = torch.randn(m, dc, dtype=torch.float64, generator=generator)
        proposal = theta.clone()
        proposal[:, :dc] = mu_f + small_matvec(z, chol)
        log_prior = _prior_ratio(problem, proposal, theta)
        u = torch.rand(m, dtype=torch.float64, generator=generator)
        stats["cont_proposed"] += m
        finite = torch.isfinite(log_prior)
        accepted = torch.zeros(m, dtype=torch.bool)
        if not finite.any():
            return accepted
        idx = torch.nonzero(finite).squeeze(1)
        d_new, g_new = problem.discrepancies_and_grad(proposal[idx], generator)
        y = proposal[idx, :dc]
        log_fwd = gaussian_log_density(y, mu_f[idx], chol)
        log_rev = gaussian_log_density(x[idx], mean(y, g_new), chol)
        log_alpha = log_prior[idx] + log_rev - log_fwd
        ok = (d_new <= eps) & (torch.log(u[idx]) < log_alpha)
        take = idx[ok]
        sub["theta"][take] = proposal[take]
        sub["discrepancy"][take] = d_new[ok]
        sub["grad"][take] = g_new[ok]
        accepted[take] = True
        stats["cont_accepted"] += int(ok.sum())
        return accepted

    def _scale(self, layout):
        return 2.38**2 / layout.n_continuous * self.step_scale
