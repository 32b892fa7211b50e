"""Bueno-Orovio, Cherry & Fenton (2008), J. Theor. Biol. 253:544 — the human minimal model.

Four variables (u, v, w, s); V = 85.7·u − 84 mV. Parameter sets EPI, ENDO and M from the paper's
Table 1. The gates v, w, s have ODEs linear in themselves at frozen u, so Rush–Larsen is exact for
them; u is advanced by forward Euler. The state carries V in mV (row 0).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from ...errors import ConfigError, where
from .base import CellModel, _sel


@dataclass(frozen=True)
class BOParameters:
    """Parameters of the Bueno-Orovio model under the paper's names (defaults: the EPI set): time
    constants ``tau_*`` in ms, thresholds and levels of u dimensionless (``tau_winf`` is a u scale:
    w_inf = 1 − u/tau_winf below ``theta_o``), slopes ``k_*`` per unit u.
    """

    u_o: float = 0.0
    u_u: float = 1.55
    theta_v: float = 0.3
    theta_w: float = 0.13
    theta_vm: float = 0.006
    theta_o: float = 0.006
    tau_v1m: float = 60.0
    tau_v2m: float = 1150.0
    tau_vp: float = 1.4506
    tau_w1m: float = 60.0
    tau_w2m: float = 15.0
    k_wm: float = 65.0
    u_wm: float = 0.03
    tau_wp: float = 200.0
    tau_fi: float = 0.11
    tau_o1: float = 400.0
    tau_o2: float = 6.0
    tau_so1: float = 30.0181
    tau_so2: float = 0.9957
    k_so: float = 2.0458
    u_so: float = 0.65
    tau_s1: float = 2.7342
    tau_s2: float = 16.0
    k_s: float = 2.0994
    u_s: float = 0.9087
    tau_si: float = 1.8875
    tau_winf: float = 0.07
    w_infstar: float = 0.94


EPI = BOParameters()
ENDO = replace(
    EPI,
    u_u=1.56,
    theta_vm=0.2,
    tau_v1m=75.0,
    tau_v2m=10.0,
    tau_w1m=6.0,
    tau_w2m=140.0,
    k_wm=200.0,
    u_wm=0.016,
    tau_wp=280.0,
    tau_fi=0.1,
    tau_o1=470.0,
    tau_so1=40.0,
    tau_so2=1.2,
    k_so=2.0,
    tau_s2=2.0,
    tau_si=2.9013,
    tau_winf=0.0273,
    w_infstar=0.78,
)
M = replace(
    EPI,
    u_u=1.61,
    theta_vm=0.1,
    theta_o=0.005,
    tau_v1m=80.0,
    tau_v2m=1.4506,
    tau_w1m=70.0,
    tau_w2m=8.0,
    k_wm=200.0,
    u_wm=0.016,
    tau_wp=280.0,
    tau_fi=0.078,
    tau_o1=410.0,
    tau_o2=7.0,
    tau_so1=91.0,
    tau_so2=0.8,
    k_so=2.1,
    u_so=0.6,
    tau_s2=4.0,
    tau_si=3.3849,
    tau_winf=0.01,
    w_infstar=0.5,
)
PARAMETER_SETS = {"epi": EPI, "endo": ENDO, "m": M}

V_SCALE = 85.7
V_OFFSET = -84.0


class BuenoOrovio(CellModel):
    """Bueno-Orovio–Cherry–Fenton minimal model (see the module docstring); state rows V (mV), v, w, s.

    Args:
        celltype: ``"epi"`` (default), ``"endo"`` or ``"m"``, the paper's Table 1 parameter set; the
            model is named ``bueno_orovio_<celltype>``.
        **overrides: fields of :class:`BOParameters` replacing the set's values.
    """

    name = "bueno_orovio"
    state_names = ("V", "v", "w", "s")
    v_index = 0

    def __init__(self, celltype: str = "epi", **overrides):
        key = str(celltype).lower()
        if key not in PARAMETER_SETS:
            raise ConfigError(f"{where('bueno_orovio', 'celltype')}: expected one of {sorted(PARAMETER_SETS)}, got {celltype!r}")
        self.celltype = key
        self.p = replace(PARAMETER_SETS[key], **overrides)
        self.name = f"bueno_orovio_{key}"

    def initial_state(self, n_cells, dtype=None, device=None):
        """See :meth:`CellModel.initial_state`: rest at V = −84 mV (u = 0), v = w = 1, s = 0."""
        s = torch.empty(4, n_cells, dtype=dtype or self.default_dtype, device=device)
        s[0] = V_OFFSET
        s[1] = 1.0
        s[2] = 1.0
        s[3] = 0.0
        return s

    def step(self, state, i_stim, dt):
        """See :meth:`CellModel.step`: Rush–Larsen for v, w, s and forward Euler for V = 85.7·u − 84 mV."""
        p = self.p
        u = (state[0] - V_OFFSET) / V_SCALE
        v, w, s = state[1], state[2], state[3]
        h_v = u >= p.theta_v
        h_w = u >= p.theta_w
        h_o = u >= p.theta_o
        h_vm = u >= p.theta_vm
        tau_vm = _sel(h_vm, p.tau_v2m, p.tau_v1m, u)
        tau_wm = p.tau_w1m + (p.tau_w2m - p.tau_w1m) * 0.5 * (1 + torch.tanh(p.k_wm * (u - p.u_wm)))
        tau_so = p.tau_so1 + (p.tau_so2 - p.tau_so1) * 0.5 * (1 + torch.tanh(p.k_so * (u - p.u_so)))
        tau_s = _sel(h_w, p.tau_s2, p.tau_s1, u)
        tau_o = _sel(h_o, p.tau_o2, p.tau_o1, u)
        w_inf = torch.where(h_o, p.w_infstar, 1 - u / p.tau_winf)
        j_fi = torch.where(h_v, -v * (u - p.theta_v) * (p.u_u - u) / p.tau_fi, 0.0)
        j_so = torch.where(h_w, 1.0 / tau_so, (u - p.u_o) / tau_o)
        j_si = torch.where(h_w, -w * s / p.tau_si, 0.0)
        v_inf = torch.where(h_v, 0.0, _sel(u < p.theta_vm, 1.0, 0.0, u))
        w_tgt = torch.where(h_w, 0.0, w_inf)
        s_inf = 0.5 * (1 + torch.tanh(p.k_s * (u - p.u_s)))
        return torch.stack(
            [
                state[0] + dt * (-V_SCALE * (j_fi + j_so + j_si) + i_stim),
                v_inf + (v - v_inf) * torch.exp(-dt / torch.where(h_v, p.tau_vp, tau_vm)),
                w_tgt + (w - w_tgt) * torch.exp(-dt / torch.where(h_w, p.tau_wp, tau_wm)),
                s_inf + (s - s_inf) * torch.exp(-dt / tau_s),
            ]
        )
