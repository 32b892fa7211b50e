"""Mitchell & Schaeffer (2003), Bull. Math. Biol. 65:767 — two-variable model.

dv/dt = h v²(1−v)/τ_in − v/τ_out + J,   dh/dt = (1−h)/τ_open if v < v_gate else −h/τ_close,
with v dimensionless. We carry V = V_rest + (V_peak − V_rest)·v in mV (defaults −80 / +20 mV,
the usual openCARP scaling) so the tissue solver diffuses millivolts; J = i_stim/(V_peak − V_rest).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .base import CellModel, _sel


@dataclass(frozen=True)
class MSParameters:
    """Parameters of the Mitchell–Schaeffer model: time constants ``tau_*`` in ms, the gate threshold
    ``v_gate`` on the dimensionless v, and the mV scaling ``v_rest`` / ``v_peak`` of V.
    """

    tau_in: float = 0.3
    tau_out: float = 6.0
    tau_open: float = 120.0
    tau_close: float = 150.0
    v_gate: float = 0.13
    v_rest: float = -80.0
    v_peak: float = 20.0


class MitchellSchaeffer(CellModel):
    """Mitchell–Schaeffer two-variable model (see the module docstring); state rows V (mV), h.

    Args:
        params: base parameters (default :class:`MSParameters`).
        **overrides: fields of :class:`MSParameters` replacing those of ``params``.
    """

    name = "mitchell_schaeffer"
    state_names = ("V", "h")
    v_index = 0

    def __init__(self, params: MSParameters | None = None, **overrides):
        base = params or MSParameters()
        self.p = MSParameters(**{**base.__dict__, **overrides})

    def initial_state(self, n_cells, dtype=None, device=None):
        """See :meth:`CellModel.initial_state`: rest at V = ``v_rest`` mV with the gate open (h = 1)."""
        s = torch.empty(2, n_cells, dtype=dtype or self.default_dtype, device=device)
        s[0] = self.p.v_rest
        s[1] = 1.0
        return s

    def step(self, state, i_stim, dt):
        """See :meth:`CellModel.step`: forward Euler for V, Rush–Larsen for h."""
        p = self.p
        amp = p.v_peak - p.v_rest
        v = (state[0] - p.v_rest) / amp
        h = state[1]
        dv = h * v * v * (1.0 - v) / p.tau_in - v / p.tau_out
        below = v < p.v_gate
        h_inf = _sel(below, 1.0, 0.0, h)
        tau = _sel(below, p.tau_open, p.tau_close, h)
        return torch.stack([state[0] + dt * (amp * dv + i_stim), h_inf + (h - h_inf) * torch.exp(-dt / tau)])
