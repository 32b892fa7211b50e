"""The common interface of the ionic models.

Every model holds its state as ONE tensor of shape ``(S, n_cells)`` (state variables first, cells
second, so each variable is a contiguous row) and advances it by one first-order Rush–Larsen step:
gating variables with the exact exponential update of their linear ODE at frozen V, everything
else (V, concentrations) with forward Euler. Units: V in mV, time in ms, currents in µA/µF
(= pA/pF = mV/ms). ``i_stim`` is an applied current, positive depolarising.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import torch

from ...errors import ConfigError, SimulationError, where


def rush_larsen(x: torch.Tensor, x_inf: torch.Tensor, tau: torch.Tensor, dt: float) -> torch.Tensor:
    """Exact step of dx/dt = (x_inf − x)/tau over dt (ms) with x_inf, tau frozen."""
    return x_inf + (x - x_inf) * torch.exp(-dt / tau)


def _sel(cond: torch.Tensor, a, b, like: torch.Tensor) -> torch.Tensor:
    """``where(cond, a, b)`` for two constants (or per-cell parameter tensors), in the dtype/device of ``like``."""
    a = a if torch.is_tensor(a) else like.new_full((), a)
    b = b if torch.is_tensor(b) else like.new_full((), b)
    return torch.where(cond, a, b)


class CellModel(ABC):
    """Base class: subclasses set ``name``, ``state_names``, ``v_index`` and implement
    :meth:`initial_state` and :meth:`step`."""

    name: str = "cell"
    state_names: tuple[str, ...] = ()
    v_index: int = 0
    #: Default floating type; detailed models may prefer float64.
    default_dtype = torch.float64

    @property
    def independent_cells(self) -> bool:
        """True when :meth:`step` on any block of cells equals that block of the whole step, so a
        solver may step blocks: false when the model holds per-cell data (parameter tensors)."""
        p = getattr(self, "p", None)
        return p is None or not any(torch.is_tensor(v) and v.ndim > 0 for v in vars(p).values())

    @property
    def n_states(self) -> int:
        """Number S of state variables (rows of the state tensor)."""
        return len(self.state_names)

    def state_index(self, name: str) -> int:
        """Row of the state variable ``name`` in the state tensor; a :class:`ConfigError` for an unknown name."""
        try:
            return self.state_names.index(name)
        except ValueError:
            raise ConfigError(f"{where(self.name, 'state')}: no state {name!r}; have {self.state_names}") from None

    @abstractmethod
    def initial_state(self, n_cells: int, dtype=None, device=None) -> torch.Tensor:
        """(S, n_cells) resting state."""

    @abstractmethod
    def step(self, state: torch.Tensor, i_stim, dt: float) -> torch.Tensor:
        """State after one Rush–Larsen step of ``dt`` ms; ``i_stim`` (n_cells,) or scalar, µA/µF.

        Implementations return ``torch.stack`` of the new rows: row assignments into an empty
        tensor compile (inductor) to a select chain over every row, 2-3x slower."""

    def prepare(self, dt: float, dtype, device) -> None:
        """Build what :meth:`step` needs for this ``dt`` ahead of a (compiled) run, e.g. lookup
        tables; a no-op for models without any."""

    def check_state(self, state: torch.Tensor, source: str | None = None) -> None:
        """Raise SimulationError when ``state`` has the wrong shape or a non-finite entry."""
        src = source or self.name
        if state.ndim != 2 or state.shape[0] != self.n_states:
            raise SimulationError(f"{where(src, 'state')}: expected shape ({self.n_states}, n_cells), got {tuple(state.shape)}")
        bad = ~torch.isfinite(state)
        if bad.any():
            s, c = (int(v) for v in torch.nonzero(bad)[0])
            raise SimulationError(f"{where(src, 'state')}: non-finite value in state {self.state_names[s]!r} of cell {c}")

    def __repr__(self):
        return f"{type(self).__name__}({self.name})"


def stiffest_rate(model: CellModel, state: torch.Tensor, i_stim, dt: float, valid: torch.Tensor | None = None):
    """The stiffest rate of ``model``'s equations at ``state`` and the step it allows.

    Every row ``x`` of the state is advanced by ``model.step`` as ``x⁺ = x + dt·F_x`` (forward
    Euler for V and the concentrations; Rush–Larsen's exact gate update has the same form with
    ``F_x = (x∞ − x)(1 − e^{−dt/τ})/dt``). Linearised about ``state`` with the other rows frozen,
    forward Euler on ``dx/dt = F_x`` is stable while ``dt·|∂F_x/∂x| ≤ 2``. The diagonal
    derivatives are taken by a one-sided difference (one extra step per row, whole width, so models
    with per-cell parameters work too) of relative size √ε of the state's dtype. A Rush–Larsen gate gives ``|∂F/∂x| ≤ 1/dt``,
    so it never limits the step below ``2·dt``: the limit comes from the forward-Euler rows (V's
    sodium upstroke and peak in practice).

    Args:
        model: the cell model (prepared for ``dt``).
        state: (S, n) state.
        i_stim: the stimulus of the step, µA/µF ((n,) or scalar).
        dt: the step the model is prepared for, ms.
        valid: (n,) bool, the cells to consider (default: those whose state is finite).

    Returns:
        ``(rate (n,) float64 1/ms, row (n,) int64)``: per cell the largest ``|∂F_x/∂x|`` and the row
        it belongs to; 0 where the cell is not valid or the derivative is not finite.
    """
    state = state.detach()
    if valid is None:
        valid = torch.isfinite(state).all(0)
    eps = torch.finfo(state.dtype).eps ** 0.5
    base = model.step(state, i_stim, dt).to(torch.float64)
    rates = torch.zeros(state.shape, dtype=torch.float64, device=state.device)
    for r in range(state.shape[0]):
        p = state.clone()
        p[r] = state[r] + eps * state[r].abs().clamp(min=1.0)
        h = (p[r] - state[r]).to(torch.float64)  # the step as represented in the state's dtype
        moved = model.step(p, i_stim, dt)[r].to(torch.float64)
        rates[r] = ((moved - base[r]) / h - 1.0).abs() / dt
    rates = torch.where(torch.isfinite(rates) & valid[None, :], rates, torch.zeros_like(rates))
    rate, row = rates.max(0)
    return rate, row


def stable_step(rate: float) -> float:
    """Largest forward-Euler step (ms) for the rate ``rate`` (1/ms) of :func:`stiffest_rate`: ``2/rate``
    (``inf`` for a zero rate)."""
    return math.inf if rate <= 0 else 2.0 / rate
