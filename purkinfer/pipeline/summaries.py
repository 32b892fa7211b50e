"""Summaries of a ventricular activation that several jobs report (inference, conduction
disease, model choice): the activation statistics clinicians read a bundle-branch block by, per
particle and over a weighted population."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["SEPTUM_HALF_WIDTH", "SEPTUM_RT", "activation_statistics", "activation_summary"]

#: Cobiveco ``rt`` of the septum and the half-width (in rt) of the LV septal endocardium.
SEPTUM_RT, SEPTUM_HALF_WIDTH = 0.85, 0.15


def activation_statistics(heart, lat) -> dict:
    """Per-particle ventricular activation statistics from LAT (B, N) ms (the earliest root at 0).

    Returns (B,) arrays: ``lv_first_ms`` / ``rv_first_ms`` (first endocardial activation),
    ``lv_mean_ms`` / ``rv_mean_ms`` (mean endocardial LAT), ``lv_rv_delay_ms`` (mean LV minus mean
    RV endocardial LAT: large and positive in LBBB), ``septal_breakthrough_ms`` (first activation
    of the LV septal endocardium, ``rt`` within ``SEPTUM_HALF_WIDTH`` of ``SEPTUM_RT``).
    """
    lat = torch.as_tensor(lat).detach().to(torch.float64).cpu().numpy()
    lat = lat.reshape(-1, heart.n_nodes)
    lv, rv = np.asarray(heart.lv_endocardium), np.asarray(heart.rv_endocardium)
    rt = np.asarray(heart.rt)
    septal = lv & (np.abs((rt - SEPTUM_RT + 0.5) % 1.0 - 0.5) <= SEPTUM_HALF_WIDTH)
    out = {
        "lv_first_ms": lat[:, lv].min(1),
        "rv_first_ms": lat[:, rv].min(1),
        "lv_mean_ms": lat[:, lv].mean(1),
        "rv_mean_ms": lat[:, rv].mean(1),
        "septal_breakthrough_ms": lat[:, septal].min(1) if septal.any() else np.full(len(lat), np.nan),
    }
    out["lv_rv_delay_ms"] = out["lv_mean_ms"] - out["rv_mean_ms"]
    return out


def activation_summary(problem, posterior) -> dict:
    """``activation_statistics`` of the best particle and the weighted posterior mean ± std
    (JSON-ready): {"best": {...}, "posterior_mean": {...}, "posterior_std": {...}}."""
    lats = []
    step = problem.batch_size or posterior.n_particles
    with torch.no_grad():
        for a in range(0, posterior.n_particles, step):
            sim, _ = problem.simulate_full(posterior.theta[a : a + step])
            lats.append(sim.lat.detach().cpu())
    stats = activation_statistics(problem.heart, torch.cat(lats))
    w = posterior.weights.numpy()
    best = posterior.best_index()
    mean = {k: float(np.sum(w * v)) for k, v in stats.items()}
    std = {k: float(np.sqrt(np.sum(w * (v - mean[k]) ** 2))) for k, v in stats.items()}
    return {"best": {k: float(v[best]) for k, v in stats.items()}, "posterior_mean": mean, "posterior_std": std}
