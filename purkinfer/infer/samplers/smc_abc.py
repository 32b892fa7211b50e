"""Adaptive SMC-ABC with replenishment (Drovandi & Pettitt 2011), as extended by Camps et al.

Each iteration: sort the population by discrepancy; the tolerance ε_t is the largest
discrepancy among the best ``keep_fraction`` of particles; the rest are replaced by copies
drawn uniformly from the kept ones; the copies then take R ABC-MCMC steps that target
prior × 1[D ≤ ε_t]. R follows from the acceptance of the first step, p, as
R = min(⌈log c / log(1 − p)⌉, max_mcmc_steps) so each copy moves with probability ≥ 1 − c.
An MCMC step is a root-set move (add / remove / move / swap, exact MH ratio) and a Gaussian
random walk on the continuous parameters with covariance 2.38²/d · Σ (Σ from the kept
particles), each simulated as one batch ("alternate"), or both in one proposal ("joint").
Proposals the prior rejects are never simulated.

Each history entry also records what the ABC evidence P(D ≤ ε | model) needs (``population``,
``survivors``, ``dropped_discrepancies``; :mod:`purkinfer.infer.model_choice`); entries of runs
resumed from older checkpoints simply lack them.
"""

from __future__ import annotations

import math

import torch

from ...errors import ConfigError, where
from ..moves import proposal_covariance, safe_cholesky, small_matvec
from ..problem import Problem
from .base import (
    Sampler,
    StopRule,
    _fraction,
    _positive,
    population_weights,
    register,
    unique_fraction,
)


@register
class SMCABC(Sampler):
    """``particles``: population size; ``keep_fraction``: fraction kept per iteration (the
    authors: (576 − 72)/576 = 0.875); ``max_mcmc_steps``: cap on R (100); ``move_probability``:
    1 − c, the chance each replenished particle moves at least once (0.95); ``moves``:
    "alternate" or "joint"; ``root_moves``: probabilities of add/remove/move/swap;
    ``population_informed``: weight of the population's root frequencies in add/swap
    proposals (0 = uniform); ``covariance_scale``: multiplies Σ (default 2.38²/d)."""

    name = "smc-abc"

    def __init__(
        self,
        stop: StopRule,
        particles: int = 512,
        keep_fraction: float = 0.5,
        max_mcmc_steps: int = 100,
        move_probability: float = 0.95,
        moves: str = "alternate",
        root_moves: dict | None = None,
        population_informed: float = 0.5,
        covariance_scale: float | None = None,
    ):
        super().__init__(stop)
        src = f"sampler {self.name}"
        self.particles = _positive(particles, "particles", src, integer=True)
        if self.particles < 4:
            raise ConfigError(f"{where(src, 'particles')}: expected >= 4, got {particles}")
        self.keep_fraction = _fraction(keep_fraction, "keep_fraction", src, open_right=True)
        self.n_keep = max(1, min(self.particles - 1, round(self.particles * self.keep_fraction)))
        self.max_mcmc_steps = _positive(max_mcmc_steps, "max_mcmc_steps", src, integer=True)
        self.move_probability = _fraction(move_probability, "move_probability", src, open_right=True)
        if moves not in ("alternate", "joint"):
            raise ConfigError(f"{where(src, 'moves')}: expected 'alternate' or 'joint', got {moves!r}")
        self.moves = moves
        self.root_moves = dict(root_moves or {})
        self.population_informed = _fraction(population_informed, "population_informed", src, open_right=True)
        self.covariance_scale = None if covariance_scale is None else _positive(covariance_scale, "covariance_scale", src)

    # ------------------------------------------------------------------ state
    def initial_state(self, problem: Problem, generator) -> dict:
        """Initial population: ``particles`` prior draws, tolerance infinite."""
        theta = problem.prior.sample((self.particles,), generator=generator)
        d = self._evaluate(problem, theta, generator, init=True)
        state = {"theta": theta, "discrepancy": d, "tolerance": math.inf}
        state.update(self._extra_init(problem, theta, generator))
        return state

    def _extra_init(self, problem, theta, generator) -> dict:
        return {}

    def _evaluate(self, problem, theta, generator, init=False):
        return problem.discrepancies(theta, generator)

    def next_tolerance(self, state) -> float:
        """The tolerance the next iteration uses: the ``n_keep``-th smallest discrepancy of the population."""
        d = torch.sort(state["discrepancy"]).values
        return float(d[self.n_keep - 1])

    def current_tolerance(self, state) -> float:
        """The tolerance the stopping rule compares: :meth:`next_tolerance`."""
        return self.next_tolerance(state)

    def stop_reason(self, state):
        """See :meth:`Sampler.stop_reason`, with the tolerance of the next iteration (:meth:`next_tolerance`)."""
        return self.stop.reason(state, self.next_tolerance(state), unique_fraction(state["theta"]))

    def repeats(self, p: float) -> int:
        """R from the first step's move rate p."""
        if p <= 0:
            return self.max_mcmc_steps
        if p >= 1:
            return 1
        r = math.ceil(math.log(1 - self.move_probability) / math.log(1 - p))
        return int(min(max(r, 1), self.max_mcmc_steps))

    # ------------------------------------------------------------------ one iteration
    def iterate(self, problem: Problem, state: dict, generator) -> dict:
        """See :meth:`Sampler.iterate`: one replenishment step (sort, keep ``n_keep``, resample the rest
        from the kept particles, R ABC-MCMC steps at the new tolerance). The history entry adds the
        MCMC statistics and the evidence record.
        """
        layout = problem.layout
        order = torch.sort(state["discrepancy"], stable=True).indices
        for key in self._population_keys():
            state[key] = state[key][order]
        theta, d = state["theta"], state["discrepancy"]
        n_keep = self.n_keep
        eps = float(d[n_keep - 1])
        evidence = _evidence_record(d, eps)
        pick = torch.randint(0, n_keep, (self.particles - n_keep,), generator=generator)
        sub = {key: state[key][pick].clone() for key in self._population_keys()}
        kept = theta[:n_keep]
        chol = None
        if layout.n_continuous:
            cov = proposal_covariance(layout.continuous_part(kept), scale=self._scale(layout))
            chol = safe_cholesky(cov)
        kernel = self.root_kernel(problem, self.root_moves)
        if kernel is not None:
            kernel = kernel.with_weights(population_weights(layout.roots_part(kept), self.population_informed))
        moved_any = torch.zeros(len(pick), dtype=torch.bool)
        stats = {"root_proposed": 0, "root_accepted": 0, "cont_proposed": 0, "cont_accepted": 0}
        moved = self._mcmc_step(problem, sub, eps, chol, kernel, generator, stats)
        moved_any |= moved
        p = float(moved.to(torch.float64).mean()) if len(moved) else 1.0
        steps = self.repeats(p)
        for _ in range(steps - 1):
            moved_any |= self._mcmc_step(problem, sub, eps, chol, kernel, generator, stats)
        for key in self._population_keys():
            state[key] = torch.cat([state[key][:n_keep], sub[key]])
        state["tolerance"] = eps
        rate = lambda a, b: (stats[a] / stats[b]) if stats[b] else float("nan")
        return {
            "tolerance": eps,
            "acceptance": p,
            "mcmc_steps": steps,
            "moved_fraction": float(moved_any.to(torch.float64).mean()),
            "root_acceptance": rate("root_accepted", "root_proposed"),
            "continuous_acceptance": rate("cont_accepted", "cont_proposed"),
            "best_discrepancy": float(state["discrepancy"].min()),
            **evidence,
        }

    def _population_keys(self):
        return ("theta", "discrepancy")

    def _scale(self, layout):
        return 2.38**2 / layout.n_continuous if self.covariance_scale is None else self.covariance_scale

    def _mcmc_step(self, problem, sub, eps, chol, kernel, generator, stats) -> torch.Tensor:
        """One ABC-MCMC step on the replenished particles ``sub`` (in place); returns moved."""
        layout = problem.layout
        theta = sub["theta"]
        m = theta.shape[0]
        moved = torch.zeros(m, dtype=torch.bool)
        do_roots = kernel is not None
        do_cont = layout.n_continuous > 0
        if self.moves == "joint":
            proposal, log_ratio = theta.clone(), torch.zeros(m, dtype=torch.float64)
            if do_roots:
                proposal, log_ratio = self._root_proposal(layout, theta, kernel, generator)
            if do_cont:
                proposal, lr = self._cont_proposal(problem, proposal, chol, generator)
                log_ratio = log_ratio + lr
            moved |= self._accept(problem, sub, proposal, log_ratio, eps, generator, stats, "cont")
            return moved
        if do_roots:
            proposal, log_ratio = self._root_proposal(layout, theta, kernel, generator)
            moved |= self._accept(problem, sub, proposal, log_ratio, eps, generator, stats, "root")
        if do_cont:
            proposal, log_ratio = self._cont_proposal(problem, sub["theta"], chol, generator)
            moved |= self._accept(problem, sub, proposal, log_ratio, eps, generator, stats, "cont")
        return moved

    def _root_proposal(self, layout, theta, kernel, generator):
        new_roots, log_ratio, _ = kernel.propose(layout.roots_part(theta), generator)
        proposal = theta.clone()
        proposal[:, layout.n_continuous :] = new_roots.to(torch.float64)
        return proposal, log_ratio

    def _cont_proposal(self, problem, theta, chol, generator):
        layout = problem.layout
        z = torch.randn(theta.shape[0], layout.n_continuous, dtype=torch.float64, generator=generator)
        proposal = theta.clone()
        proposal[:, : layout.n_continuous] = layout.continuous_part(theta) + small_matvec(z, chol)
        return proposal, _prior_ratio(problem, proposal, theta)

    def _accept(self, problem, sub, proposal, log_ratio, eps, generator, stats, kind):
        """MH pre-screen (prior × proposal ratio), then simulate and apply the ABC indicator."""
        m = proposal.shape[0]
        u = torch.rand(m, dtype=torch.float64, generator=generator)
        pre = torch.log(u) < log_ratio
        stats[f"{kind}_proposed"] += m
        accepted = torch.zeros(m, dtype=torch.bool)
        if pre.any():
            d_new = problem.discrepancies(proposal[pre], generator)
            ok = d_new <= eps
            idx = torch.nonzero(pre).squeeze(1)[ok]
            sub["theta"][idx] = proposal[idx]
            sub["discrepancy"][idx] = d_new[ok]
            accepted[idx] = True
        stats[f"{kind}_accepted"] += int(accepted.sum())
        return accepted


def _evidence_record(d: torch.Tensor, eps: float) -> dict:
    """What the ABC evidence needs from the population an iteration starts from (sorted
    discrepancies ``d`` (N,), which target prior × 1[D ≤ ε_{t-1}]) at its new tolerance ε_t:
    ``population`` N, ``survivors`` #{d ≤ ε_t} (ties included) and the sorted finite
    ``dropped_discrepancies`` above ε_t, so that #{d ≤ ε} is known for every ε in
    [ε_t, ε_{t-1}] (see :mod:`purkinfer.infer.model_choice`)."""
    survivors = int((d <= eps).sum())
    dropped = d[survivors:]
    return {
        "population": int(d.numel()),
        "survivors": survivors,
        "dropped_discrepancies": dropped[torch.isfinite(dropped)].tolist(),
    }


def _prior_ratio(problem, proposal, theta):
    lr = problem.prior.log_prob(proposal) - problem.prior.log_prob(theta)
    return torch.nan_to_num(lr, nan=-math.inf, posinf=math.inf, neginf=-math.inf)
