"""The flat parameter layout that crosses the inference boundary.

A particle is one row of a float64 tensor ``theta`` of shape (B, D + K):

* columns ``0 .. D-1`` hold the D inferred continuous parameters, in the order of
  :attr:`ParameterLayout.continuous` (for hearts: conduction speeds in mm/ms);
* columns ``D .. D+K-1`` hold a 0/1 indicator over the K candidate root nodes
  (1 = that candidate is an active root).

Samplers only ever see this tensor and the layout; heart problems turn the indicator into the padded
``root_nodes`` / ``root_times`` arrays the Eikonal takes with :func:`indicator_to_padded`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import PurkinferError, where


class ParameterError(PurkinferError):
    """A parameter tensor does not match its layout."""


@dataclass(frozen=True)
class ParameterLayout:
    """Names and sizes of the flat parameter vector.

    ``continuous``: names of the D continuous parameters; ``n_roots``: K, the number of candidate
    roots (0 for problems without a root set).
    """

    continuous: tuple[str, ...]
    n_roots: int = 0

    def __post_init__(self):
        object.__setattr__(self, "continuous", tuple(str(n) for n in self.continuous))
        if len(set(self.continuous)) != len(self.continuous):
            raise ParameterError(f"{where('ParameterLayout', 'continuous')}: duplicate names in {self.continuous}")
        if int(self.n_roots) < 0:
            raise ParameterError(f"{where('ParameterLayout', 'n_roots')}: expected >= 0, got {self.n_roots}")
        object.__setattr__(self, "n_roots", int(self.n_roots))

    @property
    def n_continuous(self) -> int:
        """Number D of continuous parameters."""
        return len(self.continuous)

    @property
    def width(self) -> int:
        """Number of columns of ``theta``: D + K."""
        return self.n_continuous + self.n_roots

    def check(self, theta: torch.Tensor, source: str = "theta") -> torch.Tensor:
        """Validate ``theta`` (B, D + K); returns it unchanged."""
        if not isinstance(theta, torch.Tensor) or theta.ndim != 2 or theta.shape[1] != self.width:
            shape = tuple(getattr(theta, "shape", ()))
            raise ParameterError(
                f"{where(source, 'theta')}: expected a tensor of shape (B, {self.width}) for layout {self}, got {shape}"
            )
        return theta

    def continuous_part(self, theta: torch.Tensor) -> torch.Tensor:
        """The continuous columns (B, D)."""
        return theta[:, : self.n_continuous]

    def roots_part(self, theta: torch.Tensor) -> torch.Tensor:
        """The root indicator (B, K) as bool."""
        return theta[:, self.n_continuous :] > 0.5

    def join(self, continuous: torch.Tensor, roots: torch.Tensor | None = None) -> torch.Tensor:
        """Build ``theta`` (B, D + K) float64 from continuous (B, D) and a (B, K) indicator."""
        continuous = torch.as_tensor(continuous, dtype=torch.float64)
        if continuous.ndim != 2 or continuous.shape[1] != self.n_continuous:
            raise ParameterError(
                f"{where('ParameterLayout.join', 'continuous')}: expected (B, {self.n_continuous}), got {tuple(continuous.shape)}"
            )
        if self.n_roots == 0:
            return continuous.clone()
        if roots is None or roots.ndim != 2 or roots.shape != (continuous.shape[0], self.n_roots):
            raise ParameterError(
                f"{where('ParameterLayout.join', 'roots')}: expected "
                f"({continuous.shape[0]}, {self.n_roots}), got "
                f"{None if roots is None else tuple(roots.shape)}"
            )
        return torch.cat([continuous, roots.to(torch.float64)], dim=1)

    def index(self, name: str) -> int:
        """Column of a continuous parameter."""
        try:
            return self.continuous.index(name)
        except ValueError:
            raise ParameterError(
                f"{where('ParameterLayout', 'continuous')}: no parameter {name!r}; have {self.continuous}"
            ) from None


def indicator_to_padded(roots: torch.Tensor, candidates, candidate_times=None):
    """Turn a (B, K) root indicator into padded Eikonal inputs.

    ``candidates`` (K,) int node indices, ``candidate_times`` (K,) ms (None: all zero).
    Returns ``root_nodes`` (B, R) int64 padded with -1 and ``root_times`` (B, R) float64 ms
    padded with 0, where R = the largest root count in the batch (at least 1). Within a row the
    roots keep the candidates' order.
    """
    roots = torch.as_tensor(roots).bool()
    candidates = torch.as_tensor(np.array(candidates, dtype=np.int64))
    if roots.ndim != 2 or roots.shape[1] != candidates.shape[0]:
        raise ParameterError(
            f"{where('indicator_to_padded', 'roots')}: expected (B, {candidates.shape[0]}), got {tuple(roots.shape)}"
        )
    times = (
        torch.zeros(candidates.shape[0], dtype=torch.float64)
        if candidate_times is None
        else torch.as_tensor(np.array(candidate_times, dtype=np.float64))
    )
    counts = roots.sum(1)
    width = max(int(counts.max()) if roots.shape[0] else 1, 1)
    # Stable sort puts the active candidates first, in candidate order.
    order = torch.argsort((~roots).to(torch.int8), dim=1, stable=True)[:, :width]
    valid = torch.arange(width)[None, :] < counts[:, None]
    nodes = torch.where(valid, candidates[order], torch.full_like(order, -1))
    rtimes = torch.where(valid, times[order], torch.zeros((), dtype=torch.float64))
    return nodes, rtimes


def padded_to_indicator(root_nodes, candidates) -> torch.Tensor:
    """Inverse of :func:`indicator_to_padded`: padded node indices (B, R) -> (B, K) bool."""
    root_nodes = torch.as_tensor(np.asarray(root_nodes), dtype=torch.int64)
    if root_nodes.ndim == 1:
        root_nodes = root_nodes[None]
    candidates = torch.as_tensor(np.array(candidates, dtype=np.int64))
    lookup = {int(c): k for k, c in enumerate(candidates.tolist())}
    out = torch.zeros(root_nodes.shape[0], candidates.shape[0], dtype=torch.bool)
    for b, row in enumerate(root_nodes.tolist()):
        for node in row:
            if node < 0:
                continue
            if node not in lookup:
                raise ParameterError(f"{where('padded_to_indicator', 'root_nodes')}: node {node} is not a candidate root")
            out[b, lookup[node]] = True
    return out
