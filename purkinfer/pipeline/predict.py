"""``purkinfer predict``: the posterior predictive of an inference: 12-lead ECG bands, activation
uncertainty on the heart, root-node posterior probabilities, speed marginals.

Everything comes from one batched simulation of K posterior particles (no per-particle Python
loop). Files in ``--out``: ``ecg_band.csv`` (``time_ms`` and per lead ``<lead>_median``,
``<lead>_q05``, ``<lead>_q95``) and ``ecg_band.png``; ``lat_uncertainty.vtu`` (point fields
``lat_mean``, ``lat_std``, ``lat_q05``, ``lat_q95``, ms) and ``lat_std.png``; ``root_probability.vtp``
(candidate roots with ``probability``) and ``roots.png`` (per bull's-eye segment);
``speeds.png`` (weighted marginals and pairs, prior ranges shaded); ``summary.json``.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError, where
from ..forward.activation import ALL_SPEEDS, ELECTRODE_PARAMS, SPEED_NAMES, Activation, batch, electrode_batch
from ..signals import ECG


def posterior_particles(post, k: int | None = None, seed: int = 0):
    """Indices (K,) of ``k`` particles drawn from the weighted population by systematic
    resampling (all particles, in order, when ``k`` is None)."""
    n = post.n_particles
    if k is None:
        return np.arange(n)
    if int(k) < 1:
        raise ConfigError(f"{where('predict', '--particles')}: expected >= 1, got {k}")
    w = post.weights.numpy().astype(np.float64)
    u = (np.random.default_rng(seed).random() + np.arange(int(k))) / int(k)
    return np.minimum(np.searchsorted(np.cumsum(w / w.sum()), u), n - 1)


def activations(post, index) -> list[Activation]:
    """The particles ``index`` of a :class:`~purkinfer.infer.Posterior` as Activations (fixed
    speeds included; inferred electrode parameters, if any, as their ``electrodes``)."""
    out = []
    for i in np.asarray(index):
        speeds = dict(post.fixed)
        speeds.update({n: float(v) for n, v in zip(post.layout.continuous, post.continuous[i].tolist()) if n in ALL_SPEEDS})
        electrodes = {n: float(v) for n, v in zip(post.layout.continuous, post.continuous[i].tolist()) if n in ELECTRODE_PARAMS}
        out.append(Activation(speeds, post.root_nodes_of(i), post.root_times_of(i), electrodes))
    return out


def weighted_quantiles(x: np.ndarray, q, weights=None, axis: int = 0) -> np.ndarray:
    """Quantiles ``q`` of ``x`` along ``axis`` (equal weights: numpy's linear rule)."""
    if weights is None:
        return np.quantile(x, q, axis=axis)
    x = np.moveaxis(x, axis, 0)
    order = np.argsort(x, axis=0)
    xs = np.take_along_axis(x, order, 0)
    w = np.asarray(weights, float)[order.reshape(len(order), -1)].reshape(order.shape)
    cdf = np.cumsum(w, 0) - 0.5 * w
    cdf /= w.sum(0, keepdims=True)
    flat_x, flat_c = xs.reshape(len(xs), -1), cdf.reshape(len(cdf), -1)
    cols = np.arange(flat_x.shape[1])
    out = []
    for qq in np.atleast_1d(q):  # np.interp(qq, cdf[:, j], x[:, j]) for every column j at once
        hi = np.clip((flat_c < qq).sum(0), 1, len(flat_c) - 1)
        lo = hi - 1
        c0, c1 = flat_c[lo, cols], flat_c[hi, cols]
        t = np.clip(np.divide(qq - c0, c1 - c0, out=np.zeros_like(c0), where=c1 > c0), 0.0, 1.0)
        out.append(flat_x[lo, cols] + t * (flat_x[hi, cols] - flat_x[lo, cols]))
    out = np.stack(out)
    return out.reshape((len(np.atleast_1d(q)),) + xs.shape[1:])


def predictive(
    heart, post, target: ECG | None = None, *, particles: int | None = None, seed: int = 0, batch_size: int = 512
) -> dict:
    """Posterior predictive of ``post`` on ``heart``: ECGs normalised as in the inference (the
    target's polarities) and LAT maps of K particles, and their summaries.

    Returns a dict with ``index`` (K,), ``ecg`` (K, L, T) and its ``leads`` / ``sampling_hz``,
    ``lat`` (K, N) ms, ``ecg_quantiles`` (3, L, T: q05, median, q95), ``lat_mean``/``lat_std``/
    ``lat_q05``/``lat_q95`` (N,), ``root_probability`` (K0,) over the posterior's candidates and
    ``ess``.
    """
    from ..forward import Simulator

    index = posterior_particles(post, particles, seed)
    acts = activations(post, index)
    duration = 150.0 if target is None else max(150.0, float(target.duration_ms) + 50.0)
    sim = Simulator(heart, target=target, duration_ms=duration)
    ecgs, lats, lengths = [], [], []
    for a in range(0, len(acts), batch_size):
        run = sim.simulate(*batch(acts[a : a + batch_size]), electrode_batch(acts[a : a + batch_size]))
        ecgs.append(run.ecg.data.detach().cpu().numpy())
        lats.append(run.lat.detach().cpu().numpy().astype(np.float64))
        lengths.append(run.qrs_duration_ms.detach().cpu().numpy())
    ecg, lat = np.concatenate(ecgs), np.concatenate(lats)
    # each particle's ECG after its own QRS is flat: hold its last QRS value (as the discrepancy pads)
    n_t = ecg.shape[2]
    end = np.minimum(np.round(np.concatenate(lengths)).astype(int) + 1, n_t)
    t = np.arange(n_t)
    held = np.where(
        t[None, None, :] < end[:, None, None], ecg, np.take_along_axis(ecg, (end - 1)[:, None, None].repeat(ecg.shape[1], 1), 2)
    )
    if particles is None:  # weighted population
        w = post.weights.numpy().astype(np.float64)
        qe = weighted_quantiles(held, [0.05, 0.5, 0.95], w)
        ql = weighted_quantiles(lat, [0.05, 0.95], w)
        d = lat - lat[:1]  # deviations from one particle: exactly zero where all particles agree
        dm = (w[:, None] * d).sum(0)
        mean, std = lat[0] + dm, np.sqrt((w[:, None] * (d - dm) ** 2).sum(0))
    else:  # a resampled, equally weighted draw
        qe = np.quantile(held, [0.05, 0.5, 0.95], axis=0)
        ql = np.quantile(lat, [0.05, 0.95], axis=0)
        d = lat - lat[:1]
        mean, std = lat[0] + d.mean(0), d.std(0)
    w_all = post.weights.numpy().astype(np.float64)
    return {
        "index": index,
        "ecg": held,
        "leads": sim.leads,
        "sampling_hz": sim.sampling_hz,
        "lat": lat,
        "ecg_quantiles": qe,
        "lat_mean": mean,
        "lat_std": std,
        "lat_q05": ql[0],
        "lat_q95": ql[1],
        "root_probability": (w_all[:, None] * post.roots.numpy()).sum(0),
        "ess": post.ess(),
        "target": sim.target,
    }


def run_predict(subject, folder, out, *, particles: int | None = None, seed: int = 0) -> dict:
    """Write the posterior-predictive files of inference ``folder`` into ``out`` (module docstring)."""
    from ..geometry.vtk_io import write_vtp, write_vtu
    from ..infer import Posterior
    from ..plotting import plot_bullseyes
    from .outputs import write_json

    start = time.perf_counter()
    heart = subject.heart
    post = Posterior.load(folder)
    if post.candidate_nodes is None:
        raise ConfigError(f"{where(str(folder), 'posterior.npz')}: the posterior has no candidate nodes: not a heart inference")
    target = None
    summary_in = Path(folder) / "summary.json"
    target_csv = Path(folder) / "target_ecg.csv"
    if target_csv.is_file():
        target = ECG.from_csv(target_csv)
    elif subject.ecg is not None:
        target = subject.ecg
    pred = predictive(heart, post, target, particles=particles, seed=seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _write_band(out / "ecg_band.csv", pred)
    _plot_band(out / "ecg_band.png", pred)
    write_vtu(
        out / "lat_uncertainty.vtu",
        heart.nodes,
        heart.tetrahedra,
        {k: pred[k] for k in ("lat_mean", "lat_std", "lat_q05", "lat_q95")},
    )
    _plot_endocardial(out / "lat_std.png", heart, pred["lat_std"], "LAT std (ms)")
    cands = np.asarray(post.candidate_nodes)
    write_vtp(
        out / "root_probability.vtp",
        heart.nodes[cands],
        {"probability": (pred["root_probability"], "Float64"), "node": (cands, "Int64")},
        verts=[np.array([i]) for i in range(len(cands))],
    )
    from ..conduction import bullseye_segments

    seg = bullseye_segments(np.asarray(heart.ab)[cands], np.asarray(heart.rt)[cands])
    tv = np.asarray(heart.tv)[cands] > 0.5
    roots = post.roots.numpy()
    w = post.weights.numpy()
    dens = {
        name: np.array([float((w * roots[:, (seg == s) & (tv == code)].any(1)).sum()) for s in range(1, 18)])
        for code, name in ((False, "lv"), (True, "rv"))
    }
    plot_bullseyes(dens, out / "roots.png")
    _plot_speeds(out / "speeds.png", post)
    counts = roots.sum(1)
    count_pmf = {int(c): float(w[counts == c].sum()) for c in np.unique(counts)}
    summary = {
        "posterior": str(folder),
        "particles": len(pred["index"]),
        "weighted_population": particles is None,
        "ess": float(pred["ess"]),
        "leads": list(pred["leads"]),
        "lat_std_ms": {"mean": float(pred["lat_std"].mean()), "max": float(pred["lat_std"].max())},
        "root_count_probability": count_pmf,
        "speed_quantiles": {k: v.tolist() for k, v in post.quantiles([0.05, 0.5, 0.95]).items()},
        "inference_summary": str(summary_in) if summary_in.is_file() else None,
        "wall_time_s": time.perf_counter() - start,
    }
    write_json(out / "summary.json", summary)
    from .report import report_after_job

    report_after_job(out)  # results are written; a report error is a warning
    return summary


def _write_band(path: Path, pred) -> None:
    q = pred["ecg_quantiles"]
    t = np.arange(q.shape[2]) * 1000.0 / pred["sampling_hz"]
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["time_ms", *(f"{lead}_{k}" for lead in pred["leads"] for k in ("median", "q05", "q95"))])
        for j in range(q.shape[2]):
            writer.writerow([f"{t[j]:.6g}", *(f"{q[i, l, j]:.6g}" for l in range(q.shape[1]) for i in (1, 0, 2))])


def _plot_band(path: Path, pred) -> None:
    from matplotlib.figure import Figure

    leads, q = pred["leads"], pred["ecg_quantiles"]
    t = np.arange(q.shape[2]) * 1000.0 / pred["sampling_hz"]
    cols = 4
    rows = int(np.ceil(len(leads) / cols))
    fig = Figure(figsize=(3.4 * cols, 2.4 * rows))
    axes = np.atleast_1d(fig.subplots(rows, cols, sharex=True, sharey=True)).ravel()
    target = pred.get("target")
    for k, lead in enumerate(leads):
        ax = axes[k]
        ax.fill_between(t, q[0, k], q[2, k], color="tab:blue", alpha=0.3, lw=0, label="5-95 %")
        ax.plot(t, q[1, k], color="tab:blue", lw=1.4, label="median")
        if target is not None and lead in target.leads:
            y = np.asarray(target.data[0, target.leads.index(lead)])
            ax.plot(np.arange(len(y)) * 1000.0 / target.sampling_hz, y, "k", lw=1.0, label="target")
        ax.set_title(lead, loc="left", fontsize=10, fontweight="bold")
        ax.grid(True, color="0.92", lw=0.5)
    for ax in axes[len(leads) :]:
        ax.axis("off")
    for ax in axes[::cols]:
        ax.set_ylabel("normalised amplitude")
    for ax in axes[-cols:]:
        ax.set_xlabel("time (ms)")
    axes[0].legend(fontsize=7, frameon=False)
    fig.suptitle("posterior predictive QRS", x=0.01, ha="left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _plot_endocardial(path: Path, heart, values: np.ndarray, label: str) -> None:
    """Endocardial map in (rt, ab) per ventricle."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    axes = fig.subplots(1, 2, sharey=True)
    vmax = float(np.nanmax(values)) or 1.0
    for ax, (mask, name) in zip(axes, ((heart.lv_endocardium, "LV"), (heart.rv_endocardium, "RV"))):
        m = np.asarray(mask)
        sc = ax.scatter(np.asarray(heart.rt)[m], np.asarray(heart.ab)[m], c=values[m], s=6, cmap="magma", vmin=0, vmax=vmax)
        ax.set_title(f"{name} endocardium")
        ax.set_xlabel("rotational coordinate rt (septum ~0.85)")
    axes[0].set_ylabel("apex (0) - base (1), ab")
    fig.colorbar(sc, ax=list(axes), label=label)
    fig.savefig(path, dpi=110)


def _plot_speeds(path: Path, post) -> None:
    """Weighted marginal histograms (diagonal) and pairwise scatter of the inferred speeds."""
    from matplotlib.figure import Figure

    names = [n for n in post.layout.continuous if n in SPEED_NAMES] or list(post.layout.continuous)
    x = post.continuous.numpy()[:, [post.layout.continuous.index(n) for n in names]]
    w = post.weights.numpy()
    d = len(names)
    fig = Figure(figsize=(2.4 * d, 2.4 * d))
    axes = np.atleast_2d(fig.subplots(d, d))
    for i in range(d):
        for j in range(d):
            ax = axes[i, j]
            if i == j:
                ax.hist(x[:, i], bins=20, weights=w, color="tab:blue", alpha=0.8)
            elif i > j:
                ax.scatter(x[:, j], x[:, i], s=4, alpha=0.5)
            else:
                ax.axis("off")
            if i == d - 1:
                ax.set_xlabel(f"{names[j]} (mm/ms)")
            if j == 0 and i > 0:
                ax.set_ylabel(f"{names[i]} (mm/ms)")
    fig.suptitle(f"posterior speeds (ESS {post.ess():.0f} of {post.n_particles})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def predict_to_folder(subject, posterior, out, *, particles: int | None = None, seed: int = 0) -> dict:
    """The ``purkinfer predict`` job: the inference folder ``posterior`` and the output folder
    ``out`` (a finished one is refused) checked before the subject (a spec or a Subject) loads,
    then :func:`run_predict`. Returns its summary."""
    from ..infer import Posterior
    from ..subjects import Subject, load_subject
    from .outputs import output_folder

    Posterior.load(posterior)
    out = output_folder(out, finished="summary.json")
    subject = subject if isinstance(subject, Subject) else load_subject(subject)
    return run_predict(subject, posterior, out, particles=particles, seed=seed)
