"""ToR-ORd: Tomek et al. (2019), eLife 8:e48890 — human ventricular cardiomyocyte.

The published 2019 model (43 states, fixed intracellular Cl⁻ = 24 mM, I_KATP absent as in the
authors' ``fkatp`` variant with f_KATP = 0) for endocardial, epicardial and mid-myocardial cells.
Written from the equations and constants of the paper's supplement as released by the authors
(MATLAB ``model_Torord.m`` and CellML ``ToRORd_fkatp_*``); the initial states are the authors'
1 Hz steady states (``getStartingState``).

Integration (one step of ``dt`` ms, all cells at once): the 26 Hodgkin–Huxley gates, the two
RyR release fluxes and the two n_Ca fractions (all linear relaxations at frozen V and Ca) use
Rush–Larsen; the five-state IKr Markov chain uses the diagonal generalised Rush–Larsen step
(each state relaxes exponentially on its own exit rate with the entry flux frozen), which stays
bounded at the large closing rates near rest, followed by a projection onto total occupancy 1;
V, CaMK and the concentrations (with the model's
rapid-equilibrium buffer factors) use forward Euler.

Units: V mV, t ms, currents µA/µF, concentrations mM. ``i_stim`` is positive depolarising; it
enters V as +i_stim and, as in the original model, is carried by K⁺ (the original writes the
stimulus as a negative, −53 µA/µF current).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch

from ...errors import ConfigError, where
from .base import CellModel
from .lookup import TabulatedVoltageFunctions

STATE_NAMES = (
    "V",
    "nai",
    "nass",
    "ki",
    "kss",
    "cai",
    "cass",
    "cansr",
    "cajsr",
    "m",
    "hp",
    "h",
    "j",
    "jp",
    "mL",
    "hL",
    "hLp",
    "a",
    "iF",
    "iS",
    "ap",
    "iFp",
    "iSp",
    "d",
    "ff",
    "fs",
    "fcaf",
    "fcas",
    "jca",
    "nca",
    "nca_i",
    "ffp",
    "fcafp",
    "xs1",
    "xs2",
    "Jrel_np",
    "CaMKt",
    "ikr_c0",
    "ikr_c1",
    "ikr_c2",
    "ikr_o",
    "ikr_i",
    "Jrel_p",
)

#: The authors' 1 Hz steady states (ToR-ORd ``getStartingState``, from their MATLAB code), in
#: ``STATE_NAMES`` order. Their IKr open/inactivated occupancies are not at diastolic equilibrium
#: (O relaxes from 3.7e-4 towards 1.3e-4 within ~100 ms at rest, a negligible current change).
PUBLISHED_STATES = {
    "endo": (
        -88.8691566357934,
        12.0996647655188,
        12.1000028563765,
        142.412524737626,
        142.412481425842,
        7.45541572746214e-05,
        6.50418928341426e-05,
        1.53037019085812,
        1.52803094224238,
        0.000787657400526199,
        0.674096901201792,
        0.830658198588696,
        0.830466744399495,
        0.830093612199637,
        0.000159670117055769,
        0.528261721740178,
        0.288775833197764,
        0.000944249645410894,
        0.999616956857814,
        0.593680589620082,
        0.000481107253796778,
        0.999616964658062,
        0.654092074678260,
        8.86091322819384e-29,
        0.999999992783113,
        0.938965241412012,
        0.999999992783179,
        0.999900458262832,
        0.999977476316330,
        0.000492094765239740,
        0.000833711885764158,
        0.999999992566681,
        0.999999992766279,
        0.247156543918935,
        0.000175017075236424,
        3.90843796133124e-24,
        0.0110752904836162,
        0.998073652444028,
        0.000844745297078649,
        0.000698171876592920,
        0.000370404872169913,
        1.30239063420973e-05,
        -1.88428892080206e-22,
    ),
    "epi": (
        -89.0154768721342,
        12.8382605269815,
        12.8386296068886,
        142.460122044002,
        142.460073757800,
        7.44971662963012e-05,
        6.38115248479545e-05,
        1.83376662673169,
        1.83451041520486,
        0.000763228908104755,
        0.678841695234194,
        0.833544909403616,
        0.833497781389367,
        0.833311768661844,
        0.000155293652653466,
        0.536468471494865,
        0.300980562176301,
        0.000934977025106033,
        0.999626696605431,
        0.999623652971323,
        0.000476380566651530,
        0.999626696659922,
        0.999626199062997,
        3.44090020293841e-37,
        0.999999993064605,
        0.948443428743038,
        0.999999993064610,
        0.999933400688481,
        0.999981769973542,
        0.000456804180120420,
        0.000830893014440888,
        0.999999993064818,
        0.999999993064276,
        0.232708882444918,
        0.000172120093619941,
        4.14953854790051e-24,
        0.0129726050063671,
        0.998185994327463,
        0.000836058850210933,
        0.000685608512717355,
        0.000282493081467249,
        9.84492151787658e-06,
        1.70514183624061e-22,
    ),
    "mid": (
        -88.9590090659588,
        14.9968170642505,
        14.9974341914714,
        142.625375608671,
        142.625316420398,
        9.17163015407947e-05,
        7.25139659488411e-05,
        1.94322774406231,
        1.95039622434061,
        0.000772566809118471,
        0.677013343047248,
        0.832434326858963,
        0.832290316009961,
        0.831808572855801,
        0.000156968260425169,
        0.527174936474434,
        0.280556044033432,
        0.000938545400571819,
        0.999622955471138,
        0.568989935607894,
        0.000478199529001736,
        0.999622960224351,
        0.627685396742549,
        5.59921706285619e-28,
        0.999999992950244,
        0.921126200688429,
        0.999999992957103,
        0.999799367958552,
        0.999967255695472,
        0.000748915074620697,
        0.00184513039130798,
        0.999999992835124,
        0.999999992956490,
        0.264964501338528,
        0.000173243302385262,
        2.12311882737393e-20,
        0.0187898657397651,
        0.997900476271853,
        0.000839251201866205,
        0.000704846358850060,
        0.000536619999494324,
        1.88036392748250e-05,
        9.41901389088170e-19,
    ),
}

#: Default initial states: our implementation paced at 1 Hz (53 µA/µF × 1 ms, dt 0.01 ms) from
#: ``PUBLISHED_STATES`` for the number of beats noted (APD90 then changed < 0.05 ms per beat; Na⁺
#: still creeps by ~1e-4 mM per beat), taken at the start of a beat; IKr occupancies normalised to
#: sum 1 and values below 1e-200 flushed to 0 (subnormal floats are slow on CPUs).
STEADY_STATES = {
    "endo": (  # 33 beats
        -88.8753168085,
        12.0978020335,
        12.0981394291,
        142.446749217,
        142.446705965,
        7.44605648734e-05,
        6.49707500456e-05,
        1.52713168878,
        1.52478312132,
        0.000786613724404,
        0.674296943337,
        0.830780212797,
        0.830589580287,
        0.830219681802,
        0.000159483428675,
        0.528533987292,
        0.289125443968,
        0.00094385762712,
        0.999617369746,
        0.594105243553,
        0.000480907422915,
        0.99961737752,
        0.654564730559,
        0.0,
        0.999999992795,
        0.939022101196,
        0.999999992795,
        0.999900894691,
        0.999977478263,
        0.000489988040537,
        0.000829647450756,
        0.999999992792,
        0.999999992793,
        0.246921039471,
        0.000174895371518,
        1.16130673249e-76,
        0.011010441667,
        0.998076078046,
        0.000844376390792,
        0.000697780903639,
        0.000368800991741,
        1.2963667585e-05,
        4.5932873376e-62,
    ),
    "epi": (  # 36 beats
        -89.1159543566,
        12.8296803686,
        12.8299946606,
        142.545068614,
        142.54501844,
        6.60427437121e-05,
        5.7469623129e-05,
        1.80164356808,
        1.79982635928,
        0.000746888127091,
        0.682060738723,
        0.835494657671,
        0.83541331776,
        0.835203747495,
        0.000152358026529,
        0.539313664475,
        0.302851398465,
        0.000928666417174,
        0.999633203758,
        0.999630144688,
        0.000473163780004,
        0.999633203919,
        0.999632614013,
        0,
        0.99999999325,
        0.948540475304,
        0.99999999325,
        0.999934183642,
        0.999982211755,
        0.000304347017043,
        0.00052188906873,
        0.999999993249,
        0.999999993249,
        0.231079931083,
        0.000170208170051,
        2.38685058358e-79,
        0.0127605903265,
        0.998202728736,
        0.000830108928593,
        0.000680608705667,
        0.000276952869883,
        9.60075974805e-06,
        2.20249537802e-64,
    ),
    "mid": (  # 36 beats
        -89.1381644038,
        14.9721175102,
        14.9726361431,
        142.778203667,
        142.778141028,
        8.02846084614e-05,
        6.4855235709e-05,
        1.90975615814,
        1.91290690831,
        0.000743322987711,
        0.682760774078,
        0.835917737897,
        0.835722519281,
        0.835205052197,
        0.000151716662539,
        0.531965462175,
        0.283216683877,
        0.000927279923262,
        0.999634578326,
        0.56816245374,
        0.000472457027453,
        0.999634585438,
        0.627111197195,
        0,
        0.99999999329,
        0.920370456602,
        0.99999999329,
        0.999793316415,
        0.999966700128,
        0.000486571564254,
        0.00110836618177,
        0.999999993287,
        0.999999993288,
        0.265270285483,
        0.000169821985282,
        5.85719691536e-72,
        0.0187181870225,
        0.997921141602,
        0.000828626496392,
        0.000696599595677,
        0.000535059055994,
        1.8573250181e-05,
        2.49155151641e-58,
    ),
}

CELLTYPES = ("endo", "epi", "mid")
_INDEX = {k: i for i, k in enumerate(STATE_NAMES)}
_CELLTYPE_ALIASES = {"endo": "endo", "epi": "epi", "mid": "mid", "m": "mid", "myo": "mid"}

#: The stimulus the authors use at 1 Hz: 53 µA/µF (written −53 in their sign) for 1 ms.
STIMULUS_AMPLITUDE = 53.0
STIMULUS_DURATION = 1.0


@dataclass(frozen=True)
class ToRORdParameters:
    """Constants of ToR-ORd (endocardial baseline); ``g_*``/``p_*`` are the base conductances and
    permeabilities before the cell-type factors, ``scale_*`` user multipliers (drug block, …)."""

    R: float = 8314.0
    T: float = 310.0
    F: float = 96485.0
    nao: float = 140.0
    cao: float = 1.8
    ko: float = 5.0
    cli: float = 24.0
    clo: float = 150.0
    L: float = 0.01  # cm
    rad: float = 0.0011  # cm
    g_Na: float = 11.7802
    g_NaL: float = 0.0279
    g_to: float = 0.16
    p_Ca: float = 8.3757e-5
    g_Kr: float = 0.0321
    g_Ks: float = 0.0011
    g_K1: float = 0.6992
    g_NaCa: float = 0.0034
    p_NaK: float = 15.4509
    g_Kb: float = 0.0189
    p_Nab: float = 1.9239e-9
    p_Cab: float = 5.9194e-8
    g_pCa: float = 5e-4
    g_ClCa: float = 0.2843
    g_Clb: float = 1.98e-3
    ical_fraction_ss: float = 0.8
    inaca_fraction_ss: float = 0.35
    scale_INa: float = 1.0
    scale_INaL: float = 1.0
    scale_Ito: float = 1.0
    scale_ICaL: float = 1.0
    scale_IKr: float = 1.0
    scale_IKs: float = 1.0
    scale_IK1: float = 1.0
    scale_INaCa: float = 1.0
    scale_INaK: float = 1.0
    scale_Jrel: float = 1.0
    scale_Jup: float = 1.0


def ghk_safe(v: torch.Tensor) -> torch.Tensor:
    """V (mV) moved off the removable 0/0 point of the GHK flux factors at V = 0."""
    return torch.where(v.abs() < 1e-6, torch.full_like(v, 1e-6), v)


def inaca_ord(hna, hca, na, ca, nao, cao, inv_hna=None, inv_hca=None):
    """O'Hara–Rudy NCX turnover: returns allo·(J_Na + 2 J_Ca) per unit G_ncx (1/s·(C/F) → µA/µF
    after multiplying by G_ncx), given hna = exp(q_na V F/RT), hca = exp(q_ca V F/RT) and, when at
    hand, their reciprocals. Divisions by constants are written as products (a division costs
    several multiplications in the vectorised step)."""
    kna1, kna2, kna3, kasymm = 15.0, 5.0, 88.12, 12.5
    wna, wca, wnaca, kcaon, kcaoff = 6.0e4, 6.0e4, 5.0e3, 1.5e6, 5.0e3
    inv_hna = 1.0 / hna if inv_hna is None else inv_hna
    inv_hca = 1.0 / hca if inv_hca is None else inv_hca
    h1 = 1.0 + na * (1.0 / kna3) * (1.0 + hna)
    h3 = 1.0 / h1
    h2 = na * hna * h3 * (1.0 / kna3)
    h4 = 1.0 + na * (1.0 / kna1) * (1.0 + na * (1.0 / kna2))
    h6 = 1.0 / h4
    h5 = na * na * h6 * (1.0 / (kna1 * kna2))
    h7 = 1.0 + nao / kna3 * (1.0 + inv_hna)
    h9 = 1.0 / h7
    h8 = nao / kna3 * inv_hna * h9
    h10 = kasymm + 1.0 + nao / kna1 * (1.0 + nao / kna2)
    h11 = nao * nao / (h10 * kna1 * kna2)
    h12 = 1.0 / h10
    k1 = h12 * cao * kcaon
    k2 = kcaoff
    k3p = h9 * wca
    k3pp = h8 * wnaca
    k3 = k3p + k3pp
    k4p = h3 * wca * inv_hca
    k4pp = h2 * wnaca
    k4 = k4p + k4pp
    k5 = kcaoff
    k6 = h6 * ca * kcaon
    k7 = h5 * h2 * wna
    k8 = h8 * h11 * wna
    x1 = k2 * k4 * (k7 + k6) + k5 * k7 * (k2 + k3)
    x2 = k1 * k7 * (k4 + k5) + k4 * k6 * (k1 + k8)
    x3 = k1 * k3 * (k7 + k6) + k8 * k6 * (k2 + k3)
    x4 = k2 * k8 * (k4 + k5) + k3 * k5 * (k1 + k8)
    inv_s = 1.0 / (x1 + x2 + x3 + x4)
    e1, e2, e3, e4 = x1 * inv_s, x2 * inv_s, x3 * inv_s, x4 * inv_s
    allo = ca * ca / (ca * ca + 150.0e-6**2)  # 1 / (1 + (K/ca)²)
    j_na = 3.0 * (e4 * k7 - e1 * k8) + e3 * k4pp - e2 * k3pp
    j_ca = e2 * k2 - e1 * k1
    return allo * (j_na + 2.0 * j_ca)


def inak_voltage_factors(vfrt):
    """The reciprocals (1/knai, 1/knao) of the V-dependent dissociation constants of :func:`inak_ord`."""
    delta = -0.155
    return torch.exp(-delta * vfrt / 3.0) / 9.073, torch.exp(-(1.0 - delta) * vfrt / 3.0) / 27.78


def inak_ord(vfrt, nai, ki, nao, ko, inv_knai=None, inv_knao=None):
    """O'Hara–Rudy Na⁺/K⁺ pump cycle: J_Na + J_K per unit P_NaK (µA/µF after × P_NaK);
    ``inv_knai``, ``inv_knao``: :func:`inak_voltage_factors` of ``vfrt`` when already at hand."""
    k1p, k1m, k2p, k2m = 949.5, 182.4, 687.2, 39.4
    k3p, k3m, k4p, k4m = 1899.0, 79300.0, 639.0, 40.0
    if inv_knai is None:
        inv_knai, inv_knao = inak_voltage_factors(vfrt)
    kki, kko = 0.5, 0.3582
    mgadp, mgatp, kmgatp, h_conc = 0.05, 9.8, 1.698e-7, 1.0e-7
    ep, khp, knap, kxkur = 4.2, 1.698e-7, 224.0, 292.0
    p = ep / (1.0 + h_conc / khp + nai * (1.0 / knap) + ki * (1.0 / kxkur))
    ni, ko_ = nai * inv_knai, ki * (1.0 / kki)
    no, kk = nao * inv_knao, ko * (1.0 / kko)
    ni3, no3 = ni * ni * ni, no * no * no
    inv_di = 1.0 / ((1.0 + ni) ** 3 + (1.0 + ko_) ** 2 - 1.0)
    inv_do = 1.0 / ((1.0 + no) ** 3 + (1.0 + kk) ** 2 - 1.0)
    a1 = k1p * ni3 * inv_di
    b1 = k1m * mgadp
    a2 = k2p
    b2 = k2m * no3 * inv_do
    a3 = k3p * kk * kk * inv_do
    b3 = k3m * p * h_conc / (1.0 + mgatp / kmgatp)
    a4 = k4p * mgatp / kmgatp / (1.0 + mgatp / kmgatp)
    b4 = k4m * ko_ * ko_ * inv_di
    x1 = a4 * a1 * a2 + b2 * b4 * b3 + a2 * b4 * b3 + b3 * a1 * a2
    x2 = b2 * b1 * b4 + a1 * a2 * a3 + a3 * b1 * b4 + a2 * a3 * b4
    x3 = a2 * a3 * a4 + b3 * b2 * b1 + b2 * b1 * a4 + a3 * a4 * b1
    x4 = b4 * b3 * b2 + a3 * a4 * a1 + b2 * a4 * a1 + b3 * b2 * a1
    inv_s = 1.0 / (x1 + x2 + x3 + x4)
    return (3.0 * (x1 * a3 - x2 * b3) + 2.0 * (x4 * b1 - x3 * a1)) * inv_s


#: The functions of V alone that ToR-ORd tabulates (:meth:`ToRORd.v_functions`), each once:
#: steady states (``*_inf``; ``hss``, ``iss``, ``fss``, ``xsss`` are shared by several gates) and
#: Rush–Larsen factors exp(−dt/τ) (``*_rl``; m and mL share τ_m), then current factors (``ghk*``:
#: the GHK flux coefficients vffrt·e/(e−1) and vffrt/(e−1), e = exp(zVF/RT), smooth through V = 0
#: where each alone is 0/0), and the factors exp(−dt·k) of the five IKr Markov states, whose exit
#: rates k depend on V alone.
V_FUNCTIONS = (
    "m_inf",
    "m_rl",
    "hss",
    "h_rl",
    "hp_inf",
    "j_rl",
    "jp_rl",
    "mL_inf",
    "hL_inf",
    "hLp_inf",
    "a_inf",
    "a_rl",
    "ap_inf",
    "iss",
    "iF_rl",
    "iS_rl",
    "iFp_rl",
    "iSp_rl",
    "aif",
    "d_inf",
    "d_rl",
    "fss",
    "ff_rl",
    "fs_rl",
    "fcaf_rl",
    "fcas_rl",
    "ffp_rl",
    "fcafp_rl",
    "afcaf",
    "jca_inf",
    "xsss",
    "xs1_rl",
    "xs2_rl",
    "ikr_alpha",
    "ikr_beta",
    "ikr_alpha2",
    "ikr_beta2",
    "ikr_alphai",
    "ikr_betai",
    "ikr_alphac2i",
    "hca",
    "hna",
    "inv_hca",
    "inv_hna",
    "inv_knai",
    "inv_knao",
    "kb",
    "ghk1_in",
    "ghk1_out",
    "ghk2_in",
    "ghk2_out",
    "ikr_c0_rl",
    "ikr_c1_rl",
    "ikr_c2_rl",
    "ikr_o_rl",
    "ikr_i_rl",
)
#: IKr Markov chain: the two rates (1/ms) that do not depend on V.
_IKR_ALPHA1, _IKR_BETA1 = 0.154375, 0.1911


def _ikr_exit_rates(f, betaic2):
    """Exit rate (1/ms) of each IKr state, given the V functions ``f`` (a dict by name) and ``betaic2``."""
    return {
        "ikr_c0": f["ikr_alpha"],
        "ikr_c1": f["ikr_beta"] + _IKR_ALPHA1,
        "ikr_c2": _IKR_BETA1 + f["ikr_alpha2"] + f["ikr_alphac2i"],
        "ikr_o": f["ikr_beta2"] + f["ikr_alphai"],
        "ikr_i": betaic2 + f["ikr_betai"],
    }


def _ikr_betaic2(f):
    """The I → C2 rate, fixed by microscopic reversibility of the chain."""
    return f["ikr_beta2"] * f["ikr_betai"] * f["ikr_alphac2i"] / (f["ikr_alpha2"] * f["ikr_alphai"])


def ik1_rectification(x):
    """IK1's open fraction α/(α+β) as a function of x = V − E_K (mV), as a 1-tuple."""
    ak1 = 4.094 / (1.0 + torch.exp(0.1217 * (x - 49.934)))
    bk1 = (15.72 * torch.exp(0.0674 * (x - 3.257)) + torch.exp(0.0618 * (x - 594.31))) / (1.0 + torch.exp(-0.1629 * (x + 14.207)))
    return (ak1 / (ak1 + bk1),)


#: gate -> (steady-state column, Rush–Larsen column) in :data:`V_FUNCTIONS`
_V_GATES = {
    "m": ("m_inf", "m_rl"),
    "h": ("hss", "h_rl"),
    "hp": ("hp_inf", "h_rl"),
    "j": ("hss", "j_rl"),
    "jp": ("hss", "jp_rl"),
    "mL": ("mL_inf", "m_rl"),
    "a": ("a_inf", "a_rl"),
    "ap": ("ap_inf", "a_rl"),
    "iF": ("iss", "iF_rl"),
    "iS": ("iss", "iS_rl"),
    "iFp": ("iss", "iFp_rl"),
    "iSp": ("iss", "iSp_rl"),
    "d": ("d_inf", "d_rl"),
    "ff": ("fss", "ff_rl"),
    "fs": ("fss", "fs_rl"),
    "fcaf": ("fss", "fcaf_rl"),
    "fcas": ("fss", "fcas_rl"),
    "ffp": ("fss", "ffp_rl"),
    "fcafp": ("fss", "fcafp_rl"),
    "xs1": ("xsss", "xs1_rl"),
    "xs2": ("xsss", "xs2_rl"),
}


def _celltype(key, model):
    k = _CELLTYPE_ALIASES.get(str(key).lower())
    if k is None:
        raise ConfigError(f"{where(model, 'celltype')}: expected one of {list(CELLTYPES)}, got {key!r}")
    return k


class ToRORd(TabulatedVoltageFunctions, CellModel):
    """ToR-ORd (Tomek 2019), 43 states; ``celltype`` ``"endo"`` (default), ``"epi"`` or ``"mid"``.

    ``initial`` overrides entries of the steady state by name; keyword ``overrides`` replace
    fields of :class:`ToRORdParameters` (e.g. ``scale_IKr=0.5``)."""

    name = "tor_ord"
    state_names = STATE_NAMES
    v_index = 0
    _table_parameters = ("R", "T", "F")

    def __init__(self, celltype: str = "endo", initial: dict | None = None, lookup: bool = True, **overrides):
        self.celltype = _celltype(celltype, "tor_ord")
        self.lookup = bool(lookup)
        self._tables: dict = {}
        self.name = f"tor_ord_{self.celltype}"
        bad = set(overrides) - set(ToRORdParameters.__dataclass_fields__)
        if bad:
            raise ConfigError(f"{where(self.name, 'parameters')}: unknown {sorted(bad)}")
        self.p = replace(ToRORdParameters(), **overrides)
        init = dict(zip(STATE_NAMES, STEADY_STATES[self.celltype]))
        if initial:
            unknown = set(initial) - set(init)
            if unknown:
                raise ConfigError(f"{where(self.name, 'initial')}: unknown states {sorted(unknown)}")
            init.update(initial)
        self.initial = init
        self._derive()

    def _derive(self):
        p, ct = self.p, self.celltype
        epi, mid = ct == "epi", ct == "mid"
        self.rtf = p.R * p.T / p.F
        vcell = 1000.0 * 3.14 * p.rad * p.rad * p.L
        ageo = 2.0 * 3.14 * p.rad * p.rad + 2.0 * 3.14 * p.rad * p.L
        self.acap = 2.0 * ageo
        self.vmyo, self.vnsr = 0.68 * vcell, 0.0552 * vcell
        self.vjsr, self.vss = 0.0048 * vcell, 0.02 * vcell
        self.gNa = p.g_Na * p.scale_INa
        self.gNaL = p.g_NaL * p.scale_INaL * (0.6 if epi else 1.0)
        self.gto = p.g_to * p.scale_Ito * (2.0 if (epi or mid) else 1.0)
        self.pCa = p.p_Ca * p.scale_ICaL * (1.2 if epi else 2.0 if mid else 1.0)
        self.gKr = p.g_Kr * p.scale_IKr * math.sqrt(p.ko / 5.0) * (1.3 if epi else 0.8 if mid else 1.0)
        self.gKs = p.g_Ks * p.scale_IKs * (1.4 if epi else 1.0)
        self.gK1 = p.g_K1 * p.scale_IK1 * math.sqrt(p.ko / 5.0) * (1.2 if epi else 1.3 if mid else 1.0)
        self.gNaCa = p.g_NaCa * p.scale_INaCa * (1.1 if epi else 1.4 if mid else 1.0)
        self.pNaK = p.p_NaK * p.scale_INaK * (0.9 if epi else 0.7 if mid else 1.0)
        self.gKb = p.g_Kb * (0.6 if epi else 1.0)
        self.jrel_ct = 1.7 if mid else 1.0
        self.jup_ct = 1.3 if epi else 1.0
        self.cmdnmax = 0.05 * (1.3 if epi else 1.0)
        self.ecl = self.rtf * math.log(p.cli / p.clo)
        # Davies activity coefficients: the extracellular ionic strength is constant.
        self.constA = 1.82e6 * (74.0 * 310.0) ** -1.5
        io = 0.5 * (p.nao + p.ko + p.clo + 4.0 * p.cao) / 1000.0
        dav_o = math.sqrt(io) / (1.0 + math.sqrt(io)) - 0.3 * io
        self.gamma_cao = math.exp(-self.constA * 4.0 * dav_o)
        self.gamma_mono_o = math.exp(-self.constA * dav_o)

    def initial_state(self, n_cells, dtype=None, device=None):
        """See :meth:`CellModel.initial_state`: every cell at :attr:`initial` (the authors' 1 Hz steady
        state of the cell type by default).
        """
        vals = torch.tensor([self.initial[k] for k in STATE_NAMES], dtype=dtype or self.default_dtype, device=device)
        return vals[:, None].repeat(1, n_cells)

    # ------------------------------------------------------------------ model
    def v_functions(self, v, dt):
        """The functions of V alone named by :data:`V_FUNCTIONS`, in that order."""
        p = self.p
        vfrt = ghk_safe(v) * (p.F / (p.R * p.T))
        vffrt = vfrt * p.F
        e1 = torch.exp(vfrt)
        e2 = e1 * e1
        hca, hna = torch.exp(0.1670 * vfrt), torch.exp(0.5224 * vfrt)

        def sig(x):
            return 1.0 / (1.0 + torch.exp(x))

        def rl(tau):
            return torch.exp(-dt / tau)

        tm = 0.1292 * torch.exp(-(((v + 45.79) / 15.54) ** 2)) + 0.06487 * torch.exp(-(((v - 4.823) / 51.12) ** 2))
        low = v < -40.0
        zero = torch.zeros_like(v)
        ah = torch.where(low, 0.057 * torch.exp(-(v + 80.0) / 6.8), zero)
        bh = torch.where(
            low,
            2.7 * torch.exp(0.079 * v) + 3.1e5 * torch.exp(0.3485 * v),
            0.77 / (0.13 * (1.0 + torch.exp(-(v + 10.66) / 11.1))),
        )
        aj = torch.where(
            low,
            (-2.5428e4 * torch.exp(0.2444 * v) - 6.948e-6 * torch.exp(-0.04391 * v)) * (v + 37.78) * sig(0.311 * (v + 79.23)),
            zero,
        )
        bj = torch.where(
            low,
            0.02424 * torch.exp(-0.01052 * v) * sig(-0.1378 * (v + 40.14)),
            0.6 * torch.exp(0.057 * v) * sig(-0.1 * (v + 32.0)),
        )
        tj = 1.0 / (aj + bj)
        ta = 1.0515 / (
            1.0 / (1.2089 * (1.0 + torch.exp(-(v - 18.4099) / 29.3814))) + 3.5 / (1.0 + torch.exp((v + 100.0) / 29.3814))
        )
        tif = 4.562 + 1.0 / (0.3933 * torch.exp(-(v + 100.0) / 100.0) + 0.08004 * torch.exp((v + 50.0) / 16.59))
        tis = 23.62 + 1.0 / (0.001416 * torch.exp(-(v + 96.52) / 59.05) + 1.780e-8 * torch.exp((v + 114.1) / 8.079))
        if self.celltype == "epi":
            delta_epi = 1.0 - 0.95 * sig((v + 70.0) / 5.0)
            tif, tis = tif * delta_epi, tis * delta_epi
        dti = (1.354 + 1.0e-4 / (torch.exp((v - 167.4) / 15.89) + torch.exp(-(v - 12.23) / 0.2154))) * (
            1.0 - 0.5 * sig((v + 70.0) / 20.0)
        )
        dss = torch.where(v > 31.4978, torch.ones_like(v), 1.0763 * torch.exp(-1.007 * torch.exp(-0.0829 * v)))
        td = 0.6 + 1.0 / (torch.exp(-0.05 * (v + 6.0)) + torch.exp(0.09 * (v + 14.0)))
        tff = 7.0 + 1.0 / (0.0045 * torch.exp(-(v + 20.0) / 10.0) + 0.0045 * torch.exp((v + 20.0) / 10.0))
        tfs = 1000.0 + 1.0 / (0.000035 * torch.exp(-(v + 5.0) / 4.0) + 0.000035 * torch.exp((v + 5.0) / 6.0))
        tfcaf = 7.0 + 1.0 / (0.04 * torch.exp(-(v - 4.0) / 7.0) + 0.04 * torch.exp((v - 4.0) / 7.0))
        tfcas = 100.0 + 1.0 / (0.00012 * torch.exp(-v / 3.0) + 0.00012 * torch.exp(v / 7.0))
        txs1 = 817.3 + 1.0 / (2.326e-4 * torch.exp((v + 48.28) / 17.80) + 0.001292 * torch.exp(-(v + 210.0) / 230.0))
        txs2 = 1.0 / (0.01 * torch.exp((v - 50.0) / 20.0) + 0.0193 * torch.exp(-(v + 66.54) / 31.0))
        ikr = {
            "ikr_alpha": 0.1161 * torch.exp(0.2990 * vfrt),
            "ikr_beta": 0.2442 * torch.exp(-1.604 * vfrt),
            "ikr_alpha2": 0.0578 * torch.exp(0.9710 * vfrt),
            "ikr_beta2": 0.349e-3 * torch.exp(-1.062 * vfrt),
            "ikr_alphai": 0.2533 * torch.exp(0.5953 * vfrt),
            "ikr_betai": 0.06525 * torch.exp(-0.8209 * vfrt),
            "ikr_alphac2i": 0.52e-4 * torch.exp(1.525 * vfrt),
        }
        ikr_rl = [torch.exp(-dt * k) for k in _ikr_exit_rates(ikr, _ikr_betaic2(ikr)).values()]
        return (
            sig(-(v + 56.86) / 9.03) ** 2,
            rl(tm),
            sig((v + 71.55) / 7.43) ** 2,
            torch.exp(-dt * (ah + bh)),
            sig((v + 77.55) / 7.43) ** 2,
            rl(tj),
            rl(1.46 * tj),
            sig(-(v + 42.85) / 5.264),
            sig((v + 87.61) / 7.488),
            sig((v + 93.81) / 7.488),
            sig(-(v - 14.34) / 14.82),
            rl(ta),
            sig(-(v - 24.34) / 14.82),
            sig((v + 43.94) / 5.711),
            rl(tif),
            rl(tis),
            rl(dti * tif),
            rl(dti * tis),
            sig((v - 213.6) / 151.2),
            dss,
            rl(td),
            sig((v + 19.58) / 3.696),
            rl(tff),
            rl(tfs),
            rl(tfcaf),
            rl(tfcas),
            rl(2.5 * tff),
            rl(2.5 * tfcaf),
            0.3 + 0.6 * sig((v - 10.0) / 10.0),
            sig((v + 18.08) / 2.7916),
            sig(-(v + 11.60) / 8.932),
            rl(txs1),
            rl(txs2),
            *ikr.values(),
            hca,
            hna,
            1.0 / hca,
            1.0 / hna,
            *inak_voltage_factors(vfrt),
            sig(-(v - 10.8968) / 23.9871),
            vffrt * e1 / (e1 - 1.0),
            vffrt / (e1 - 1.0),
            4.0 * vffrt * e2 / (e2 - 1.0),
            4.0 * vffrt / (e2 - 1.0),
            *ikr_rl,
        )

    def _k1(self, x):
        """IK1 rectification at x = V − E_K, tabulated on −400…400 mV (it has no parameters)."""
        return self._lookup("ik1", ik1_rectification, x, self.lookup, -400.0, 400.0, variable="V − E_K")

    def prepare(self, dt, dtype, device):
        """See :meth:`CellModel.prepare`: builds the lookup tables in use (the functions of V for ``dt``
        and the IK1 rectification) ahead of the run.
        """
        super().prepare(dt, dtype, device)
        self._k1(torch.zeros(1, dtype=dtype, device=device))

    def _rates(self, state, i_stim, dt):
        """Currents, gate (target, Rush–Larsen factor exp(−dt/τ)) pairs and concentration
        derivatives at ``state``."""
        p = self.p
        (
            v,
            nai,
            nass,
            ki,
            kss,
            cai,
            cass,
            cansr,
            cajsr,
            m,
            hp,
            h,
            j,
            jp,
            mL,
            hL,
            hLp,
            a,
            iF,
            iS,
            ap,
            iFp,
            iSp,
            d,
            ff,
            fs,
            fcaf,
            fcas,
            jca,
            nca,
            nca_i,
            ffp,
            fcafp,
            xs1,
            xs2,
            jrel_np,
            camkt,
            c0,
            c1,
            c2,
            o,
            ii,
            jrel_p,
        ) = state
        rtf = self.rtf
        frt = 1.0 / rtf
        g = {}  # gate name -> (inf, tau)
        # CaMK
        camkb = 0.05 * (1.0 - camkt) / (1.0 + 0.0015 / cass)
        camka = camkb + camkt
        d_camkt = 0.05 * camkb * camka - 0.00068 * camkt
        fp = 1.0 / (1.0 + 0.15 / camka)
        # reversal potentials
        ena = rtf * torch.log(p.nao / nai)
        ek = rtf * torch.log(p.ko / ki)
        eks = rtf * torch.log((p.ko + 0.01833 * p.nao) / (ki + 0.01833 * nai))
        fv = dict(zip(V_FUNCTIONS, self._v_values(v, dt), strict=True))
        g.update({k: (fv[inf], fv[factor]) for k, (inf, factor) in _V_GATES.items()})
        g.update(
            hL=(fv["hL_inf"], math.exp(-dt / 200.0)),
            hLp=(fv["hLp_inf"], math.exp(-dt / 600.0)),
            jca=(fv["jca_inf"], math.exp(-dt / 75.0)),
        )
        i_na = self.gNa * (v - ena) * m**3 * ((1.0 - fp) * h * j + fp * hp * jp)
        # INaL
        i_nal = self.gNaL * (v - ena) * mL * ((1.0 - fp) * hL + fp * hLp)
        # Ito
        aif = fv["aif"]
        i_gate = aif * iF + (1.0 - aif) * iS
        ip_gate = aif * iFp + (1.0 - aif) * iSp
        i_to = self.gto * (v - ek) * ((1.0 - fp) * a * i_gate + fp * ap * ip_gate)
        # ICaL (with Na and K components), split into subspace and myoplasm
        afcaf = fv["afcaf"]
        f = 0.6 * ff + 0.4 * fs
        fca = afcaf * fcaf + (1.0 - afcaf) * fcas
        fpp = 0.6 * ffp + 0.4 * fs
        fcap = afcaf * fcafp + (1.0 - afcaf) * fcas
        # n_Ca: dn/dt = anca·k2n − n·km2n, km2n = jca (1/ms) -> relaxation to anca·k2n/km2n
        k2n = 500.0
        km2n = jca
        anca_ss = 1.0 / (k2n / km2n + (1.0 + 0.002 / cass) ** 4)
        anca_i = 1.0 / (k2n / km2n + (1.0 + 0.002 / cai) ** 4)
        nca_rl = torch.exp(-dt * km2n)
        g.update(nca=(anca_ss * k2n / km2n, nca_rl), nca_i=(anca_i * k2n / km2n, nca_rl))
        vfrt = ghk_safe(v) * frt
        a1, b1, a2, b2 = fv["ghk1_in"], fv["ghk1_out"], fv["ghk2_in"], fv["ghk2_out"]
        ca_ = self.constA

        def dav(ionic):
            sq = torch.sqrt(ionic)
            return sq / (1.0 + sq) - 0.3 * ionic

        dav_ss = dav(0.5 * (nass + kss + p.cli + 4.0 * cass) / 1000.0)
        dav_i = dav(0.5 * (nai + ki + p.cli + 4.0 * cai) / 1000.0)
        gmono_ss, gmono_i = torch.exp(-ca_ * dav_ss), torch.exp(-ca_ * dav_i)
        gca_ss, gca_i = (gmono_ss * gmono_ss) ** 2, (gmono_i * gmono_i) ** 2  # exp(-4x) = exp(-x)^4
        # GHK fluxes: z²·vffrt·(γ_i·c_i·e − γ_o·c_o)/(e − 1) = a·γ_i·c_i − b·γ_o·c_o
        cao_o, nao_o, ko_o = self.gamma_cao * p.cao, self.gamma_mono_o * p.nao, self.gamma_mono_o * p.ko
        phi_ca_ss = a2 * gca_ss * cass - b2 * cao_o
        phi_na_ss = a1 * gmono_ss * nass - b1 * nao_o
        phi_k_ss = a1 * gmono_ss * kss - b1 * ko_o
        phi_ca_i = a2 * gca_i * cai - b2 * cao_o
        phi_na_i = a1 * gmono_i * nai - b1 * nao_o
        phi_k_i = a1 * gmono_i * ki - b1 * ko_o
        # open fraction weights (non-phosphorylated + 1.1 × phosphorylated permeability)
        w_ss = (
            d
            * ((1.0 - fp) * (f * (1.0 - nca) + jca * fca * nca) + 1.1 * fp * (fpp * (1.0 - nca) + jca * fcap * nca))
            * p.ical_fraction_ss
            * self.pCa
        )
        w_i = (
            d
            * ((1.0 - fp) * (f * (1.0 - nca_i) + jca * fca * nca_i) + 1.1 * fp * (fpp * (1.0 - nca_i) + jca * fcap * nca_i))
            * (1.0 - p.ical_fraction_ss)
            * self.pCa
        )
        ical_ss, icana_ss, icak_ss = w_ss * phi_ca_ss, 0.00125 * w_ss * phi_na_ss, 3.574e-4 * w_ss * phi_k_ss
        ical_i, icana_i, icak_i = w_i * phi_ca_i, 0.00125 * w_i * phi_na_i, 3.574e-4 * w_i * phi_k_i
        # IKr (Lu–Vandenberg Markov chain)
        alpha, beta, alpha2, beta2, alphai, betai, alphac2i = (
            fv[k] for k in ("ikr_alpha", "ikr_beta", "ikr_alpha2", "ikr_beta2", "ikr_alphai", "ikr_betai", "ikr_alphac2i")
        )
        alpha1, beta1 = _IKR_ALPHA1, _IKR_BETA1
        betaic2 = _ikr_betaic2(fv)
        inflow = {
            "ikr_c0": c1 * beta,
            "ikr_c1": c0 * alpha + c2 * beta1,
            "ikr_c2": c1 * alpha1 + o * beta2 + ii * betaic2,
            "ikr_o": c2 * alpha2 + ii * betai,
            "ikr_i": c2 * alphac2i + o * alphai,
        }
        # state -> (entry flux, exit rate, Rush–Larsen factor exp(−dt·rate))
        markov = {k: (inflow[k], rate, fv[f"{k}_rl"]) for k, rate in _ikr_exit_rates(fv, betaic2).items()}
        i_kr = self.gKr * o * (v - ek)
        # IKs
        ksca = 1.0 + 0.6 / (1.0 + (3.8e-5 / cai) ** 1.4)
        i_ks = self.gKs * ksca * xs1 * xs2 * (v - eks)
        # IK1
        (rect_k1,) = self._k1(v - ek)
        i_k1 = self.gK1 * rect_k1 * (v - ek)
        # INaCa (myoplasm and subspace)
        ncx = (fv["hna"], fv["hca"])
        ncx_inv = {"inv_hna": fv["inv_hna"], "inv_hca": fv["inv_hca"]}
        inaca_i = (1.0 - p.inaca_fraction_ss) * self.gNaCa * inaca_ord(*ncx, nai, cai, p.nao, p.cao, **ncx_inv)
        inaca_ss = p.inaca_fraction_ss * self.gNaCa * inaca_ord(*ncx, nass, cass, p.nao, p.cao, **ncx_inv)
        # INaK
        i_nak = self.pNaK * inak_ord(vfrt, nai, ki, p.nao, p.ko, fv["inv_knai"], fv["inv_knao"])
        # background and pumps
        i_kb = self.gKb * (v - ek) * fv["kb"]
        i_nab = p.p_Nab * (a1 * nai - b1 * p.nao)
        i_cab = p.p_Cab * phi_ca_i
        i_pca = p.g_pCa * cai / (0.0005 + cai)
        i_clca = p.g_ClCa / (1.0 + 0.1 / cass) * (v - self.ecl)
        i_clb = p.g_Clb * (v - self.ecl)
        # SR release (driven by the subspace ICaL), uptake, translocation
        jrel_inf = -self.jrel_ct * ical_ss / (1.0 + (1.7 / cajsr) ** 8)
        tau_rel = torch.clamp(4.75 / (1.0 + 0.0123 / cajsr), min=0.001)
        tau_relp = torch.clamp(1.25 * 4.75 / (1.0 + 0.0123 / cajsr), min=0.001)
        g.update(
            Jrel_np=(0.5 * 4.75 * jrel_inf, torch.exp(-dt / tau_rel)),
            Jrel_p=(0.5 * 1.25 * 4.75 * jrel_inf, torch.exp(-dt / tau_relp)),
        )
        j_rel = p.scale_Jrel * 1.5378 * ((1.0 - fp) * jrel_np + fp * jrel_p)
        jupnp = 0.005425 * cai / (cai + 0.00092)
        jupp = 2.75 * 0.005425 * cai / (cai + 0.00092 - 0.00017)
        j_leak = 0.0048825 * cansr / 15.0
        j_up = p.scale_Jup * (self.jup_ct * ((1.0 - fp) * jupnp + fp * jupp) - j_leak)
        j_tr = (cansr - cajsr) / 60.0
        stim = -i_stim  # the model's own (outward-positive) sign
        i_ion = (
            i_na
            + i_nal
            + i_to
            + ical_ss
            + ical_i
            + icana_ss
            + icana_i
            + icak_ss
            + icak_i
            + i_kr
            + i_ks
            + i_k1
            + inaca_i
            + inaca_ss
            + i_nak
            + i_nab
            + i_kb
            + i_pca
            + i_cab
            + i_clca
            + i_clb
        )
        # concentrations
        jdiffna = (nass - nai) / 2.0
        jdiffk = (kss - ki) / 2.0
        jdiff = (cass - cai) / 0.2
        af = self.acap / p.F
        vmyo, vss, vnsr, vjsr = self.vmyo, self.vss, self.vnsr, self.vjsr
        bcai = 1.0 / (1.0 + self.cmdnmax * 0.00238 / (0.00238 + cai) ** 2 + 0.07 * 0.0005 / (0.0005 + cai) ** 2)
        bcass = 1.0 / (1.0 + 0.047 * 0.00087 / (0.00087 + cass) ** 2 + 1.124 * 0.0087 / (0.0087 + cass) ** 2)
        bcajsr = 1.0 / (1.0 + 10.0 * 0.8 / (0.8 + cajsr) ** 2)
        deriv = {
            "V": -(i_ion + stim),
            "nai": -(icana_i + i_na + i_nal + 3.0 * inaca_i + 3.0 * i_nak + i_nab) * af / vmyo + jdiffna * vss / vmyo,
            "nass": -(icana_ss + 3.0 * inaca_ss) * af / vss - jdiffna,
            "ki": -(icak_i + i_to + i_kr + i_ks + i_k1 + i_kb + stim - 2.0 * i_nak) * af / vmyo + jdiffk * vss / vmyo,
            "kss": -icak_ss * af / vss - jdiffk,
            "cai": bcai
            * (-(ical_i + i_pca + i_cab - 2.0 * inaca_i) * af / (2.0 * vmyo) - j_up * vnsr / vmyo + jdiff * vss / vmyo),
            "cass": bcass * (-(ical_ss - 2.0 * inaca_ss) * af / (2.0 * vss) + j_rel * vjsr / vss - jdiff),
            "cansr": j_up - j_tr * vjsr / vnsr,
            "cajsr": bcajsr * (j_tr - j_rel),
            "CaMKt": d_camkt,
        }
        currents = {
            "INa": i_na,
            "INaL": i_nal,
            "Ito": i_to,
            "ICaL": ical_ss + ical_i,
            "ICaNa": icana_ss + icana_i,
            "ICaK": icak_ss + icak_i,
            "IKr": i_kr,
            "IKs": i_ks,
            "IK1": i_k1,
            "INaCa_i": inaca_i,
            "INaCa_ss": inaca_ss,
            "INaK": i_nak,
            "IKb": i_kb,
            "INab": i_nab,
            "ICab": i_cab,
            "IpCa": i_pca,
            "IClCa": i_clca,
            "IClb": i_clb,
            "Jrel": j_rel,
            "Jup": j_up,
        }
        return g, markov, deriv, currents

    def currents(self, state):
        """Dict of the ionic currents (µA/µF) and the SR fluxes Jrel, Jup (mM/ms) at ``state``."""
        return self._rates(state, 0.0, 1.0)[3]

    def step(self, state, i_stim, dt):
        """See :meth:`CellModel.step`: Rush–Larsen for the gates, RyR release fluxes and n_Ca fractions,
        the diagonal generalised Rush–Larsen step for the IKr Markov chain (projected back onto total
        occupancy 1), forward Euler for V, CaMK and the concentrations.
        """
        gates, markov, deriv, _ = self._rates(state, i_stim, dt)
        new = {}
        for k, (inf, factor) in gates.items():
            x = state[_INDEX[k]]
            new[k] = inf + (x - inf) * factor
        for k, (inflow, rate, factor) in markov.items():
            inf = inflow / rate
            new[k] = inf + (state[_INDEX[k]] - inf) * factor
        # The exact chain conserves probability; the diagonal step does not (it drifted ~1e-3 per
        # beat), so project back onto sum = 1.
        total = sum(new[k] for k in markov)
        for k in markov:
            new[k] = new[k] / total
        for k, dx in deriv.items():
            new[k] = state[_INDEX[k]] + dt * dx
        return torch.stack([new[k] for k in STATE_NAMES])
