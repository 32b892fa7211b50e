"""Plain ABC rejection, the baseline: draw from the prior in batches, keep the best particles.

The population after a budget of S simulations is the ``particles`` draws with the smallest
discrepancies, so the tolerance is the ``particles``-th smallest discrepancy seen (a quantile
rejection sampler). With ``tolerance`` set it stops as soon as ``particles`` draws fall below it.
"""

from __future__ import annotations

import math

import torch

from ..problem import Problem
from .base import Sampler, StopRule, _positive, register


@register
class Rejection(Sampler):
    """``particles``: how many draws to keep; ``batch_size``: prior draws per iteration;
    ``tolerance``: optional acceptance threshold (stop once ``particles`` are below it)."""

    name = "rejection"

    def __init__(self, stop: StopRule, particles: int = 512, batch_size: int = 1024, tolerance: float | None = None):
        super().__init__(stop)
        src = f"sampler {self.name}"
        self.particles = _positive(particles, "particles", src, integer=True)
        self.batch_size = _positive(batch_size, "batch_size", src, integer=True)
        self.tolerance = None if tolerance is None else _positive(tolerance, "tolerance", src)

    def initial_state(self, problem: Problem, generator) -> dict:
        """Initial population: ``particles`` prior draws; the tolerance is their largest discrepancy."""
        theta = problem.prior.sample((self.particles,), generator=generator)
        d = problem.discrepancies(theta, generator)
        return self._keep({"theta": theta, "discrepancy": d})

    def _keep(self, state):
        order = torch.sort(state["discrepancy"], stable=True).indices[: self.particles]
        state["theta"], state["discrepancy"] = state["theta"][order], state["discrepancy"][order]
        state["tolerance"] = float(state["discrepancy"].max())
        return state

    def current_tolerance(self, state) -> float:
        """The largest discrepancy of the kept draws."""
        return state["tolerance"]

    def stop_reason(self, state):
        """See :meth:`Sampler.stop_reason`; also stops once every kept draw is at or below ``tolerance``
        (when set).
        """
        if self.tolerance is not None and state["tolerance"] <= self.tolerance:
            return f"{self.particles} draws below tolerance {self.tolerance:.4g}"
        return super().stop_reason(state)

    def iterate(self, problem: Problem, state: dict, generator) -> dict:
        """See :meth:`Sampler.iterate`: ``batch_size`` more prior draws (fewer when the simulation budget
        is nearly spent), keeping the ``particles`` best of all seen.
        """
        n = self.batch_size
        if self.stop.max_simulations is not None:
            n = max(1, min(n, self.stop.max_simulations - int(state["simulations"])))
        theta = problem.prior.sample((n,), generator=generator)
        d = problem.discrepancies(theta, generator)
        before = state["tolerance"]
        state["theta"] = torch.cat([state["theta"], theta])
        state["discrepancy"] = torch.cat([state["discrepancy"], d])
        self._keep(state)
        accepted = float((d <= before).to(torch.float64).mean()) if math.isfinite(before) else 1.0
        return {"tolerance": state["tolerance"], "acceptance": accepted, "best_discrepancy": float(state["discrepancy"].min())}
