"""Lead algebra: the standard leads as combinations of electrode potentials, stated once.

Einthoven: I = LA - RA, II = LL - RA, III = LL - LA. Goldberger: aVR = RA - (LA + LL)/2,
aVL = LA - (RA + LL)/2, aVF = LL - (RA + LA)/2. Precordial: Vi - WCT, WCT = (RA + LA + LL)/3.
Every limb lead is then a·I + b·II with a, b its LA and LL coefficients (the coefficients of a
limb lead sum to zero), which is how at most 8 leads (I, II, V1-V6) need simulating.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import ECGError, where
from .ecg import ECG, LIMB_LEADS, PRECORDIAL_LEADS, canonical_lead

__all__ = ["LIMB_COMBINATIONS", "complete_limb_leads", "electrodes_for_leads", "lead_basis", "lead_matrix"]

LIMB_ELECTRODES = ("RA", "LA", "LL")
#: Limb lead -> electrode coefficients (Einthoven and Goldberger).
LIMB_COMBINATIONS = {
    "I": {"LA": 1.0, "RA": -1.0},
    "II": {"LL": 1.0, "RA": -1.0},
    "III": {"LL": 1.0, "LA": -1.0},
    "aVR": {"RA": 1.0, "LA": -0.5, "LL": -0.5},
    "aVL": {"LA": 1.0, "RA": -0.5, "LL": -0.5},
    "aVF": {"LL": 1.0, "RA": -0.5, "LA": -0.5},
}


def _in_i_ii(name: str) -> tuple[float, float]:
    """(a, b) with limb lead ``name`` = a·I + b·II."""
    c = LIMB_COMBINATIONS[name]
    return c.get("LA", 0.0), c.get("LL", 0.0)


def electrodes_for_leads(leads: Sequence[str]) -> tuple[str, ...]:
    """The electrodes (subset of RA, LA, LL, V1..V6, in that order) the leads need."""
    leads = [canonical_lead(name) for name in leads]
    need = set(LIMB_ELECTRODES)  # every lead needs RA/LA/LL (Wilson terminal or limb pairs)
    need.update(name for name in leads if name in PRECORDIAL_LEADS)
    return tuple(name for name in (*LIMB_ELECTRODES, *PRECORDIAL_LEADS) if name in need)


def lead_matrix(leads: Sequence[str], electrodes: Sequence[str]) -> np.ndarray:
    """(L, E) matrix mapping electrode potentials to leads (module docstring)."""
    leads = [canonical_lead(name) for name in leads]
    col = {name: i for i, name in enumerate(electrodes)}
    missing = [name for name in electrodes_for_leads(leads) if name not in col]
    if missing:
        raise ECGError(f"{where(None, 'electrodes')}: leads {leads} need electrodes {missing}")
    m = np.zeros((len(leads), len(electrodes)))
    for i, name in enumerate(leads):
        if name in LIMB_COMBINATIONS:
            for el, c in LIMB_COMBINATIONS[name].items():
                m[i, col[el]] += c
        else:
            m[i, col[name]] += 1.0
            for el in LIMB_ELECTRODES:
                m[i, col[el]] -= 1.0 / 3.0
    return m


def lead_basis(leads: Sequence[str]) -> tuple[tuple[str, ...], np.ndarray]:
    """Smallest set of leads to simulate and the (L, K) matrix expanding it to ``leads``.

    Limb leads are combinations of I and II, so at most 8 leads (I, II, V1-V6) are ever binned.
    """
    leads = [canonical_lead(name) for name in leads]
    limb = [name for name in leads if name in LIMB_LEADS]
    basis = ("I", "II") if len(limb) > 2 or (limb and set(limb) - {"I", "II"}) else tuple(limb)
    basis = tuple(basis) + tuple(name for name in leads if name in PRECORDIAL_LEADS)
    x = np.zeros((len(leads), len(basis)))
    for i, name in enumerate(leads):
        if name in basis:
            x[i, basis.index(name)] = 1.0
        else:
            ci, cii = _in_i_ii(name)
            x[i, basis.index("I")] += ci
            x[i, basis.index("II")] += cii
    return basis, x


def complete_limb_leads(ecg: ECG) -> ECG:
    """The ECG with the limb leads it lacks (III, aVR, aVL, aVF, and I or II) derived from two it
    has (Einthoven and Goldberger relations), in standard order followed by its other leads."""
    have = {name: ecg.data[:, i] for i, name in enumerate(ecg.leads)}
    limb = [name for name in LIMB_LEADS if name in have]
    if len(limb) == len(LIMB_LEADS) or len(limb) < 2:
        return ecg
    # express the two leads we have in the (I, II) basis and invert that 2x2 system
    _, basis_of = lead_basis(LIMB_LEADS)
    a, b = limb[:2]
    m = basis_of[[LIMB_LEADS.index(a), LIMB_LEADS.index(b)]]
    if abs(np.linalg.det(m)) < 1e-12:
        return ecg
    inv = np.linalg.inv(m)
    lead_i = inv[0, 0] * have[a] + inv[0, 1] * have[b]
    lead_ii = inv[1, 0] * have[a] + inv[1, 1] * have[b]
    out, names = [], []
    for k, name in enumerate(LIMB_LEADS):
        out.append(have[name] if name in have else basis_of[k, 0] * lead_i + basis_of[k, 1] * lead_ii)
        names.append(name)
    for name in ecg.leads:
        if name not in LIMB_LEADS:
            out.append(have[name])
            names.append(name)
    if hasattr(ecg.data, "detach"):  # torch data stays torch (and on its device)
        import torch

        stack = torch.stack(out, 1)
    else:
        stack = np.stack(out, 1)
    return ECG(stack, tuple(names), ecg.sampling_hz, ecg.source)
