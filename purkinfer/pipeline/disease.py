"""Conduction disease: the ventricular activation statistics clinicians read a bundle-branch block
by, and the comparison of conduction hypotheses (normal, LBBB, RBBB, ...) for one target."""

from __future__ import annotations

import numpy as np
import torch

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
        "lv_first_ms": lat[:, lv].min(1), "rv_first_ms": lat[:, rv].min(1),
        "lv_mean_ms": lat[:, lv].mean(1), "rv_mean_ms": lat[:, rv].mean(1),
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
            sim, _ = problem.simulate_full(posterior.theta[a:a + step])
            lats.append(sim.lat.detach().cpu())
    stats = activation_statistics(problem.heart, torch.cat(lats))
    w = posterior.weights.numpy()
    best = posterior.best_index()
    mean = {k: float(np.sum(w * v)) for k, v in stats.items()}
    std = {k: float(np.sqrt(np.sum(w * (v - mean[k]) ** 2))) for k, v in stats.items()}
    return {"best": {k: float(v[best]) for k, v in stats.items()}, "posterior_mean": mean,
            "posterior_std": std}


def compare_conduction(subject, configurations, recipe=None, *, target=None, seed=None,
                       out=None, stop: dict | None = None, progress: str = "auto") -> dict:
    """Infer ``target`` under each conduction configuration (names or TOMLs, e.g. ``["pk200",
    "lbbb", "rbbb"]``) with the same recipe and seed, and say which explains it best.

    The criterion is the median discrepancy of each final ABC population (the same discrepancy
    and target for every configuration, so the values are comparable; the median of the
    population is less noisy than its best particle). This is a discrepancy comparison, not a
    Bayes factor. Returns {"configurations": {name: {best_discrepancy, median_discrepancy,
    best_pcc, lv_rv_delay_ms, ...}}, "preferred": name}.
    """
    from pathlib import Path

    from .inference import infer

    rows = {}
    for spec in configurations:
        folder = None if out is None else Path(out) / str(Path(str(spec)).stem)
        result = infer(subject, recipe, spec, target=target, seed=seed, out=folder, stop=stop,
                       progress=progress)
        s = result.summary
        rows[s["conduction"]] = {
            "best_discrepancy": s["best_discrepancy"],
            "median_discrepancy": float(result.posterior.discrepancy.median()),
            "best_pcc": s["best_pcc"],
            "population_pcc_mean": s["population_pcc_mean"],
            "lv_rv_delay_ms": s["activation"]["posterior_mean"]["lv_rv_delay_ms"],
            "lv_rv_delay_std_ms": s["activation"]["posterior_std"]["lv_rv_delay_ms"],
            "best_lv_rv_delay_ms": s["activation"]["best"]["lv_rv_delay_ms"],
            "septal_breakthrough_ms": s["activation"]["best"]["septal_breakthrough_ms"],
            "best_roots": s["best_roots"],
        }
    preferred = min(rows, key=lambda k: rows[k]["median_discrepancy"])
    return {"configurations": rows, "preferred": preferred,
            "criterion": "lowest median discrepancy of the final population"}


def cli_compare(args) -> dict:
    """``purkinfer compare-conduction``: every input checked first; writes OUT/comparison.json."""
    import json

    from ..signals import ECG
    from ..subjects import load_subject
    from .outputs import output_folder, write_text
    from .recipes import load_conduction, load_recipe

    recipe = load_recipe(args.recipe)
    for spec in args.conduction:
        load_conduction(spec, recipe)
    target = ECG.from_csv(args.target_ecg) if args.target_ecg else None
    out = output_folder(args.out, finished="comparison.json")
    result = compare_conduction(load_subject(args.subject), args.conduction, recipe, target=target,
                                seed=args.seed, out=out, progress=args.progress)
    write_text(out / "comparison.json", json.dumps(result, indent=2) + "\n")
    return {"preferred": result["preferred"],
            "median_discrepancy": {k: v["median_discrepancy"] for k, v in result["configurations"].items()},
            "lv_rv_delay_ms": {k: v["lv_rv_delay_ms"] for k, v in result["configurations"].items()}}
