"""Trovato et al. (2020), J. Mol. Cell. Cardiol. 142:24–38 — human Purkinje cell.

46 states: ORd-derived currents with Purkinje-specific If (funny current), ICaT, Isus, a
three-compartment Na/K/Ca layout (subspace ss, sub-sarcolemmal sl, bulk myoplasm) and two SR
release units (junctional and corbular SR) plus an IP3-receptor flux. Written from the model's
published equations and constants (the authors' CellML as re-organised in the myokit model
collection, ``trovato-2020``); the initial state is the authors' 1 Hz steady state.

Integration: the 29 voltage gates, the two RyR release fluxes and the IP3-receptor gate u (all
linear relaxations at frozen V and Ca) use Rush–Larsen; V, CaMK and the 12 concentrations (with
the model's rapid-equilibrium buffer factors) forward Euler.

Units: V mV, t ms, currents µA/µF, concentrations mM. ``i_stim`` is positive depolarising and,
as in the original model, is carried by K⁺ of the sub-sarcolemmal space. The authors pace with
40 µA/µF (written −40 in their sign) for 1 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from ...errors import ConfigError, where
from .base import CellModel
from .tor_ord import ghk_safe, inaca_ord, inak_ord

STATE_NAMES = (
    "V",
    "CaMKt",
    "nai",
    "nasl",
    "nass",
    "ki",
    "kss",
    "ksl",
    "cai",
    "cass",
    "casl",
    "cansr",
    "cajsr",
    "cacsr",
    "m",
    "hf",
    "hs",
    "j",
    "hsp",
    "jp",
    "mL",
    "hL",
    "hLp",
    "a",
    "i1",
    "i2",
    "d",
    "ff",
    "fs",
    "fcaf",
    "fcas",
    "jca",
    "ffp",
    "fcafp",
    "nca",
    "b",
    "g",
    "xrf",
    "xrs",
    "xs1",
    "xs2",
    "y",
    "xk1",
    "Jrel1",
    "Jrel2",
    "u",
)

#: The authors' steady state at 1 Hz (initial values of their CellML model), ``STATE_NAMES`` order.
PUBLISHED_STATE = (
    -86.6814002878592,
    5.05983330678751e-3,
    8.23183964616932,
    8.23153516580562,
    8.23154325237268,
    143.767359809132,
    143.767768218104,
    143.767769906216,
    4.36004404734282e-5,
    1.01777993438818e-4,
    1.02004317781147e-4,
    1.26350902016858,
    1.24811940209535,
    1.26516959198518,
    6.32661703915808e-3,
    0.788611739889677,
    0.788545979951331,
    0.790474358603666,
    0.579693514309867,
    0.790947058236417,
    2.41925773627233e-4,
    0.463574582508218,
    0.240216198686475,
    2.72851144435704e-4,
    0.649604795721571,
    0.989965695822495,
    6.97735089296892e-9,
    0.999999968230738,
    0.926692153319136,
    0.99999996819573,
    0.999999905741936,
    0.999978907334662,
    0.999999968365903,
    0.999999968278239,
    5.47252500964926e-3,
    3.04250912559619e-4,
    0.994214357917907,
    3.31691184084272e-4,
    0.568716473334161,
    0.191165248085394,
    2.22677365291219e-4,
    0.233119011214908,
    0.997084813729909,
    1.08240945806962e-4,
    1.25045800437317e-69,
    0.466236137183558,
)

#: Default initial state: our implementation paced at 1 Hz (40 µA/µF × 1 ms, dt 0.01 ms) from
#: ``PUBLISHED_STATE`` for 38 beats (APD90 then changed < 0.01 ms per beat), taken at the start of
#: a beat.
STEADY_STATE = (  # 38 beats
    -86.6822857327,
    0.00501480899716,
    8.23346254937,
    8.23315733884,
    8.23316541394,
    143.765922362,
    143.766331164,
    143.766332853,
    4.35587626049e-05,
    0.000101675454107,
    0.000101891527318,
    1.26204288905,
    1.24674013534,
    1.26370624603,
    0.00632587760443,
    0.788634082313,
    0.788568772449,
    0.790495431904,
    0.579725079705,
    0.790969028828,
    0.000241884888953,
    0.463610246026,
    0.240278158269,
    0.000272832517518,
    0.649619207928,
    0.989966325094,
    6.97588578936e-09,
    0.999999968238,
    0.926761962727,
    0.999999968203,
    0.99999990563,
    0.999978900339,
    0.999999968373,
    0.999999968285,
    0.00545021899074,
    0.000304212260083,
    0.994215274933,
    0.000331248157251,
    0.569584336361,
    0.191052122126,
    0.000222657489342,
    0.233272270256,
    0.997084622314,
    0.000113875192534,
    1.32407609325e-69,
    0.465947491949,
)

STIMULUS_AMPLITUDE = 40.0
_INDEX = {k: i for i, k in enumerate(STATE_NAMES)}
STIMULUS_DURATION = 1.0


@dataclass(frozen=True)
class Trovato2020Parameters:
    """Constants of the Trovato 2020 Purkinje model; ``scale_*`` are user multipliers."""

    R: float = 8314.0
    T: float = 310.0
    F: float = 96485.0
    nao: float = 140.0
    cao: float = 1.8
    ko: float = 5.4
    L: float = 0.0164  # cm
    rad: float = 0.00175  # cm
    g_Na: float = 39.4572
    g_NaL: float = 0.0189
    g_to: float = 0.192
    g_sus: float = 0.0301
    p_Ca: float = 7.7677e-5
    g_CaT: float = 0.0754
    g_Kr: float = 0.0342
    g_Ks: float = 0.0029
    g_fK: float = 0.0232
    g_fNa: float = 0.0116
    g_K1: float = 0.0455
    g_NaCa: float = 9.5709e-4
    p_NaK: float = 32.4872
    p_Nab: float = 9.375e-10
    p_Cab: float = 2.5e-8
    g_pCa: float = 5e-4
    scale_INa: float = 1.0
    scale_INaL: float = 1.0
    scale_Ito: float = 1.0
    scale_Isus: float = 1.0
    scale_ICaL: float = 1.0
    scale_ICaT: float = 1.0
    scale_IKr: float = 1.0
    scale_IKs: float = 1.0
    scale_If: float = 1.0
    scale_IK1: float = 1.0
    scale_INaCa: float = 1.0
    scale_INaK: float = 1.0


class Trovato2020(CellModel):
    """Trovato 2020 human Purkinje cell, 46 states (no cell types).

    ``initial`` overrides steady-state entries by name; keyword ``overrides`` replace fields of
    :class:`Trovato2020Parameters` (e.g. ``scale_IKr=0.5``)."""

    name = "trovato2020"
    state_names = STATE_NAMES
    v_index = 0

    def __init__(self, initial: dict | None = None, **overrides):
        bad = set(overrides) - set(Trovato2020Parameters.__dataclass_fields__)
        if bad:
            raise ConfigError(f"{where(self.name, 'parameters')}: unknown {sorted(bad)}")
        self.p = p = replace(Trovato2020Parameters(), **overrides)
        init = dict(zip(STATE_NAMES, STEADY_STATE))
        if initial:
            unknown = set(initial) - set(init)
            if unknown:
                raise ConfigError(f"{where(self.name, 'initial')}: unknown states {sorted(unknown)}")
            init.update(initial)
        self.initial = init
        self.rtf = p.R * p.T / p.F
        pi = 3.14159265
        vcell = 1000.0 * pi * p.rad * p.rad * p.L
        self.acap = 2.0 * (2.0 * pi * p.rad * p.rad + 2.0 * pi * p.rad * p.L)
        self.vcsr, self.vjsr, self.vmyo = 0.008 * vcell, 0.002 * vcell, 0.6 * vcell
        self.vnsr, self.vsl, self.vss = 0.04 * vcell, 0.15 * vcell, 0.02 * vcell

    def initial_state(self, n_cells, dtype=None, device=None):
        """See :meth:`CellModel.initial_state`: every cell at :attr:`initial` (the authors' 1 Hz steady
        state by default).
        """
        vals = torch.tensor([self.initial[k] for k in STATE_NAMES], dtype=dtype or self.default_dtype, device=device)
        return vals[:, None].repeat(1, n_cells)

    def _rates(self, state, i_stim):
        p = self.p
        (
            v,
            camkt,
            nai,
            nasl,
            nass,
            ki,
            kss,
            ksl,
            cai,
            cass,
            casl,
            cansr,
            cajsr,
            cacsr,
            m,
            hf,
            hs,
            j,
            hsp,
            jp,
            mL,
            hL,
            hLp,
            a,
            i1,
            i2,
            d,
            ff,
            fs,
            fcaf,
            fcas,
            jca,
            ffp,
            fcafp,
            nca,
            b,
            gg,
            xrf,
            xrs,
            xs1,
            xs2,
            y,
            xk1,
            jrel1,
            jrel2,
            u,
        ) = state
        rtf = self.rtf
        frt = 1.0 / rtf
        g = {}
        # CaMK
        camkb = 0.05 * (1.0 - camkt) / (1.0 + 0.0015 / cass)
        camka = camkb + camkt
        d_camkt = 0.05 * camkb * camka - 0.00068 * camkt
        fp = 1.0 / (1.0 + 0.15 / camka)
        # reversal potentials (sub-sarcolemmal concentrations)
        ena = rtf * torch.log(p.nao / nasl)
        ek = rtf * torch.log(p.ko / ksl)
        eca = 0.5 * rtf * torch.log(p.cao / casl)
        eks = rtf * torch.log((p.ko + 0.01833 * p.nao) / (ksl + 0.01833 * nasl))
        # INa
        mss = 1.0 / (1.0 + torch.exp(-(v + 48.4264) / 7.5653))
        tm = 1.0 / (6.765 * torch.exp((v + 11.64) / 34.77) + 8.552 * torch.exp(-(v + 77.42) / 5.955))
        hss = 1.0 / (1.0 + torch.exp((v + 78.5) / 6.22))
        thf = 1.0 / (3.686e-6 * torch.exp(-(v + 3.8875) / 7.8579) + 16.0 * torch.exp((v - 0.4963) / 9.1843))
        ths = 1.0 / (0.009794 * torch.exp(-(v + 17.95) / 28.05) + 0.3343 * torch.exp((v + 5.73) / 56.66))
        tj = 4.859 + 1.0 / (0.8628 * torch.exp(-(v + 116.7258) / 7.6005) + 1.1096 * torch.exp((v + 6.2719) / 9.0358))
        hssp = 1.0 / (1.0 + torch.exp((v + 84.7) / 6.22))
        g.update(m=(mss, tm), hf=(hss, thf), hs=(hss, ths), hsp=(hssp, 3.0 * ths), j=(hss, tj), jp=(hss, 1.46 * tj))
        h = 0.99 * hf + 0.01 * hs
        hp = 0.99 * hf + 0.01 * hsp
        i_na = p.g_Na * p.scale_INa * (v - ena) * m**3 * ((1.0 - fp) * h * j + fp * hp * jp)
        # INaL
        g.update(
            mL=(1.0 / (1.0 + torch.exp(-(v + 42.85) / 5.264)), tm),
            hL=(1.0 / (1.0 + torch.exp((v + 87.61) / 7.488)), 200.0),
            hLp=(1.0 / (1.0 + torch.exp((v + 93.81) / 7.488)), 600.0),
        )
        i_nal = p.g_NaL * p.scale_INaL * (v - ena) * mL * ((1.0 - fp) * hL + fp * hLp)
        # ICaL (all into the subspace)
        td = 0.6 + 1.0 / (torch.exp(-0.05 * (v + 6.0)) + torch.exp(0.09 * (v + 14.0)))
        dss = 1.0 / (1.0 + torch.exp(-(v + 7.24) / 4.23))
        fss = 1.0 / (1.0 + torch.exp((v + 22.88) / 3.696))
        vq = v + 15.19
        tfcaf = 0.72 * (7.0 + 1.0 / (0.04 * torch.exp(-(vq - 4.0) / 7.0) + 0.04 * torch.exp((vq - 4.0) / 7.0)))
        tfcas = 0.49 * (100.0 + 1.0 / (0.00012 * torch.exp(-vq / 3.0) + 0.00012 * torch.exp(vq / 7.0)))
        tff = 7.0 + 1.0 / (0.0045 * torch.exp(-(vq + 20.0) / 10.0) + 0.0045 * torch.exp((vq + 20.0) / 10.0))
        tfs = 1000.0 + 1.0 / (3.5e-5 * torch.exp(-(vq + 5.0) / 4.0) + 3.5e-5 * torch.exp((vq + 5.0) / 6.0))
        g.update(
            d=(dss, td),
            fcaf=(fss, tfcaf),
            fcafp=(fss, 2.5 * tfcaf),
            fcas=(fss, tfcas),
            ff=(fss, tff),
            ffp=(fss, 2.5 * tff),
            fs=(fss, tfs),
            jca=(fss, 75.0),
        )
        k2n = 1000.0
        km2n = jca
        anca = 1.0 / (k2n / km2n + (1.0 + 0.002 / cass) ** 4)
        g["nca"] = (anca * k2n / km2n, 1.0 / km2n)
        afcaf = 0.3 + 0.6 / (1.0 + torch.exp((v - 10.0) / 10.0))
        fca = afcaf * fcaf + (1.0 - afcaf) * fcas
        fcap = afcaf * fcafp + (1.0 - afcaf) * fcas
        f = 0.6 * ff + 0.4 * fs
        fpp = 0.6 * ffp + 0.4 * fs
        vs = ghk_safe(v)
        vfrt = vs * frt
        vffrt = vs * p.F * frt
        e1 = torch.exp(vfrt)
        e2 = e1 * e1
        phi_ca = 4.0 * vffrt * (cass * e2 - 0.341 * p.cao) / (e2 - 1.0)
        phi_na = vffrt * (0.75 * nass * e1 - 0.75 * p.nao) / (e1 - 1.0)
        phi_k = vffrt * (0.75 * kss * e1 - 0.75 * p.ko) / (e1 - 1.0)
        w = (
            d
            * ((1.0 - fp) * (f * (1.0 - nca) + jca * fca * nca) + 1.1 * fp * (fpp * (1.0 - nca) + jca * fcap * nca))
            * p.p_Ca
            * p.scale_ICaL
        )
        i_cal, i_cana, i_cak = w * phi_ca, 0.00125 * w * phi_na, 3.574e-4 * w * phi_k
        # ICaT
        g.update(
            b=(
                1.0 / (1.0 + torch.exp(-(v + 30.0) / 7.0)),
                1.0 / (1.068 * torch.exp((v + 16.3) / 30.0) + 1.068 * torch.exp(-(v + 16.3) / 30.0)),
            ),
            g=(
                1.0 / (1.0 + torch.exp((v + 61.0) / 5.0)),
                1.0 / (0.015 * torch.exp((v + 71.7) / 15.4) + 0.015 * torch.exp(-(v + 71.7) / 83.3)),
            ),
        )
        i_cat = p.g_CaT * p.scale_ICaT * b * gg * (v - eca)
        # Ito and Isus
        taua = 1.0515 / (
            1.0 / (1.2089 * (1.0 + torch.exp(-(v - 18.4099) / 29.3814))) + 3.5 / (1.0 + torch.exp((v + 100.0) / 29.3814))
        )
        iss = 1.0 / (1.0 + torch.exp((v + 27.0) / 13.0))
        tauis = 43.0 + 1.0 / (0.001416 * torch.exp(-(v + 96.52) / 59.05) + 1.78e-8 * torch.exp((v + 114.1) / 8.079))
        tauif = 6.162 + 1.0 / (0.3933 * torch.exp(-(v + 100.0) / 100.0) + 0.08004 * torch.exp((v - 8.0) / 8.59))
        g.update(a=(1.0 / (1.0 + torch.exp((20.0 - v) / 13.0)), taua), i1=(iss, tauis), i2=(iss, tauif))
        i_to = p.g_to * p.scale_Ito * a * i1 * i2 * (v - ek)
        i_sus = p.g_sus * p.scale_Isus / (1.0 + torch.exp(-(v - 12.0) / 16.0)) * (v - ek)
        # IKr
        axrf = 1.0 / (1.0 + torch.exp((v + 54.81) / 38.21))
        xrss = 1.0 / (1.0 + torch.exp(-(v + 8.337) / 6.789))
        txrf = 12.98 + 1.0 / (0.3652 * torch.exp((v - 14.06) / 3.869) + 4.123e-5 * torch.exp(-(v - 30.18) / 20.38))
        txrs = 1.865 + 1.0 / (0.06629 * torch.exp((v - 17.5) / 7.355) + 1.128e-5 * torch.exp(-(v - 12.54) / 25.94))
        g.update(xrf=(xrss, txrf), xrs=(xrss, txrs))
        rkr = 1.0 / (1.0 + torch.exp((v + 55.0) / 24.0)) / (1.0 + torch.exp((v - 10.0) / 9.6))
        i_kr = p.g_Kr * p.scale_IKr * math.sqrt(p.ko / 5.4) * (axrf * xrf + (1.0 - axrf) * xrs) * rkr * (v - ek)
        # IKs
        xs1ss = 1.0 / (1.0 + torch.exp(-(v + 11.6) / 8.932))
        txs1 = 817.3 + 1.0 / (0.0002326 * torch.exp((v + 48.28) / 17.8) + 0.001292 * torch.exp(-(v + 210.0) / 230.0))
        txs2 = 1.0 / (0.01 * torch.exp((v - 50.0) / 20.0) + 0.0193 * torch.exp(-(v + 66.54) / 31.0))
        g.update(xs1=(xs1ss, txs1), xs2=(xs1ss, txs2))
        ksca = 1.0 + 0.6 / (1.0 + (3.8e-5 / casl) ** 1.4)
        i_ks = p.g_Ks * p.scale_IKs * ksca * xs1 * xs2 * (v - eks)
        # If
        g["y"] = (
            1.0 / (1.0 + torch.exp((v + 87.0) / 9.5)),
            2000.0 / (torch.exp((v + 57.0) / 60.0) + torch.exp(-(v + 132.0) / 10.0)),
        )
        y2 = y * y * p.scale_If
        i_fk = p.g_fK * y2 * (v - ek)
        i_fna = p.g_fNa * y2 * (v - ena)
        # IK1
        ko = p.ko
        g["xk1"] = (
            1.0 / (1.0 + torch.exp(-(v + 2.5538 * ko + 144.59) / (1.5692 * ko + 3.8115))),
            122.2 / (torch.exp(-(v + 127.2) / 20.36) + torch.exp((v + 236.8) / 69.33)),
        )
        rk1 = 1.0 / (1.0 + torch.exp((v + 116.0 - 5.5 * ko) / 11.0))
        i_k1 = p.g_K1 * p.scale_IK1 * 2.3238 * math.sqrt(ko / 5.4) * rk1 * xk1 * (v - ek)
        # INaCa (sub-sarcolemmal 80 %, subspace 20 %), INaK, background, pump
        hca = torch.exp(0.167 * vfrt)
        hna = torch.exp(0.5224 * vfrt)
        gncx = p.g_NaCa * p.scale_INaCa
        inaca_i = 0.8 * gncx * inaca_ord(hna, hca, nasl, casl, p.nao, p.cao)
        inaca_ss = 0.2 * gncx * inaca_ord(hna, hca, nass, cass, p.nao, p.cao)
        i_nak = p.p_NaK * p.scale_INaK * inak_ord(vfrt, nasl, ksl, p.nao, p.ko)
        i_nab = p.p_Nab * vffrt * (nasl * e1 - p.nao) / (e1 - 1.0)
        i_cab = p.p_Cab * 4.0 * vffrt * (casl * e2 - 0.341 * p.cao) / (e2 - 1.0)
        i_pca = p.g_pCa * casl / (0.0005 + casl)
        # fluxes
        vss, vsl, vmyo, vnsr, vjsr, vcsr = self.vss, self.vsl, self.vmyo, self.vnsr, self.vjsr, self.vcsr
        af = self.acap / p.F
        jdiff = (cass - casl) / 0.2
        jdiffk = (kss - ksl) / 0.2
        jdiffna = (nass - nasl) / 0.2
        jgap = (casl - cai) / 12.0
        jgapk = (ksl - ki) / 12.0
        jgapna = (nasl - nai) / 12.0
        jtr1 = (cansr - cajsr) / 120.0
        jtr2 = (cansr - cacsr) / 120.0
        dkmplb = 0.00017 * camka / (camka + 0.15)
        dqup = 0.75 * camka / (camka + 0.15)
        jup1 = 0.0002 * (dqup + 1.0) / (1.0 + (0.00028 - dkmplb) / casl) - 0.00105 * cansr / 15.0
        jup2 = 0.0026 * (dqup + 1.0) / (1.0 + (0.00028 - dkmplb) / cai) - 0.0042 * cansr / 15.0
        # IP3 receptor
        g["u"] = (cass * 1800.0 / (cass * 1800.0 + 0.21), 1.0 / (cass * 1800.0 + 0.21))
        po_ip3 = 3.7 * 1e-4 * cass * (1.0 - u) / ((1.0 + 1e-4 * 96000.0 / 9.6) * (1.0 + cass * 150000.0 / 16.5))
        j_ip3 = 10.92 * po_ip3 * (cajsr - cass)
        # RyR release (junctional: Jrel1, corbular: Jrel2); targets are zero unless the driving flux is positive
        camk_fac = 1.0 + 1.0 / (1.0 + (0.28 / camka) ** 8)
        rel1 = -(i_cal * af / (2.0 * vss) - (jrel1 + j_ip3) * vjsr / vss + jdiff)
        rel2 = jgap * vsl / vmyo - jup2 * vnsr / vmyo + jrel2 * vcsr / vmyo
        zero = torch.zeros_like(v)
        g["Jrel1"] = (
            torch.where(rel1 > 0.0, 15.0 * camk_fac * rel1 / (1.0 + (1.0 / cajsr) ** 8), zero),
            2.0 * camk_fac / (1.0 + 0.0123 / cajsr),
        )
        g["Jrel2"] = (
            torch.where(rel2 > 0.0, 91.0 * camk_fac * rel2 / (1.0 + (1.0 / cacsr) ** 8), zero),
            6.0 * camk_fac / (1.0 + 0.0123 / cacsr),
        )
        stim = -i_stim  # the model's own sign
        i_ion = (
            i_na
            + i_nal
            + i_to
            + i_sus
            + i_cal
            + i_cat
            + i_cana
            + i_cak
            + i_kr
            + i_ks
            + i_fk
            + i_fna
            + i_k1
            + inaca_i
            + inaca_ss
            + i_nak
            + i_nab
            + i_pca
            + i_cab
        )
        # buffers
        bcacsr = 1.0 / (1.0 + 2.88 * 0.8 / (0.8 + cacsr) ** 2)
        bcajsr = 1.0 / (1.0 + 1.2 * 0.8 / (0.8 + cajsr) ** 2)
        bcai = 1.0 / (1.0 + 0.1125 * 0.00238 / (0.00238 + cai) ** 2 + 0.0315 * 0.0005 / (0.0005 + cai) ** 2)
        bcasl = 1.0 / (1.0 + 0.0125 * 0.00238 / (0.00238 + casl) ** 2 + 0.0035 * 0.0005 / (0.0005 + casl) ** 2)
        bcass = 1.0 / (1.0 + 0.019975 * 0.00087 / (0.00087 + cass) ** 2 + 0.4777 * 0.0087 / (0.0087 + cass) ** 2)
        deriv = {
            "V": -(i_ion + stim),
            "CaMKt": d_camkt,
            "nai": jgapna * vsl / vmyo,
            "nasl": -(i_na + i_nal + 3.0 * inaca_i + 3.0 * i_nak + i_fna + i_nab) * af / vsl + jdiffna * vss / vsl - jgapna,
            "nass": -(i_cana + 3.0 * inaca_ss) * af / vss - jdiffna,
            "ki": jgapk * vsl / vmyo,
            "ksl": -(i_to + i_sus + i_kr + i_ks + i_fk + i_k1 + stim - 2.0 * i_nak) * af / vsl + jdiffk * vss / vsl - jgapk,
            "kss": -i_cak * af / vss - jdiffk,
            "cacsr": bcacsr * (jtr2 - jrel2),
            "cai": bcai * (jgap * vsl / vmyo + jrel2 * vcsr / vmyo - jup2 * vnsr / vmyo),
            "cajsr": bcajsr * (jtr1 - (jrel1 + j_ip3)),
            "cansr": jup1 + jup2 - (jtr1 * vjsr / vnsr + jtr2 * vcsr / vnsr),
            "casl": bcasl
            * (-(i_pca + i_cab + i_cat - 2.0 * inaca_i) * af / (2.0 * vsl) - jup1 * vnsr / vsl - jgap + jdiff * vss / vsl),
            "cass": bcass * (-(i_cal - 2.0 * inaca_ss) * af / (2.0 * vss) + (jrel1 + j_ip3) * vjsr / vss - jdiff),
        }
        currents = {
            "INa": i_na,
            "INaL": i_nal,
            "Ito": i_to,
            "Isus": i_sus,
            "ICaL": i_cal,
            "ICaNa": i_cana,
            "ICaK": i_cak,
            "ICaT": i_cat,
            "IKr": i_kr,
            "IKs": i_ks,
            "If": i_fk + i_fna,
            "IK1": i_k1,
            "INaCa_i": inaca_i,
            "INaCa_ss": inaca_ss,
            "INaK": i_nak,
            "INab": i_nab,
            "ICab": i_cab,
            "IpCa": i_pca,
            "Jrel1": jrel1,
            "Jrel2": jrel2,
            "Jip3": j_ip3,
        }
        return g, deriv, currents

    def currents(self, state):
        """Dict of the ionic currents (µA/µF) and the release fluxes (mM/ms) at ``state``."""
        return self._rates(state, 0.0)[2]

    def step(self, state, i_stim, dt):
        """See :meth:`CellModel.step`: Rush–Larsen for the gates, RyR release fluxes and IP3-receptor
        gate, forward Euler for V, CaMK and the concentrations.
        """
        gates, deriv, _ = self._rates(state, i_stim)
        new = {}
        for k, (inf, tau) in gates.items():
            x = state[_INDEX[k]]
            new[k] = inf + (x - inf) * (math.exp(-dt / tau) if isinstance(tau, float) else torch.exp(-dt / tau))
        for k, dx in deriv.items():
            new[k] = state[_INDEX[k]] + dt * dx
        return torch.stack([new[k] for k in STATE_NAMES])
