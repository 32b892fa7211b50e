"""Figures of a twin: ``ecg_overlay.png`` (paper Fig. 5 bottom), ``lat_maps.png`` (Fig. 4A) and
``pcc_qrs.png`` (Fig. 6). ``results``: configuration name -> :class:`~.result.ConfigurationResult`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..outputs import atomic


def write_figures(out: Path, name: str, heart, clinical, eikonal, eikonal_lat: np.ndarray, results: dict) -> None:
    """The three figures into ``out``, each written atomically. ``clinical`` / ``eikonal``: the
    normalised clinical and Eikonal QRS (ECG); ``eikonal_lat`` (N,) ms on ``heart``'s nodes."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic(out / "ecg_overlay.png") as tmp:
        plot_overlay(tmp, name, clinical, eikonal, results)
    with atomic(out / "lat_maps.png") as tmp:
        plot_lat_maps(tmp, heart, eikonal_lat, results)
    with atomic(out / "pcc_qrs.png") as tmp:
        plot_bars(tmp, name, results)


def plot_overlay(path, name: str, clinical, eikonal, results: dict) -> None:
    """Lead-by-lead overlay: clinical, Eikonal and each monodomain configuration (normalised)."""
    from ...plotting import plot_ecgs

    ecgs = [clinical, eikonal]
    labels = ["clinical", "Eikonal"]
    for config, r in results.items():
        ecgs.append(r.ecg)
        labels.append(f"monodomain {config} (PCC {r.pcc:.2f})")
    plot_ecgs(ecgs, labels, Path(str(path)), title=f"{name}: twin QRS against the clinical one")


def plot_lat_maps(path, heart, eikonal_lat: np.ndarray, results: dict) -> None:
    """Endocardial LAT (rt, ab) per ventricle: the Eikonal and each monodomain configuration."""
    from matplotlib.figure import Figure

    h = heart
    rows = [("Eikonal", eikonal_lat)] + [(f"monodomain {n}", r.lat) for n, r in results.items()]
    vmax = max(float(np.nanmax(np.where(np.isfinite(v), v, np.nan))) for _, v in rows)
    fig = Figure(figsize=(10, 3.2 * len(rows)))
    axes = fig.subplots(len(rows), 2, squeeze=False, sharex=True, sharey=True)
    sc = None
    for i, (label, lat) in enumerate(rows):
        for j, (mask, vent) in enumerate(((h.lv_endocardium, "LV"), (h.rv_endocardium, "RV"))):
            m = np.asarray(mask) & np.isfinite(lat)
            ax = axes[i, j]
            sc = ax.scatter(np.asarray(h.rt)[m], np.asarray(h.ab)[m], c=lat[m], s=5, cmap="jet", vmin=0, vmax=vmax)
            ax.set_title(f"{label}: {vent} endocardium", fontsize=10)
            if j == 0:
                ax.set_ylabel("ab (apex 0, base 1)")
    for ax in axes[-1]:
        ax.set_xlabel("rt")
    fig.colorbar(sc, ax=axes.ravel().tolist(), label="activation time (ms)")
    fig.savefig(path, dpi=110)


def plot_bars(path, name: str, results: dict) -> None:
    """PCC against the clinical QRS and QRS-duration difference per configuration (paper Fig. 6)."""
    from matplotlib.figure import Figure

    from ...plotting import wrap_title

    names = list(results)
    pcc = [results[n].pcc for n in names]
    dq = [results[n].qrs_duration_ms - results[n].qrs_duration_clinical_ms for n in names]
    fig = Figure(figsize=(8, 3.5))
    a, b = fig.subplots(1, 2)
    a.bar(names, pcc, color="tab:blue")
    a.set_ylim(min(0.0, min(pcc)), 1.0)
    a.axhline(0.7, color="0.5", ls="--", lw=0.8)
    a.set_ylabel("PCC against clinical (lead mean)")
    b.bar(names, dq, color="tab:orange")
    b.axhline(0.0, color="0.5", lw=0.8)
    b.set_ylabel("QRS duration − clinical (ms)")
    fig.suptitle(wrap_title(f"{name}: monodomain twin per conduction system", fig.get_figwidth(), 12))
    fig.tight_layout()
    fig.savefig(path, dpi=110)


__all__ = ["plot_bars", "plot_lat_maps", "plot_overlay", "write_figures"]
