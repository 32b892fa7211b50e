"""Lookup tables of functions of the membrane potential alone (gating rates, exponential factors).

Most of a detailed model's exponentials depend on V only: the steady states and the Rush–Larsen
factors exp(−dt/τ(V)) of its gates, the GHK and exchanger exponentials. :class:`VoltageTable`
evaluates such functions once on a uniform V grid and interpolates them linearly, which replaces
tens of ``exp`` per cell and step by two gathered rows (the technique of CARP's LIMPET and of
TorchCor). Linear interpolation at ``dv`` = 0.05 mV is far below the models' own accuracy (the
relative error of a smooth rate is ~ dv²·|f''|/8); ``tests/test_cell_lookup.py`` compares one
step at every V, the upstroke and early plateau, and slab activation times with and without tables.

V outside [``v_min``, ``v_max``] gives NaN, never a clamped value, so a run that leaves the table's
range is reported as diverged by the solver instead of continuing with wrong rates.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from ...errors import ConfigError, where

V_MIN, V_MAX, DV = -200.0, 200.0, 0.05


class VoltageTable:
    """``rates(V) -> sequence of Q tensors`` tabulated on ``v_min:dv:v_max`` (mV).

    ``table(v)`` returns the Q interpolated values, each shaped like ``v``. The table is built in
    float64 on first use for each (dtype, device) and stored as (rows, Q) so one cell's Q values
    are contiguous.
    """

    def __init__(
        self,
        rates: Callable[[torch.Tensor], Sequence[torch.Tensor]],
        name: str,
        v_min: float = V_MIN,
        v_max: float = V_MAX,
        dv: float = DV,
        variable: str = "V",
    ):
        if not (v_max > v_min and dv > 0):
            raise ConfigError(
                f"{where(name, 'lookup table')}: expected v_max > v_min and dv > 0, got [{v_min}, {v_max}] mV step {dv}"
            )
        self.rates, self.name, self.variable = rates, name, variable
        self.v_min, self.dv = float(v_min), float(dv)
        self.rows = round((v_max - v_min) / dv) + 1
        self.v_max = self.v_min + (self.rows - 1) * self.dv
        self._tables: dict = {}

    def values(self, dtype: torch.dtype, device) -> torch.Tensor:
        """(rows, Q) table in ``dtype`` on ``device``."""
        key = (dtype, str(device))
        if key not in self._tables:
            v = torch.linspace(self.v_min, self.v_max, self.rows, dtype=torch.float64)
            cols = [torch.as_tensor(c, dtype=torch.float64).expand(self.rows) for c in self.rates(v)]
            tab = torch.stack(cols, dim=1)
            if not torch.isfinite(tab).all():
                row, col = (int(i) for i in torch.nonzero(~torch.isfinite(tab))[0])
                raise ConfigError(
                    f"{where(self.name, 'lookup table')}: rate {col} is not finite at {self.variable} = {float(v[row]):.4g} mV"
                )
            self._tables[key] = tab.to(dtype=dtype, device=device).contiguous()
        return self._tables[key]

    def __call__(self, v: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The Q tabulated functions at ``v`` (mV), each shaped like ``v``, by linear interpolation; NaN
        where ``v`` lies outside [``v_min``, ``v_max``] or is NaN.
        """
        tab = self.values(v.dtype, v.device)
        u = (v - self.v_min) * (1.0 / self.dv)
        inside = (u >= 0.0) & (u <= self.rows - 1)
        u = torch.where(inside, u, torch.zeros_like(u)).clamp(max=self.rows - 1.000001)  # NaN V -> row 0
        i0 = u.to(torch.int64)  # floor, u >= 0
        w = torch.where(inside, u - i0, torch.full_like(u, float("nan")))
        lo, hi = tab[i0], tab[i0 + 1]
        out = lo + w.unsqueeze(-1) * (hi - lo)
        return tuple(out.unbind(-1))


def tabulable(params, names) -> bool:
    """True when none of the parameters ``names`` that the tabulated functions use is a per-cell
    tensor (a table holds one function of V, so per-cell kinetics are evaluated exactly)."""
    return not any(torch.is_tensor(getattr(params, k)) for k in names)


class TabulatedVoltageFunctions:
    """Mixin of a :class:`CellModel` with ``v_functions(V, dt)`` (a tuple of functions of V alone)
    and a ``lookup`` flag: :meth:`_v_values` interpolates them from a table per dt, or evaluates
    them exactly when ``lookup`` is off or a parameter they use (``_table_parameters``) is a
    per-cell tensor."""

    _table_parameters: tuple[str, ...] = ()

    def _tabulated(self) -> bool:
        return self.lookup and tabulable(self.p, self._table_parameters)

    def _v_values(self, v, dt):
        key = float(dt)
        return self._lookup(key, lambda x: self.v_functions(x, key), v, self._tabulated())

    def _lookup(self, key, rates, x, tabulated: bool, v_min: float = V_MIN, v_max: float = V_MAX, variable: str = "V"):
        """``rates(x)``, interpolated from the table cached under ``key`` when ``tabulated``."""
        if not tabulated:
            return rates(x)
        if key not in self._tables:
            self._tables[key] = VoltageTable(rates, self.name, v_min, v_max, variable=variable)
        return self._tables[key](x)

    def prepare(self, dt, dtype, device):
        """See :meth:`CellModel.prepare`: builds the table of ``v_functions`` for ``dt`` in ``dtype`` on
        ``device`` (when tables are used).
        """
        if self._tabulated():
            self._v_values(torch.zeros(1, dtype=dtype, device=device), dt)
