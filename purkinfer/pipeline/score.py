"""``purkinfer score``: an inference (and its twin) scored against the virtual patient it was run on.

Definitions (the :doc:`virtual-patients guide </guides/virtual-patients>` repeats them):

* **Offset removal**: the virtual patient's LAT starts at its first tissue activation, a
  particle's at its earliest root time; the one unknown offset between them is removed by
  shifting the inferred LAT by the median of (inferred − true) over the nodes activated in both,
  the shift that minimises the mean absolute error. Errors are then ``|inferred − shift − true|``
  per node: their mean (``mae_ms``) and 90th percentile (``p90_ms``) over all nodes and per
  region (:func:`regions`), with the one shift of all nodes.
* **Posterior mean** LAT: the weight-averaged LAT map of the population's particles.
* **Breakthrough distances**: from each true breakthrough site (``truth.json``) to the nearest
  root of the best particle and from each of its roots to the nearest true site (Euclidean, mm).
* **QRS PCC**: per lead over the virtual patient's QRS (its first ``qrs_duration_ms`` + 1 samples
  at 1 kHz, from ``ecg.csv`` as the inference saw it, and from ``ecg_clean.csv``), the particle's
  raw pseudo-ECG taken from its first activation; lead-averaged. ``population`` is the weighted
  mean over the particles.
* **Calibration**: the fraction of nodes whose true LAT, put on the posterior's clock by the
  posterior mean's shift, lies inside the posterior predictive's central 50 % and 90 % intervals
  (weighted quantiles of the particles' LAT, :func:`~.predict.weighted_quantiles`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError, InputFileError, where
from ..signals import ECG
from .summaries import SEPTUM_HALF_WIDTH, SEPTUM_RT

#: tm at or below which a node on the mesh's boundary counts as epicardial.
EPICARDIAL_TM = 0.1
#: The regions of :func:`regions`, in the order the score lists them.
REGIONS = ("lv_endocardium", "rv_endocardium", "septum", "epicardium")


def _boundary_nodes(heart) -> np.ndarray | None:
    """(N,) bool: the nodes of the boundary surface (None for a node cloud)."""
    if heart.tetrahedra is None:
        return None
    from ..geometry.coordinates import boundary_faces

    out = np.zeros(heart.n_nodes, bool)
    out[boundary_faces(np.asarray(heart.nodes), np.asarray(heart.tetrahedra)).ravel()] = True
    return out


def regions(heart) -> dict:
    """(N,) bool masks of the scored regions: ``lv_endocardium`` and ``rv_endocardium`` (the
    heart's masks); ``septum`` (LV-side wall nodes, ``tv`` < 0.5, off the endocardium, with ``rt``
    within ``SEPTUM_HALF_WIDTH`` of ``SEPTUM_RT``: the septal wall); ``epicardium`` (boundary
    nodes off the endocardium with ``tm`` ≤ :data:`EPICARDIAL_TM`, outside the septal band; a node
    cloud: every node so placed)."""
    lv, rv = np.asarray(heart.lv_endocardium, bool), np.asarray(heart.rv_endocardium, bool)
    endo = lv | rv
    rt, tv, tm = np.asarray(heart.rt), np.asarray(heart.tv), np.asarray(heart.tm)
    band = np.abs((rt - SEPTUM_RT + 0.5) % 1.0 - 0.5) <= SEPTUM_HALF_WIDTH
    septum = (tv < 0.5) & band & ~endo
    boundary = _boundary_nodes(heart)
    epi = (tm <= EPICARDIAL_TM) & ~endo & ~(band & (tv < 0.5))
    if boundary is not None:
        epi &= boundary
    return {"lv_endocardium": lv, "rv_endocardium": rv, "septum": septum, "epicardium": epi}


def activation_error(true_lat, lat, masks: dict | None = None) -> dict:
    """Error of the LAT map ``lat`` (N,) ms against ``true_lat`` (N,) ms after the median shift
    (module docstring): ``{"shift_ms", "mae_ms", "p90_ms", "nodes", "regions": {name: {"mae_ms",
    "p90_ms", "nodes"}}}`` over the nodes finite in both (``masks``: name -> (N,) bool)."""
    true_lat, lat = np.asarray(true_lat, np.float64), np.asarray(lat, np.float64)
    ok = np.isfinite(true_lat) & np.isfinite(lat)
    if not ok.any():
        raise ConfigError(f"{where('score', 'lat')}: no node is activated in both the truth and the inference")
    shift = float(np.median(lat[ok] - true_lat[ok]))
    err = np.abs(lat - shift - true_lat)

    def stats(m):
        m = m & ok
        if not m.any():
            return {"mae_ms": None, "p90_ms": None, "nodes": 0}
        return {"mae_ms": float(err[m].mean()), "p90_ms": float(np.percentile(err[m], 90)), "nodes": int(m.sum())}

    out = {"shift_ms": shift, **stats(np.ones_like(ok))}
    out["regions"] = {name: stats(np.asarray(m, bool)) for name, m in (masks or {}).items()}
    return out


def _nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a),) Euclidean distance from each point of ``a`` to the nearest of ``b`` (mm)."""
    if len(a) == 0 or len(b) == 0:
        return np.full(len(a), np.nan)
    return np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(1)


def breakthrough_distances(sites_mm, roots_mm) -> dict:
    """Distances (mm) between true breakthrough sites (S, 3) and inferred roots (R, 3), both
    ways: ``site_to_root`` and ``root_to_site``, each with its ``median``, ``mean``, ``max`` and
    the per-point values."""

    def summary(d):
        return {
            "median": float(np.median(d)) if d.size else None,
            "mean": float(d.mean()) if d.size else None,
            "max": float(d.max()) if d.size else None,
            "values": d.tolist(),
        }

    a, b = np.asarray(sites_mm, float).reshape(-1, 3), np.asarray(roots_mm, float).reshape(-1, 3)
    return {"site_to_root": summary(_nearest(a, b)), "root_to_site": summary(_nearest(b, a))}


def qrs_pcc(ecg: np.ndarray, onsets, target: np.ndarray) -> np.ndarray:
    """(K,) lead-averaged PCC of particle ECGs ``ecg`` (K, L, T) at 1 kHz, each from its sample
    ``onsets[k]``, against ``target`` (L, n) over its n samples (a constant lead counts 0)."""
    n = target.shape[1]
    out = np.empty(len(ecg))
    t = target - target.mean(1, keepdims=True)
    for k in range(len(ecg)):
        x = ecg[k, :, int(onsets[k]) : int(onsets[k]) + n]
        if x.shape[1] < n:  # a particle whose window ends early: it stays at its last value
            x = np.concatenate([x, np.repeat(x[:, -1:], n - x.shape[1], 1)], 1)
        x = x - x.mean(1, keepdims=True)
        den = np.sqrt((x**2).sum(1) * (t**2).sum(1))
        out[k] = float(np.mean(np.divide((x * t).sum(1), den, out=np.zeros(len(den)), where=den > 0)))
    return out


def _read_truth(folder: Path) -> tuple[dict, np.ndarray]:
    """(truth.json, LAT (N,) ms with nan where not activated) of a virtual-patient folder."""
    import meshio

    path = folder / "truth.json"
    if not path.is_file():
        raise InputFileError(
            f"{where(str(folder), '--truth')}: no truth.json: not a virtual patient (purkinfer synthesize writes one)"
        )
    truth = json.loads(path.read_text())
    if truth.get("kind") != "virtual_patient":
        raise InputFileError(f"{where(str(path), 'kind')}: expected 'virtual_patient', got {truth.get('kind')!r}")
    lat = np.asarray(meshio.read(folder / "truth_lat.vtu").point_data["lat"], np.float64)
    return truth, np.where(lat < 0, np.nan, lat)


def _qrs_target(path: Path, qrs_ms: float) -> ECG:
    """The virtual patient's QRS from ``path`` at 1 kHz: its first ``qrs_ms`` + 1 samples."""
    from ..signals.resample import resample_ecg

    ecg = ECG.from_csv(path)
    if abs(ecg.sampling_hz - 1000.0) > 1e-6:
        ecg = resample_ecg(ecg, 1000.0)
    n = int(min(round(qrs_ms) + 1, ecg.samples))
    return ECG(np.asarray(ecg.data, np.float64)[:, :, :n], ecg.leads, 1000.0, str(path))


def _twin_scores(folder: Path, true_lat, masks, qrs: dict) -> dict:
    """Each finished configuration of the twin in ``folder`` against the truth."""
    out = {}
    for config in ("roots", "minimal", "full"):
        c = folder / config
        if not (c / "result.json").is_file():
            continue
        with np.load(c / "lat.npz") as z:
            lat = np.asarray(z["lat"], np.float64)
        if lat.shape != true_lat.shape:
            raise InputFileError(f"{where(str(c / 'lat.npz'), 'lat')}: {lat.shape[0]} nodes, the truth has {true_lat.shape[0]}")
        ecg = ECG.from_csv(c / "ecg.csv")
        row = {"activation": activation_error(true_lat, lat, masks)}
        for name, target in qrs.items():
            common = [lead for lead in target.leads if lead in ecg.leads]
            t = np.asarray(target.data)[0][[target.leads.index(x) for x in common]]
            e = np.asarray(ecg.data, np.float64)[:, [ecg.leads.index(x) for x in common]]
            row[f"pcc_{name}"] = float(qrs_pcc(e, [0], t)[0])
        out[config] = row
    if not out:
        raise InputFileError(
            f"{where(str(folder), '--twin')}: no finished configuration (roots/, minimal/, full/ with result.json)"
        )
    return out


def score(truth, posterior, *, out, twin=None, subject=None) -> dict:
    """Score the inference folder ``posterior`` against the virtual patient folder ``truth``.

    Args:
        truth: a folder written by :func:`~.virtual_patient.synthesize`.
        posterior: an inference output folder (``posterior.npz``) run on that virtual patient.
        out: the output folder: ``score.json`` and ``score.png``.
        twin: a ``purkinfer twin`` folder of the inference (optional): its configurations' ECG
            and LAT against the truth.
        subject: the subject the virtual patient was made on (default: the one ``truth.json``
            names).

    Returns:
        The score (module docstring): ``activation`` (``best``, ``posterior_mean``),
        ``breakthrough``, ``speeds``, ``qrs_pcc``, ``calibration``, ``twin`` (with ``--twin``).
    """
    from ..forward import Simulator
    from ..forward.activation import SPEED_NAMES, batch
    from ..infer import Posterior
    from ..subjects import load_subject
    from .outputs import output_folder, write_json
    from .predict import activations, weighted_quantiles

    start = time.perf_counter()
    truth_dir, inf_dir = Path(truth), Path(posterior)
    meta, true_lat = _read_truth(truth_dir)
    post = Posterior.load(inf_dir)
    if post.candidate_nodes is None:
        raise InputFileError(
            f"{where(str(inf_dir), 'posterior.npz')}: the posterior has no candidate nodes: not a heart inference"
        )
    if twin is not None and not Path(twin).is_dir():
        raise InputFileError(f"{where(str(twin), '--twin')}: not a folder")
    out = output_folder(out, finished="score.json")
    heart = load_subject(subject or meta.get("subject_spec") or meta["subject"]).heart
    if heart.n_nodes != true_lat.shape[0]:
        raise InputFileError(
            f"{where(str(truth_dir / 'truth_lat.vtu'), 'lat')}: {true_lat.shape[0]} nodes, "
            f"the subject's heart has {heart.n_nodes}"
        )
    masks = regions(heart)
    qrs = {"ecg": _qrs_target(truth_dir / "ecg.csv", meta["qrs_duration_ms"])}
    if (truth_dir / "ecg_clean.csv").is_file():
        qrs["ecg_clean"] = _qrs_target(truth_dir / "ecg_clean.csv", meta["qrs_duration_ms"])
    leads = qrs["ecg"].leads

    acts = activations(post, np.arange(post.n_particles))
    window = float(meta["qrs_duration_ms"]) + 300.0
    sim = Simulator(heart, leads, normalise=False, duration_ms=window)
    lats, ecgs = [], []
    for a in range(0, len(acts), 256):
        run = sim.simulate(*batch(acts[a : a + 256]))
        lats.append(run.lat.detach().numpy().astype(np.float64))
        ecgs.append(run.ecg.data.detach().numpy().astype(np.float64))
    lat, ecg = np.concatenate(lats), np.concatenate(ecgs)
    lat = np.where(np.isfinite(lat), lat, np.nan)
    w = post.weights.numpy().astype(np.float64)
    w = w / w.sum()
    best = post.best_index()
    mean_lat = np.nansum(w[:, None] * lat, 0) / np.sum(w[:, None] * np.isfinite(lat), 0)

    act_best = activation_error(true_lat, lat[best], masks)
    act_mean = activation_error(true_lat, mean_lat, masks)

    sites = np.asarray([s["position_mm"] for s in meta.get("breakthrough_sites", [])], float).reshape(-1, 3)
    roots_mm = np.asarray(heart.nodes)[post.root_nodes_of(best)]
    bt = breakthrough_distances(sites, roots_mm)

    q = post.quantiles([0.05, 0.5, 0.95])
    mean = post.mean()
    speeds = {}
    for name in SPEED_NAMES:
        row = {"best": float(acts[best].speeds[name])}
        if name in q:
            row.update(mean=float(mean[name]), q05=float(q[name][0]), q95=float(q[name][2]))
        if name in meta.get("measured_velocities", {}):
            m = meta["measured_velocities"][name]
            row["measured"] = m
            row["best_relative_error"] = None if m is None or not math.isfinite(m) else row["best"] / m - 1.0
        if name in meta["activation"]["speeds"]:
            row["requested"] = float(meta["activation"]["speeds"][name])
        speeds[name] = row

    onsets = np.round(np.nanmin(lat, 1) * sim.sampling_hz / 1000.0).astype(int)
    pcc = {}
    for name, target in qrs.items():
        p = qrs_pcc(ecg, onsets, np.asarray(target.data)[0])
        pcc[name] = {"best": float(p[best]), "population": float((w * p).sum()), "population_min": float(p.min())}

    shift = act_mean["shift_ms"]
    on_clock = true_lat + shift
    ok = np.isfinite(on_clock) & np.isfinite(lat).all(0)
    bounds = weighted_quantiles(lat[:, ok], [0.05, 0.25, 0.75, 0.95], w)
    t = on_clock[ok]
    cal = {
        "coverage_50": float(np.mean((t >= bounds[1]) & (t <= bounds[2]))),
        "coverage_90": float(np.mean((t >= bounds[0]) & (t <= bounds[3]))),
        "nodes": int(ok.sum()),
        "width_50_ms_median": float(np.median(bounds[2] - bounds[1])),
        "width_90_ms_median": float(np.median(bounds[3] - bounds[0])),
    }
    result = {
        "truth": str(truth_dir),
        "posterior": str(inf_dir),
        "subject": meta["subject"],
        "model": meta.get("model"),
        "particles": int(post.n_particles),
        "ess": float(post.ess()),
        "best_particle": int(best),
        "activation": {"best": act_best, "posterior_mean": act_mean},
        "breakthrough": {"sites": len(sites), "best_roots": len(roots_mm), **bt},
        "speeds": speeds,
        "qrs_pcc": pcc,
        "calibration": cal,
        "offset_method": "median of (inferred - true) LAT over the nodes activated in both",
    }
    if twin is not None:
        result["twin"] = _twin_scores(Path(twin), true_lat, masks, qrs)
    result["wall_time_s"] = time.perf_counter() - start
    write_json(out / "score.json", result)
    _figure(
        out / "score.png",
        true_lat,
        lat[best] - act_best["shift_ms"],
        mean_lat - shift,
        result,
        qrs["ecg"],
        ecg[best],
        onsets[best],
    )
    from .report import report_after_job

    report_after_job(out)  # the score is written; a report error is a warning
    return result


def _figure(path: Path, true_lat, best_lat, mean_lat, result: dict, target: ECG, best_ecg, onset: int) -> None:
    """``score.png``: true against inferred LAT, regional errors, coverage and the QRS overlay."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 8))
    axes = fig.subplots(2, 2)
    ax = axes[0, 0]
    ok = np.isfinite(true_lat)
    ax.scatter(true_lat[ok], best_lat[ok], s=3, alpha=0.4, label="best particle")
    ax.scatter(true_lat[ok], mean_lat[ok], s=3, alpha=0.4, label="posterior mean")
    lim = [0.0, float(np.nanmax(true_lat))]
    ax.plot(lim, lim, "k--", lw=0.8)
    ax.set_xlabel("true LAT (ms)")
    ax.set_ylabel("inferred LAT, offset removed (ms)")
    ax.legend(fontsize=8, frameon=False)
    ax = axes[0, 1]
    names = ["all", *REGIONS]
    for j, key in enumerate(("best", "posterior_mean")):
        a = result["activation"][key]
        vals = [a["mae_ms"]] + [a["regions"][r]["mae_ms"] or 0.0 for r in REGIONS]
        ax.bar(np.arange(len(names)) + 0.4 * j, vals, 0.4, label=key.replace("_", " "))
    ax.set_xticks(np.arange(len(names)) + 0.2, [n.replace("_", "\n") for n in names], fontsize=8)
    ax.set_ylabel("mean |LAT error| (ms)")
    ax.legend(fontsize=8, frameon=False)
    ax = axes[1, 0]
    cal = result["calibration"]
    ax.bar([0, 1], [cal["coverage_50"], cal["coverage_90"]], 0.5, color="tab:green")
    ax.plot([-0.25, 0.25], [0.5, 0.5], "k-")
    ax.plot([0.75, 1.25], [0.9, 0.9], "k-")
    ax.set_xticks([0, 1], ["50 % interval", "90 % interval"])
    ax.set_ylim(0, 1)
    ax.set_ylabel("fraction of nodes covered (line: nominal)")
    ax = axes[1, 1]
    data = np.asarray(target.data)[0]
    n = data.shape[1]
    x = best_ecg[:, onset : onset + n]
    span = 0.0
    for k, lead in enumerate(target.leads):
        scale = float(np.abs(data[k]).max()) or 1.0
        xs = float(np.abs(x[k]).max()) or 1.0
        ax.plot(np.arange(n), data[k] / scale - span, "k", lw=1.0, label="virtual patient" if k == 0 else None)
        ax.plot(np.arange(x.shape[1]), x[k] / xs - span, "tab:red", lw=0.9, label="best particle" if k == 0 else None)
        ax.text(-2, -span, lead, ha="right", va="center", fontsize=7)
        span += 2.2
    ax.set_yticks([])
    ax.set_xlabel("time from onset (ms)")
    ax.legend(fontsize=8, frameon=False, loc="lower right")
    a = result["activation"]["best"]
    fig.suptitle(
        f"{result['subject']}: best LAT error {a['mae_ms']:.1f} ms (p90 {a['p90_ms']:.1f}), "
        f"QRS PCC {result['qrs_pcc']['ecg']['best']:.3f}, 90 % coverage {cal['coverage_90']:.2f}",
        x=0.01,
        ha="left",
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)


__all__ = ["EPICARDIAL_TM", "REGIONS", "activation_error", "breakthrough_distances", "qrs_pcc", "regions", "score"]
