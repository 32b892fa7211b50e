"""Files and figures of a twin (``purkinfer twin --out DIR``).

Per configuration ``C`` (``roots``, ``minimal``, ``full``): ``C/ecg.csv`` (monodomain QRS,
normalised as in the inference), ``C/result.json`` (its metrics; written last, so its presence
means the configuration is finished and ``--resume`` skips it), ``C/lat.npz`` (tissue LAT on the
heart's nodes and Purkinje LAT, ms), ``C/pmj_delays.csv`` (networks), ``activation_C.vtu`` (heart
mesh with ``lat_monodomain``, ``lat_eikonal`` and their difference) and ``network_C.vtp`` (the
resampled network with its monodomain ``lat``). Twin-wide: ``summary.json``, ``ecg_clinical.csv``
and ``ecg_eikonal.csv`` (normalised), and the figures ``ecg_overlay.png`` (paper Fig. 5 bottom),
``lat_maps.png`` (Fig. 4A) and ``pcc_qrs.png`` (Fig. 6). While a configuration's endocardial-factor
search runs, ``C/search/`` holds its finished runs (``k<factor>.npz``) and the running one's
checkpoint (``k<factor>.ckpt``); it is removed once the configuration is written.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from ..signals import ECG
from .outputs import atomic, write_text


def _json(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _clean(x):
    """JSON-safe copy: non-finite floats become None."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def _ecg_csv(path: Path, ecg: ECG) -> None:
    with atomic(path) as tmp:
        ecg.to_csv(tmp)


def write_configuration(twin, result, best: dict) -> None:
    """Everything of one finished configuration (see the module docstring)."""
    from ..geometry.vtk_io import write_vtu
    from ..monodomain.outputs import write_purkinje_vtp

    out, name = twin.out, result.name
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    _ecg_csv(folder / "ecg.csv", result.ecg)
    with atomic(folder / "lat.npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, lat=result.lat, purkinje_lat=np.zeros(0) if result.purkinje_lat is None else result.purkinje_lat)
    eik = twin.eikonal["lat"]
    with atomic(out / f"activation_{name}.vtu") as tmp:
        write_vtu(Path(str(tmp)), twin.heart.nodes, twin.heart.tetrahedra,
                  {"lat_monodomain": np.where(np.isfinite(result.lat), result.lat, -1.0),
                   "lat_eikonal": eik, "lat_difference": np.where(np.isfinite(result.lat), result.lat - eik, 0.0)})
    if result.domain is not None:
        plat = result.purkinje_lat - best["onset_ms"]
        write_purkinje_vtp(out / f"network_{name}.vtp", result.domain, np.where(np.isfinite(plat), plat, -1.0))
    pmj = best["pmj"]
    if pmj is not None:
        with atomic(folder / "pmj_delays.csv") as tmp, open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            keys = ["terminal", "purkinje_lat", "upstream_lat", "tissue_lat", "delay", "direction"]
            w.writerow([k if k in ("terminal", "direction") else f"{k}_ms" for k in keys])
            w.writerows(zip(*(pmj[k] for k in keys)))
    write_text(folder / "result.json", json.dumps(_clean(result.metrics), indent=2, default=_json) + "\n")


_RUN_SCALARS = ("factor", "rv_ratio", "qrs_duration_ms", "activated_fraction", "onset_ms", "wall_time_s", "steps")
_PMJ_KEYS = ("terminal", "purkinje_lat", "upstream_lat", "tissue_lat", "first_tissue_lat", "delay", "direction",
             "blocked")


def write_run(path: Path, run: dict) -> None:
    """One finished search run (:meth:`Twin._simulate`'s dict, less its domain) as ``path`` (.npz);
    Vm frames in float32."""
    arrays = {k: np.asarray(run[k]) for k in _RUN_SCALARS}
    arrays.update(tissue_lat=run["tissue_lat"], frames=np.asarray(run["frames"], np.float32),
                  frame_times=run["frame_times"])
    if run["purkinje_lat"] is not None:
        arrays["purkinje_lat"] = run["purkinje_lat"]
    if run["pmj"] is not None:
        arrays.update({f"pmj_{k}": np.asarray(run["pmj"][k]) for k in _PMJ_KEYS})
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def read_run(path: Path) -> dict:
    """The dict :func:`write_run` wrote (``domain`` left for the caller)."""
    with np.load(path) as z:
        run = {k: z[k].item() for k in _RUN_SCALARS if k != "rv_ratio"}
        run["rv_ratio"] = z["rv_ratio"].item() if "rv_ratio" in z else 1.0  # runs from before the balance
        run.update(tissue_lat=z["tissue_lat"], frames=z["frames"].astype(np.float64), frame_times=z["frame_times"],
                   purkinje_lat=z.get("purkinje_lat"),
                   pmj={k: z[f"pmj_{k}"] for k in _PMJ_KEYS} if "pmj_delay" in z else None)
    return run


def read_configuration(twin, name: str):
    """The finished configuration ``name`` from ``twin.out`` (None if it is not finished)."""
    from .twin import ConfigurationResult

    folder = twin.out / name
    if not (folder / "result.json").is_file():
        return None
    metrics = json.loads((folder / "result.json").read_text())
    with np.load(folder / "lat.npz") as z:
        lat, plat = z["lat"], z["purkinje_lat"]
    return ConfigurationResult(name, metrics, ECG.from_csv(folder / "ecg.csv"), lat, plat if plat.size else None)


def write_summary(twin, summary: dict) -> None:
    out = twin.out
    out.mkdir(parents=True, exist_ok=True)
    _ecg_csv(out / "ecg_clinical.csv", twin.simulator.target)
    eik = twin.eikonal["ecg"]
    _ecg_csv(out / "ecg_eikonal.csv", ECG(eik.data[:, :, :twin.eikonal["length"]], eik.leads, eik.sampling_hz, "eikonal"))
    if twin.results:
        with atomic(out / "ecg_overlay.png") as tmp:
            plot_overlay(twin, tmp)
        with atomic(out / "lat_maps.png") as tmp:
            plot_lat_maps(twin, tmp)
        with atomic(out / "pcc_qrs.png") as tmp:
            plot_bars(twin, tmp)
    write_text(out / "summary.json", json.dumps(_clean(summary), indent=2, default=_json) + "\n")


def plot_overlay(twin, path) -> None:
    """12-lead overlay: clinical, Eikonal and each monodomain configuration (normalised)."""
    from ..plotting import plot_ecgs

    eik = twin.eikonal["ecg"]
    ecgs = [twin.simulator.target, ECG(eik.data[:, :, :twin.eikonal["length"]], eik.leads, eik.sampling_hz)]
    labels = ["clinical", "Eikonal"]
    for name, r in twin.results.items():
        ecgs.append(r.ecg)
        labels.append(f"monodomain {name} (PCC {r.metrics['pcc_clinical']:.2f})")
    plot_ecgs(ecgs, labels, Path(str(path)), title=f"{twin.name}: twin QRS against the clinical one")


def plot_lat_maps(twin, path) -> None:
    """Endocardial LAT (rt, ab) per ventricle: the Eikonal and each monodomain configuration."""
    from matplotlib.figure import Figure

    h = twin.heart
    rows = [("Eikonal", twin.eikonal["lat"])] + [(f"monodomain {n}", r.lat) for n, r in twin.results.items()]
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


def plot_bars(twin, path) -> None:
    """PCC against the clinical QRS and QRS-duration difference per configuration (paper Fig. 6)."""
    from matplotlib.figure import Figure

    names = list(twin.results)
    pcc = [twin.results[n].metrics["pcc_clinical"] for n in names]
    dq = [twin.results[n].metrics["qrs_duration_ms"] - twin.results[n].metrics["qrs_duration_clinical_ms"]
          for n in names]
    fig = Figure(figsize=(8, 3.5))
    a, b = fig.subplots(1, 2)
    a.bar(names, pcc, color="tab:blue")
    a.set_ylim(min(0.0, min(pcc)), 1.0)
    a.axhline(0.7, color="0.5", ls="--", lw=0.8)
    a.set_ylabel("PCC against clinical (lead mean)")
    b.bar(names, dq, color="tab:orange")
    b.axhline(0.0, color="0.5", lw=0.8)
    b.set_ylabel("QRS duration − clinical (ms)")
    fig.suptitle(f"{twin.name}: monodomain twin per conduction system")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
