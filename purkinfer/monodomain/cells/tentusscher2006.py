"""ten Tusscher & Panfilov (2006), Am. J. Physiol. Heart Circ. Physiol. 291:H1088 — human ventricle.

19 states; epi, endo and M cell types (they differ in G_to, G_Ks and the s-gate). Written from the
paper's equations (the same as the CellML model used by the Niederer benchmark). Twelve gates use
Rush–Larsen, V, the ryanodine-receptor variable R̄ and the concentrations forward Euler with the
instantaneous-buffering factors. Currents in µA/µF, V in mV, concentrations in mM, time in ms.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from ...errors import ConfigError, where
from .base import CellModel, rush_larsen
from .lookup import TabulatedVoltageFunctions

STATE_NAMES = (
    "V",
    "Xr1",
    "Xr2",
    "Xs",
    "m",
    "h",
    "j",
    "d",
    "f",
    "f2",
    "fCass",
    "s",
    "r",
    "Cai",
    "R_prime",
    "Ca_SR",
    "Ca_ss",
    "Nai",
    "Ki",
)

#: Initial state used by the Niederer-benchmark reproductions (cbcbeat / fenicsx-beat, from CellML).
BENCHMARK_INITIAL = {
    "V": -85.23,
    "Xr1": 0.00621,
    "Xr2": 0.4712,
    "Xs": 0.0095,
    "m": 0.00172,
    "h": 0.7444,
    "j": 0.7045,
    "d": 3.373e-5,
    "f": 0.7888,
    "f2": 0.9755,
    "fCass": 0.9953,
    "s": 0.999998,
    "r": 2.42e-8,
    "Cai": 1.26e-4,
    "R_prime": 0.9073,
    "Ca_SR": 3.64,
    "Ca_ss": 3.6e-4,
    "Nai": 8.604,
    "Ki": 136.89,
}


@dataclass(frozen=True)
class TT06Parameters:
    """Constants of ten Tusscher & Panfilov 2006 under the paper's names and units (defaults: the
    epicardial set; :data:`ENDO` and :data:`M` change ``g_to``, ``g_Ks`` and the s-gate);
    ``endo_s_gate`` selects the endocardial s-gate kinetics.
    """

    R: float = 8314.472  # mJ/(K·mol)
    T: float = 310.0  # K
    F: float = 96485.3415  # C/mol
    Cm: float = 0.185  # µF
    V_c: float = 0.016404  # µm³ (×1e-... in the model's consistent units)
    V_sr: float = 0.001094
    V_ss: float = 0.00005468
    K_o: float = 5.4
    Na_o: float = 140.0
    Ca_o: float = 2.0
    g_K1: float = 5.405
    g_Kr: float = 0.153
    g_Ks: float = 0.392
    p_KNa: float = 0.03
    g_Na: float = 14.838
    g_bna: float = 0.00029
    K_mk: float = 1.0
    K_mNa: float = 40.0
    P_NaK: float = 2.724
    g_CaL: float = 3.98e-5
    g_bca: float = 0.000592
    K_NaCa: float = 1000.0
    Km_Nai: float = 87.5
    Km_Ca: float = 1.38
    k_sat: float = 0.1
    alpha_naca: float = 2.5
    gamma_naca: float = 0.35
    g_to: float = 0.294
    K_pCa: float = 0.0005
    g_pCa: float = 0.1238
    g_pK: float = 0.0146
    Vmax_up: float = 0.006375
    K_up: float = 0.00025
    V_rel: float = 0.102
    k1_prime: float = 0.15
    k2_prime: float = 0.045
    k3: float = 0.06
    k4: float = 0.005
    EC: float = 1.5
    max_sr: float = 2.5
    min_sr: float = 1.0
    V_leak: float = 0.00036
    V_xfer: float = 0.0038
    Buf_c: float = 0.2
    K_buf_c: float = 0.001
    Buf_sr: float = 10.0
    K_buf_sr: float = 0.3
    Buf_ss: float = 0.4
    K_buf_ss: float = 0.00025
    endo_s_gate: bool = False


EPI = TT06Parameters()
ENDO = replace(EPI, g_to=0.073, endo_s_gate=True)
M = replace(EPI, g_Ks=0.098)
PARAMETER_SETS = {"epi": EPI, "endo": ENDO, "m": M}


class TenTusscher2006(TabulatedVoltageFunctions, CellModel):
    """ten Tusscher–Panfilov 2006, 19 states; ``celltype`` ``"epi"`` (default), ``"endo"`` or ``"m"``.

    ``initial`` overrides entries of :data:`BENCHMARK_INITIAL` by name; ``lookup`` interpolates the
    functions of V alone from tables (:class:`~purkinfer.monodomain.cells.lookup.VoltageTable`)
    instead of evaluating them every step; keyword ``overrides`` replace fields of
    :class:`TT06Parameters` (e.g. ``g_Ks=0.2``).
    """

    name = "tentusscher2006"
    state_names = STATE_NAMES
    v_index = 0
    _table_parameters = ("R", "T", "F", "gamma_naca")

    def __init__(self, celltype: str = "epi", initial: dict | None = None, lookup: bool = True, **overrides):
        key = str(celltype).lower()
        if key not in PARAMETER_SETS:
            raise ConfigError(
                f"{where('tentusscher2006', 'celltype')}: expected one of {sorted(PARAMETER_SETS)}, got {celltype!r}"
            )
        self.celltype = key
        self.p = replace(PARAMETER_SETS[key], **overrides)
        self.name = f"tentusscher2006_{key}"
        init = dict(BENCHMARK_INITIAL)
        if initial:
            unknown = set(initial) - set(init)
            if unknown:
                raise ConfigError(f"{where(self.name, 'initial')}: unknown states {sorted(unknown)}")
            init.update(initial)
        self.initial = init
        self.lookup = bool(lookup)
        self._tables: dict = {}

    def initial_state(self, n_cells, dtype=None, device=None):
        """See :meth:`CellModel.initial_state`: every cell at :attr:`initial` (the benchmark state by default)."""
        vals = torch.tensor([self.initial[k] for k in STATE_NAMES], dtype=dtype or self.default_dtype, device=device)
        return vals[:, None].repeat(1, n_cells)

    def v_functions(self, V, dt):
        """The 27 functions of V alone: steady state and Rush–Larsen factor exp(−dt/τ) of Xr1, Xr2,
        Xs, m, h (then j's factor: j shares h's steady state), d, f, f2, s, r; then the V factors of
        I_pK, I_NaK, I_NaCa (2) and I_CaL (2)."""
        p = self.p
        frt = p.F / (p.R * p.T)

        def sig(x):
            return 1.0 / (1.0 + torch.exp(x))

        def rl(tau):
            return torch.exp(-dt / tau)

        low = V < -40.0
        zero = torch.zeros_like(V)
        tau_xr1 = 450.0 * sig((-45.0 - V) / 10.0) * 6.0 * sig((V + 30.0) / 11.5)
        tau_xr2 = 3.0 * sig((-60.0 - V) / 20.0) * 1.12 * sig((V - 60.0) / 20.0)
        tau_xs = 1400.0 / torch.sqrt(1.0 + torch.exp((5.0 - V) / 6.0)) * sig((V - 35.0) / 15.0) + 80.0
        tau_m = sig((-60.0 - V) / 5.0) * (0.1 * sig((V + 35.0) / 5.0) + 0.1 * sig((V - 50.0) / 200.0))
        a_h = torch.where(low, 0.057 * torch.exp(-(V + 80.0) / 6.8), zero)
        b_h = torch.where(
            low,
            2.7 * torch.exp(0.079 * V) + 3.1e5 * torch.exp(0.3485 * V),
            0.77 / (0.13 * (1.0 + torch.exp((V + 10.66) / -11.1))),
        )
        a_j = torch.where(
            low,
            (-2.5428e4 * torch.exp(0.2444 * V) - 6.948e-6 * torch.exp(-0.04391 * V)) * (V + 37.78) * sig(0.311 * (V + 79.23)),
            zero,
        )
        b_j = torch.where(
            low,
            0.02424 * torch.exp(-0.01052 * V) * sig(-0.1378 * (V + 40.14)),
            0.6 * torch.exp(0.057 * V) * sig(-0.1 * (V + 32.0)),
        )
        tau_d = (1.4 * sig((-35.0 - V) / 13.0) + 0.25) * 1.4 * sig((V + 5.0) / 5.0) + sig((50.0 - V) / 20.0)
        tau_f = (
            1102.5 * torch.exp(-((V + 27.0) ** 2) / 225.0)
            + 200.0 * sig((13.0 - V) / 10.0)
            + 180.0 * sig((V + 30.0) / 10.0)
            + 20.0
        )
        tau_f2 = 562.0 * torch.exp(-((V + 27.0) ** 2) / 240.0) + 31.0 * sig((25.0 - V) / 10.0) + 80.0 * sig((V + 30.0) / 10.0)
        if p.endo_s_gate:
            s_inf = sig((V + 28.0) / 5.0)
            tau_s = 1000.0 * torch.exp(-((V + 67.0) ** 2) / 1000.0) + 8.0
        else:
            s_inf = sig((V + 20.0) / 5.0)
            tau_s = 85.0 * torch.exp(-((V + 45.0) ** 2) / 320.0) + 5.0 * sig((V - 20.0) / 5.0) + 3.0
        tau_r = 9.5 * torch.exp(-((V + 40.0) ** 2) / 1800.0) + 0.8
        # The GHK factor vv/(e2-1) is 0/0 at V = 15 mV; use its limit there.
        vv = V - 15.0
        vv = torch.where(torch.abs(vv) < 1e-4, torch.full_like(vv, 1e-4), vv)
        e2 = torch.exp(2.0 * vv * frt)
        return (
            sig((-26.0 - V) / 7.0),
            rl(tau_xr1),
            sig((V + 88.0) / 24.0),
            rl(tau_xr2),
            sig((-5.0 - V) / 14.0),
            rl(tau_xs),
            sig((-56.86 - V) / 9.03) ** 2,
            rl(tau_m),
            sig((V + 71.55) / 7.43) ** 2,
            torch.exp(-dt * (a_h + b_h)),
            torch.exp(-dt * (a_j + b_j)),
            sig((-8.0 - V) / 7.5),
            rl(tau_d),
            sig((V + 20.0) / 7.0),
            rl(tau_f),
            0.67 * sig((V + 35.0) / 7.0) + 0.33,
            rl(tau_f2),
            s_inf,
            rl(tau_s),
            sig((20.0 - V) / 6.0),
            rl(tau_r),
            sig((25.0 - V) / 5.98),
            1.0 / (1.0 + 0.1245 * torch.exp(-0.1 * V * frt) + 0.0353 * torch.exp(-V * frt)),
            torch.exp(p.gamma_naca * V * frt),
            torch.exp((p.gamma_naca - 1.0) * V * frt),
            frt * vv * e2 / (e2 - 1.0),
            frt * vv / (e2 - 1.0),
        )

    def currents(self, state, fv=None):
        """Dict of the ionic currents (µA/µF) at ``state``; ``fv``: :meth:`v_functions` at its V
        (computed exactly when not given)."""
        p = self.p
        (V, Xr1, Xr2, Xs, m, h, j, d, f, f2, fCass, s, r, Cai, _Rp, _CaSR, Cass, Nai, Ki) = state
        fv = self.v_functions(V, 1.0) if fv is None else fv
        pk, nak, eg, eg1, ghk_a, ghk_b = fv[-6:]
        rtf = p.R * p.T / p.F
        E_K = rtf * torch.log(p.K_o / Ki)
        E_Na = rtf * torch.log(p.Na_o / Nai)
        E_Ks = rtf * torch.log((p.K_o + p.p_KNa * p.Na_o) / (Ki + p.p_KNa * Nai))
        E_Ca = 0.5 * rtf * torch.log(p.Ca_o / Cai)
        sq_ko = (p.K_o / 5.4) ** 0.5
        a_k1 = 0.1 / (1.0 + torch.exp(0.06 * (V - E_K - 200.0)))
        b_k1 = (3.0 * torch.exp(0.0002 * (V - E_K + 100.0)) + torch.exp(0.1 * (V - E_K - 10.0))) / (
            1.0 + torch.exp(-0.5 * (V - E_K))
        )
        i_k1 = p.g_K1 * sq_ko * a_k1 / (a_k1 + b_k1) * (V - E_K)
        i_to = p.g_to * r * s * (V - E_K)
        i_kr = p.g_Kr * sq_ko * Xr1 * Xr2 * (V - E_K)
        i_ks = p.g_Ks * Xs * Xs * (V - E_Ks)
        i_na = p.g_Na * m * m * m * h * j * (V - E_Na)
        i_bna = p.g_bna * (V - E_Na)
        i_cal = p.g_CaL * d * f * f2 * fCass * p.F * (Cass * ghk_a - 4.0 * p.Ca_o * ghk_b)
        i_bca = p.g_bca * (V - E_Ca)
        i_pk = p.g_pK * (V - E_K) * pk
        i_pca = p.g_pCa * Cai / (Cai + p.K_pCa)
        i_nak = p.P_NaK * p.K_o / (p.K_o + p.K_mk) * Nai / (Nai + p.K_mNa) * nak
        i_naca = (
            p.K_NaCa
            * (eg * Nai**3 * p.Ca_o - eg1 * p.Na_o**3 * Cai * p.alpha_naca)
            / ((p.Km_Nai**3 + p.Na_o**3) * (p.Km_Ca + p.Ca_o) * (1.0 + p.k_sat * eg1))
        )
        return {
            "i_k1": i_k1,
            "i_to": i_to,
            "i_kr": i_kr,
            "i_ks": i_ks,
            "i_na": i_na,
            "i_bna": i_bna,
            "i_cal": i_cal,
            "i_bca": i_bca,
            "i_pk": i_pk,
            "i_pca": i_pca,
            "i_nak": i_nak,
            "i_naca": i_naca,
        }

    def step(self, state, i_stim, dt):
        """See :meth:`CellModel.step`: Rush–Larsen for the twelve gates, forward Euler for V, R̄ and the
        concentrations (with the instantaneous-buffering factors).
        """
        p = self.p
        (V, Xr1, Xr2, Xs, m, h, j, d, f, f2, fCass, s, r, Cai, Rp, CaSR, Cass, Nai, Ki) = state
        fv = self._v_values(V, dt)
        c = self.currents(state, fv)
        i_ion = (
            c["i_k1"]
            + c["i_to"]
            + c["i_kr"]
            + c["i_ks"]
            + c["i_cal"]
            + c["i_nak"]
            + c["i_na"]
            + c["i_bna"]
            + c["i_naca"]
            + c["i_bca"]
            + c["i_pk"]
            + c["i_pca"]
        )
        # ----- gates (Rush–Larsen: x_inf + (x − x_inf)·exp(−dt/τ))
        (xr1_i, xr1_e, xr2_i, xr2_e, xs_i, xs_e, m_i, m_e, h_i, h_e, j_e, d_i, d_e, f_i, f_e, f2_i, f2_e, s_i, s_e, r_i, r_e) = (
            fv[:21]
        )
        gates = [
            x_inf + (x - x_inf) * e
            for x, x_inf, e in (
                (Xr1, xr1_i, xr1_e),
                (Xr2, xr2_i, xr2_e),
                (Xs, xs_i, xs_e),
                (m, m_i, m_e),
                (h, h_i, h_e),
                (j, h_i, j_e),
                (d, d_i, d_e),
                (f, f_i, f_e),
                (f2, f2_i, f2_e),
            )
        ]
        cr = (Cass / 0.05) ** 2
        gates.append(rush_larsen(fCass, 0.6 / (1.0 + cr) + 0.4, 80.0 / (1.0 + cr) + 2.0, dt))
        gates += [s_i + (s - s_i) * s_e, r_i + (r - r_i) * r_e]
        # ----- calcium handling (forward Euler)
        k_casr = p.max_sr - (p.max_sr - p.min_sr) / (1.0 + (p.EC / CaSR) ** 2)
        k1 = p.k1_prime / k_casr
        k2 = p.k2_prime * k_casr
        o = k1 * Cass * Cass * Rp / (p.k3 + k1 * Cass * Cass)
        i_rel = p.V_rel * o * (CaSR - Cass)
        i_up = p.Vmax_up / (1.0 + p.K_up * p.K_up / (Cai * Cai))
        i_leak = p.V_leak * (CaSR - Cai)
        i_xfer = p.V_xfer * (Cass - Cai)
        buf_c = 1.0 / (1.0 + p.Buf_c * p.K_buf_c / (Cai + p.K_buf_c) ** 2)
        buf_sr = 1.0 / (1.0 + p.Buf_sr * p.K_buf_sr / (CaSR + p.K_buf_sr) ** 2)
        buf_ss = 1.0 / (1.0 + p.Buf_ss * p.K_buf_ss / (Cass + p.K_buf_ss) ** 2)
        cm_f = p.Cm / p.F
        d_cai = buf_c * (
            (i_leak - i_up) * p.V_sr / p.V_c + i_xfer - (c["i_bca"] + c["i_pca"] - 2.0 * c["i_naca"]) * cm_f / (2.0 * p.V_c)
        )
        d_casr = buf_sr * (i_up - i_rel - i_leak)
        d_cass = buf_ss * (-c["i_cal"] * cm_f / (2.0 * p.V_ss) + i_rel * p.V_sr / p.V_ss - i_xfer * p.V_c / p.V_ss)
        d_rp = -k2 * Cass * Rp + p.k4 * (1.0 - Rp)
        d_nai = -(c["i_na"] + c["i_bna"] + 3.0 * c["i_nak"] + 3.0 * c["i_naca"]) * cm_f / p.V_c
        # The stimulus is carried by K⁺ (charge-conserving convention); i_stim depolarises, so it
        # enters as an inward (negative) current.
        d_ki = -(c["i_k1"] + c["i_to"] + c["i_kr"] + c["i_ks"] - 2.0 * c["i_nak"] + c["i_pk"] - i_stim) * cm_f / p.V_c
        return torch.stack(
            [
                V + dt * (-i_ion + i_stim),
                *gates,
                Cai + dt * d_cai,
                Rp + dt * d_rp,
                CaSR + dt * d_casr,
                Cass + dt * d_cass,
                Nai + dt * d_nai,
                Ki + dt * d_ki,
            ]
        )
