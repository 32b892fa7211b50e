"""A :class:`Problem` is everything a sampler may know: a prior over the flat ``theta``, a batched
simulator and a discrepancy. Samplers never see hearts, so the same code runs on toy problems.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ..errors import ConfigError, SimulationError, where
from .parameters import ParameterLayout
from .priors import JointPrior


def in_process(fn: Callable[[torch.Tensor], Any], chunks: list) -> list:
    """The default ``map_batches``: ``[fn(chunk) for chunk in chunks]``, here, in order."""
    return [fn(c) for c in chunks]


def _neighbour_matrix(neighbours, k: int, source: str) -> torch.Tensor | None:
    if neighbours is None:
        return None
    if isinstance(neighbours, (torch.Tensor, np.ndarray)) and np.asarray(neighbours).dtype == bool:
        adj = torch.as_tensor(np.asarray(neighbours), dtype=torch.bool)
        if adj.shape != (k, k):
            raise ConfigError(f"{where(source, 'root_neighbours')}: expected ({k}, {k}) bool, got {tuple(adj.shape)}")
    else:
        rows = list(neighbours)
        if len(rows) != k:
            raise ConfigError(f"{where(source, 'root_neighbours')}: expected {k} rows, got {len(rows)}")
        adj = torch.zeros(k, k, dtype=torch.bool)
        for i, row in enumerate(rows):
            for j in np.asarray(row, dtype=np.int64).reshape(-1):
                if j < 0:
                    continue  # padding
                if j >= k:
                    raise ConfigError(f"{where(source, 'root_neighbours')}: candidate {i} lists neighbour {j}, expected < {k}")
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
    ``map_batches(fn, chunks) -> list``: how the ``batch_size`` chunks of one call are simulated
    and scored (``fn`` maps one (b, D+K) chunk to its result; results in chunk order); default
    :func:`in_process`. Another mapper (e.g. a Dask one) sees only ``fn``, a bound method of this
    problem, and the chunks; a simulator that takes a generator cannot be mapped elsewhere.
    A pickled problem (what such a mapper ships) maps in-process again.
    """

    def __init__(
        self,
        prior,
        simulate: Callable[..., Any],
        discrepancy: Callable[[Any], torch.Tensor],
        *,
        root_neighbours=None,
        differentiable: bool | None = None,
        batch_size: int | None = None,
        name: str = "problem",
        names=None,
        root_labels=None,
        root_times=None,
        fixed: dict | None = None,
        map_batches: Callable[..., list] | None = None,
    ):
        if not isinstance(prior, JointPrior):
            if not (callable(getattr(prior, "sample", None)) and callable(getattr(prior, "log_prob", None))):
                raise ConfigError(
                    f"{where(name, 'prior')}: expected a JointPrior or a "
                    f"distribution with sample and log_prob, got "
                    f"{type(prior).__name__}"
                )
            shape = tuple(getattr(prior, "event_shape", ())) or tuple(prior.sample((1,)).shape[1:])
            if len(shape) != 1:
                raise ConfigError(f"{where(name, 'prior')}: expected samples of shape (B, D), got event shape {shape}")
            names = tuple(names) if names is not None else tuple(f"theta{i}" for i in range(shape[0]))
            prior = JointPrior(ParameterLayout(names), prior)
        self.prior = prior
        self.layout: ParameterLayout = prior.layout
        self._simulate = simulate
        try:
            params = inspect.signature(simulate).parameters
            self._takes_generator = "generator" in params or any(p.kind == p.VAR_KEYWORD for p in params.values())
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
        self.map_batches = map_batches

    @property
    def map_batches(self) -> Callable[..., list]:
        """How one call's chunks are mapped (see the class docstring)."""
        return self._map_batches

    @map_batches.setter
    def map_batches(self, mapper) -> None:
        mapper = in_process if mapper is None else mapper
        if not callable(mapper):
            raise ConfigError(
                f"{where(self.name, 'map_batches')}: expected a callable (fn, chunks) -> list, got {type(mapper).__name__}"
            )
        if mapper is not in_process and self._takes_generator:
            raise ConfigError(
                f"{where(self.name, 'map_batches')}: this problem's simulator takes a "
                "generator (draws random numbers), so its batches cannot run elsewhere "
                "with the same results; keep the in-process default"
            )
        self._map_batches = mapper

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_map_batches"] = in_process  # a shipped copy simulates where it lands
        return state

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
            raise SimulationError(f"{where(self.name, 'discrepancy')}: expected ({n},) values, got {tuple(d.shape)}")
        if torch.isnan(d).any():
            raise SimulationError(f"{where(self.name, 'discrepancy')}: NaN for {int(torch.isnan(d).sum())} of {n} particles")
        return d

    def _mapped(self, fn, theta: torch.Tensor, generator) -> list:
        """``map_batches`` over the chunks of ``theta``, results checked to be one per chunk."""
        if self._takes_generator:
            fn = functools.partial(fn, generator=generator)
        chunks = [theta[a:b] for a, b in self._chunks(theta.shape[0])]
        results = list(self._map_batches(fn, chunks))
        if len(results) != len(chunks):
            raise SimulationError(
                f"{where(self.name, 'map_batches')}: expected {len(chunks)} results (one per chunk), got {len(results)}"
            )
        return results

    def score_chunk(self, theta: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Simulate and score one chunk ``theta`` (b, D+K): float64 (b,) (what is mapped)."""
        with torch.no_grad():
            d = self.discrepancy(self.simulate(theta, generator))
        return torch.as_tensor(d).detach().to(torch.float64).reshape(-1)

    def discrepancies(self, theta: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Simulate and score ``theta`` (B, D+K): returns float64 (B,); counts B simulations."""
        n = theta.shape[0]
        if n == 0:
            return torch.zeros(0, dtype=torch.float64)
        self.layout.check(theta, self.name)
        results = self._mapped(self.score_chunk, theta, generator)
        out = [self._checked(d, b - a) for d, (a, b) in zip(results, self._chunks(n))]
        self.simulations += n
        return torch.cat(out)

    def discrepancies_and_grad(self, theta: torch.Tensor, generator=None):
        """Discrepancy (B,) and its gradient (B, D) with respect to the continuous columns."""
        if not self.differentiable:
            raise ConfigError(
                f"{where(self.name, 'differentiable')}: this problem's simulator "
                "is not differentiable; pick a gradient-free sampler"
            )
        n, d_cont = theta.shape[0], self.layout.n_continuous
        if n == 0:
            return (torch.zeros(0, dtype=torch.float64), torch.zeros(0, d_cont, dtype=torch.float64))
        self.layout.check(theta, self.name)
        values, grads = [], []
        for (d, g), (a, b) in zip(self._mapped(self.score_and_grad_chunk, theta, generator), self._chunks(n)):
            values.append(self._checked(d, b - a))
            if not torch.isfinite(g).all():
                raise SimulationError(
                    f"{where(self.name, 'gradient')}: non-finite gradient for {int((~torch.isfinite(g)).any(1).sum())} particles"
                )
            grads.append(g)
        self.simulations += n
        return torch.cat(values), torch.cat(grads)

    def score_and_grad_chunk(self, theta: torch.Tensor, generator=None):
        """(discrepancy (b,), gradient (b, D)) of one chunk, both float64 (what is mapped)."""
        d_cont = self.layout.n_continuous
        cont = theta[:, :d_cont].detach().clone().requires_grad_(True)
        full = torch.cat([cont, theta[:, d_cont:].detach()], 1)
        d = torch.as_tensor(self.discrepancy(self.simulate(full, generator))).reshape(-1)
        (g,) = torch.autograd.grad(d.sum(), cont, allow_unused=True)
        g = torch.zeros_like(cont) if g is None else g
        return d.detach().to(torch.float64), g.detach().to(torch.float64)
