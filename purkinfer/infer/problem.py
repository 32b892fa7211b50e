"""A :class:`Problem` is everything a sampler may know: a prior over the flat ``theta``, a batched
simulator and a discrepancy. Samplers never see hearts, so the same code runs on toy problems.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ..errors import ConfigError, SimulationError, where
from .parameters import ParameterLayout
from .priors import JointPrior


def _neighbour_matrix(neighbours, k: int, source: str) -> torch.Tensor | None:
    if neighbours is None:
        return None
    if isinstance(neighbours, (torch.Tensor, np.ndarray)) and np.asarray(neighbours).dtype == bool:
        adj = torch.as_tensor(np.asarray(neighbours), dtype=torch.bool)
        if adj.shape != (k, k):
            raise ConfigError(f"{where(source, 'root_neighbours')}: expected ({k}, {k}) bool, "
                              f"got {tuple(adj.shape)}")
    else:
        rows = list(neighbours)
        if len(rows) != k:
            raise ConfigError(f"{where(source, 'root_neighbours')}: expected {k} rows, got "
                              f"{len(rows)}")
        adj = torch.zeros(k, k, dtype=torch.bool)
        for i, row in enumerate(rows):
            for j in np.asarray(row, dtype=np.int64).reshape(-1):
                if j < 0:
                    continue  # padding
                if j >= k:
                    raise ConfigError(f"{where(source, 'root_neighbours')}: candidate {i} lists "
                                      f"neighbour {j}, expected < {k}")
                adj[i, j] = True
    adj = adj | adj.T  # the local move's Hastings ratio needs a symmetric relation
    adj.fill_diagonal_(False)
    return adj


class Problem:
    """Prior + batched simulator + discrepancy.

    ``simulate(theta (B, D+K) float64[, generator]) -> simulated`` (an ECG batch, or any batch
    object the discrepancy understands); ``discrepancy(simulated) -> (B,)``.
    ``root_neighbours``: for each candidate root, its neighbouring candidates (a (K, K) bool
    matrix or K index lists), used by the local "move" proposal; None disables that move.
    ``differentiable``: the simulator and discrepancy are torch-differentiable with respect to
    the continuous columns of theta (gradient samplers need this).
    ``batch_size``: simulate at most this many particles per call (memory bound), None = all.
    ``prior``: a :class:`JointPrior`, or any distribution with ``sample(shape[, generator])`` and
    ``log_prob`` over D continuous parameters (named by ``names``, default ``theta0..``).
    ``root_labels`` (K,) and ``root_times`` (K,): what each root column stands for (for hearts: a
    mesh node and its activation time), carried into the posterior. ``fixed``: parameters held
    fixed (name -> value), recorded in the posterior. ``differentiable`` defaults to the
    discrepancy's own ``differentiable`` flag.
    """

    def __init__(self, prior, simulate: Callable[..., Any],
                 discrepancy: Callable[[Any], torch.Tensor], *, root_neighbours=None,
                 differentiable: bool | None = None, batch_size: int | None = None,
                 name: str = "problem", names=None, root_labels=None, root_times=None,
                 fixed: dict | None = None):
        if not isinstance(prior, JointPrior):
            if not (callable(getattr(prior, "sample", None))
                    and callable(getattr(prior, "log_prob", None))):
                raise ConfigError(f"{where(name, 'prior')}: expected a JointPrior or a "
                                  f"distribution with sample and log_prob, got "
                                  f"{type(prior).__name__}")
            shape = tuple(getattr(prior, "event_shape", ())) or tuple(prior.sample((1,)).shape[1:])
            if len(shape) != 1:
                raise ConfigError(f"{where(name, 'prior')}: expected samples of shape (B, D), "
                                  f"got event shape {shape}")
            names = tuple(names) if names is not None else tuple(f"theta{i}"
                                                                   for i in range(shape[0]))
            prior = JointPrior(ParameterLayout(names), prior)
        self.prior = prior
        self.layout: ParameterLayout = prior.layout
        self._simulate = simulate
        try:
            params = inspect.signature(simulate).parameters
            self._takes_generator = "generator" in params or any(
                p.kind == p.VAR_KEYWORD for p in params.values())
        except (TypeError, ValueError):
            self._takes_generator = False
        self.discrepancy = discrepancy
        self.root_neighbours = _neighbour_matrix(root_neighbours, self.layout.n_roots, name)
        if differentiable is None:
            differentiable = getattr(discrepancy, "differentiable", False)
        self.differentiable = bool(differentiable)
        k = self.layout.n_roots
        self.root_labels = None if root_labels is None else np.asarray(root_labels, np.int64)
        self.root_times = None if root_times is None else np.asarray(root_times, np.float64)
        for key, arr in (("root_labels", self.root_labels), ("root_times", self.root_times)):
            if arr is not None and arr.shape != (k,):
                raise ConfigError(f"{where(name, key)}: expected ({k},), got {arr.shape}")
        self.fixed = dict(fixed or {})
        if batch_size is not None and int(batch_size) < 1:
            raise ConfigError(f"{where(name, 'batch_size')}: expected >= 1, got {batch_size}")
        self.batch_size = None if batch_size is None else int(batch_size)
        self.name = name
        self.simulations = 0

    def simulate(self, theta: torch.Tensor, generator: torch.Generator | None = None):
        """Run the simulator on ``theta`` (B, D+K) (one call, no chunking, no counting)."""
        self.layout.check(theta, self.name)
        if self._takes_generator:
            return self._simulate(theta, generator=generator)
        return self._simulate(theta)

    def _chunks(self, n: int):
        step = self.batch_size or max(n, 1)
        return [(a, min(a + step, n)) for a in range(0, n, step)]

    def _checked(self, d, n: int) -> torch.Tensor:
        d = torch.as_tensor(d).to(torch.float64).reshape(-1)
        if d.shape[0] != n:
            raise SimulationError(f"{where(self.name, 'discrepancy')}: expected ({n},) values, "
                                  f"got {tuple(d.shape)}")
        if torch.isnan(d).any():
            raise SimulationError(f"{where(self.name, 'discrepancy')}: NaN for "
                                  f"{int(torch.isnan(d).sum())} of {n} particles")
        return d

    def discrepancies(self, theta: torch.Tensor, generator: torch.Generator | None = None
                      ) -> torch.Tensor:
        """Simulate and score ``theta`` (B, D+K): returns float64 (B,); counts B simulations."""
        n = theta.shape[0]
        if n == 0:
            return torch.zeros(0, dtype=torch.float64)
        out = []
        with torch.no_grad():
            for a, b in self._chunks(n):
                out.append(self._checked(self.discrepancy(self.simulate(theta[a:b], generator)),
                                         b - a))
        self.simulations += n
        return torch.cat(out)

    def discrepancies_and_grad(self, theta: torch.Tensor, generator=None):
        """Discrepancy (B,) and its gradient (B, D) with respect to the continuous columns."""
        if not self.differentiable:
            raise ConfigError(f"{where(self.name, 'differentiable')}: this problem's simulator "
                              "is not differentiable; pick a gradient-free sampler")
        n, d_cont = theta.shape[0], self.layout.n_continuous
        if n == 0:
            return (torch.zeros(0, dtype=torch.float64),
                    torch.zeros(0, d_cont, dtype=torch.float64))
        values, grads = [], []
        for a, b in self._chunks(n):
            cont = theta[a:b, :d_cont].detach().clone().requires_grad_(True)
            full = torch.cat([cont, theta[a:b, d_cont:].detach()], 1)
            d = torch.as_tensor(self.discrepancy(self.simulate(full, generator))).reshape(-1)
            (g,) = torch.autograd.grad(d.sum(), cont, allow_unused=True)
            g = torch.zeros_like(cont) if g is None else g
            values.append(self._checked(d.detach(), b - a))
            g = g.detach().to(torch.float64)
            if not torch.isfinite(g).all():
                raise SimulationError(f"{where(self.name, 'gradient')}: non-finite gradient for "
                                      f"{int((~torch.isfinite(g)).any(1).sum())} particles")
            grads.append(g)
        self.simulations += n
        return torch.cat(values), torch.cat(grads)
