"""The fast endocardial layer, defined once for the Eikonal graph (:mod:`purkinfer.forward`) and
the Purkinje network's junctions (:mod:`purkinfer.conduction`).

The layer covers the endocardial nodes with ``ab < endo_ab_max`` (default 0.9); its *dense* region
(where the Eikonal's fast edges run at the dense speed and the PMJs lie closer together) is the
LV below ``ab <= 0.4`` and the RV below ``ab <= 0.2`` or on its free wall ``0.2 < rt < 0.5``;
the rest of the layer is sparse. ``ab``, ``rt`` are the ventricular coordinates (Cobiveco: ``ab``
apex 0 -> base 1, ``rt`` in [0, 1) periodic).
"""

from __future__ import annotations

import numpy as np


def dense_endocardium(ab: np.ndarray, rt: np.ndarray, lv: np.ndarray, rv: np.ndarray) -> np.ndarray:
    """(N,) bool: nodes of the masks ``lv`` / ``rv`` ((N,) bool) in the dense region (LV
    ``ab <= 0.4``; RV ``ab <= 0.2`` or ``0.2 < rt < 0.5``); ``ab``, ``rt`` (N,) coordinates."""
    ab, rt = np.asarray(ab), np.asarray(rt) % 1.0
    lv, rv = np.asarray(lv, bool), np.asarray(rv, bool)
    return (lv & (ab <= 0.4)) | (rv & ((ab <= 0.2) | ((rt > 0.2) & (rt < 0.5))))


def fast_layer(heart, endo_ab_max: float = 0.9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,) bool masks (LV fast layer, RV fast layer, dense region) of a heart: endocardial nodes with
    ``ab < endo_ab_max``; dense as in :func:`dense_endocardium`."""
    lv = heart.lv_endocardium & (heart.ab < endo_ab_max)
    rv = heart.rv_endocardium & (heart.ab < endo_ab_max)
    return lv, rv, dense_endocardium(heart.ab, heart.rt, lv, rv)
