"""Twins over the posterior: the biophysical posterior predictive of K twinned particles and the
choice of the particle whose twin best reproduces the clinical QRS.

``purkinfer twin --posterior INF --particles K`` draws K particles by weight (systematic
resampling, :func:`purkinfer.pipeline.predict.posterior_particles`) and twins each distinct one
once. The draws are an equally weighted sample of the posterior, so every draw counts once in the
statistics here: a particle drawn twice is simulated once and counted twice, and the posterior's
weights enter only through the draw (as in ``purkinfer predict --particles K``).

Files in the twin folder ``OUT``:

- ``ecg_band.csv``: per configuration and time, per lead the median, 5 % and 95 % quantiles and the
  mean of the K monodomain QRS (normalised as in the inference; columns ``configuration``,
  ``time_ms``, then ``<lead>_median``, ``<lead>_q05``, ``<lead>_q95``, ``<lead>_mean`` per lead —
  the Eikonal's ``purkinfer predict`` band with a configuration column and the mean). Each QRS
  holds its last value after its own end, as the Eikonal's band and the discrepancy pad.
- ``lat_uncertainty.vtu``: the heart mesh with, per configuration ``C``, the monodomain LAT's
  ``lat_mean_C``, ``lat_std_C``, ``lat_q05_C``, ``lat_q95_C`` (ms, from each twin's first tissue
  activation; over the draws that activated the node, ``lat_draws_C`` of them; -1 where none did)
  and the Eikonal's ``lat_eikonal_mean`` / ``lat_eikonal_std`` over the same draws (ms, from its
  first activation), so the two uncertainties can be compared node by node.
- ``population.json``: the draws, each particle's multiplicity and, per configuration, the
  spread of the twins' PCCs and LAT std.
- ``selected.json`` (with ``--select``): the particle whose twin's lead-averaged PCC against the
  clinical QRS is highest (in one configuration, or averaged over the configurations run), its
  PCC per configuration beside that of the Eikonal's best particle (the lowest-discrepancy one,
  the particle ``--particle best`` twins), and every twinned particle's scores.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ...errors import ConfigError, where
from ..outputs import atomic, write_json

#: ``--select`` values besides a configuration name: the PCC averaged over the configurations run.
SELECT_MEAN = "mean"
#: The ECG band's quantiles, in the order of the CSV's columns after the median.
BAND_QUANTILES = (0.05, 0.5, 0.95)


def held_ecgs(ecgs) -> np.ndarray:
    """(K, L, T) array of K QRS (each an :class:`~purkinfer.signals.ECG` (1, L, T_k) at one
    sampling rate), each holding its last value up to the longest T."""
    arrays = [np.asarray(e.data[0], dtype=np.float64) for e in ecgs]
    n_t = max(a.shape[1] for a in arrays)
    return np.stack([np.concatenate([a, np.repeat(a[:, -1:], n_t - a.shape[1], axis=1)], axis=1) for a in arrays])


def ecg_band(ecgs) -> dict:
    """The band of the draws ``ecgs`` (one ECG per draw, repeats included): ``quantiles``
    (3, L, T) at :data:`BAND_QUANTILES` (numpy's linear rule) and ``mean`` (L, T) of
    :func:`held_ecgs`."""
    x = held_ecgs(ecgs)
    return {"quantiles": np.quantile(x, BAND_QUANTILES, axis=0), "mean": x.mean(axis=0)}


def lat_statistics(lats) -> dict:
    """Per node over the draws ``lats`` (K, N) ms: ``mean``, ``std`` (population, ddof 0),
    ``q05``, ``q95`` over the draws with a finite LAT there, and ``draws`` (N,) their number;
    -1 where no draw activated the node (the twin's VTU convention), so no NaN is written."""
    x = np.asarray(lats, dtype=np.float64)
    ok = np.isfinite(x)
    count = ok.sum(0)
    out = {"draws": count.astype(np.int64)}
    if ok.all():
        d = x - x[:1]  # deviations from one draw: exactly zero where all draws agree
        dm = d.mean(0)
        out.update(mean=x[0] + dm, std=np.sqrt(((d - dm) ** 2).mean(0)))
        out["q05"], out["q95"] = np.quantile(x, [0.05, 0.95], axis=0)
        return out
    masked = np.ma.masked_invalid(x)
    mean = masked.mean(0)
    std = np.sqrt(((masked - mean) ** 2).mean(0))
    q = np.full((2, x.shape[1]), -1.0)
    for j in np.flatnonzero(count):
        q[:, j] = np.quantile(x[ok[:, j], j], [0.05, 0.95])
    out.update(mean=np.ma.filled(mean, -1.0), std=np.ma.filled(std, -1.0), q05=q[0], q95=q[1])
    return out


def write_band_csv(path: Path, bands: dict, leads, sampling_hz: float) -> None:
    """``ecg_band.csv`` from ``bands`` (configuration -> :func:`ecg_band`), rows configuration by
    configuration (module docstring)."""
    with atomic(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.writer(fh)
        stats = ("median", "q05", "q95", "mean")
        writer.writerow(["configuration", "time_ms", *(f"{lead}_{k}" for lead in leads for k in stats)])
        for name, band in bands.items():
            q, mean = band["quantiles"], band["mean"]
            for j in range(q.shape[2]):
                values = (v for lead in range(q.shape[1]) for v in (q[1, lead, j], q[0, lead, j], q[2, lead, j], mean[lead, j]))
                writer.writerow([name, f"{j * 1000.0 / sampling_hz:.6g}", *(f"{v:.9g}" for v in values)])


def eikonal_fit(twin) -> float:
    """Lead-averaged PCC of the twin's Eikonal QRS against its clinical QRS (the prepared target),
    computed as the twin compares its monodomain QRS (:func:`~.metrics.ecg_agreement`)."""
    from ...discrepancy.correlation import pcc_per_lead

    eik = twin.eikonal
    pcc = pcc_per_lead(eik["ecg"].data, twin.simulator.target.data, lengths=[eik["length"]]).double().numpy()[0]
    return float(pcc.mean())


def particle_record(twin) -> dict:
    """What the population statistics and the selection need of a finished twin, without its
    runs' Vm frames (so K twins need not stay in memory): ``folder``, ``eikonal_lat`` (N,) ms
    from its first activation, ``eikonal_pcc_clinical`` (:func:`eikonal_fit`) and ``results``
    (configuration -> its :class:`~.result.ConfigurationResult` less runs, network and domain)."""
    from dataclasses import replace

    lat = np.asarray(twin.eikonal["lat"], dtype=np.float64)
    return {
        "folder": None if twin.out is None else str(twin.out),
        "eikonal_lat": lat - lat.min(),
        "eikonal_pcc_clinical": eikonal_fit(twin),
        "results": {name: replace(r, runs=[], network=None, domain=None) for name, r in twin.results.items()},
    }


def common_configurations(records) -> list[str]:
    """The configurations every record in ``records`` (index -> :func:`particle_record`) has
    finished, in run order."""
    first = next(iter(records.values()))
    return [name for name in first["results"] if all(name in r["results"] for r in records.values())]


def write_population(out, heart, twins: dict, draws, configurations=None) -> dict:
    """Write ``ecg_band.csv``, ``lat_uncertainty.vtu`` and ``population.json`` into ``out``.

    ``heart``: the twins' heart (its mesh carries the LAT fields); ``twins``: particle index ->
    :func:`particle_record` of its finished twin (every drawn particle);
    ``draws`` (K,): the drawn indices, repeats included (each draw counts once);
    ``configurations``: those to summarise (default: every one all twins finished). Returns
    the ``population.json`` dict."""
    from ...geometry.vtk_io import write_vtu

    out = Path(out)
    draws = [int(i) for i in draws]
    missing = sorted(set(draws) - set(twins))
    if missing:
        raise ConfigError(f"{where('twin', 'particles')}: drawn particles {missing} have no twin")
    names = list(configurations) if configurations is not None else common_configurations(twins)
    if not names:
        raise ConfigError(f"{where('twin', '--particles')}: the twins share no finished configuration to summarise")
    leads = list(twins[draws[0]]["results"][names[0]].ecg.leads)
    rates = {float(twins[i]["results"][c].ecg.sampling_hz) for i in set(draws) for c in names}
    if len(rates) != 1:
        raise ConfigError(f"{where('twin', 'ecg')}: the twins' QRS have different sampling rates {sorted(rates)}")
    bands, fields, per_config = {}, {}, {}
    for name in names:
        results = [twins[i]["results"][name] for i in draws]
        bands[name] = ecg_band([r.ecg for r in results])
        stats = lat_statistics(np.stack([r.lat for r in results]))
        for key in ("mean", "std", "q05", "q95"):
            fields[f"lat_{key}_{name}"] = stats[key]
        fields[f"lat_draws_{name}"] = stats["draws"]
        activated = stats["draws"] > 0
        pcc = np.array([r.pcc for r in results])
        per_config[name] = {
            "pcc_clinical": _spread(pcc),
            "pcc_eikonal": _spread(np.array([r.pcc_eikonal for r in results])),
            "lat_mae_ms": _spread(np.array([r.lat_mae_ms for r in results])),
            "lat_std_ms": {"mean": float(stats["std"][activated].mean()), "max": float(stats["std"][activated].max())},
            "nodes_not_activated_by_every_draw": int((stats["draws"] < len(draws)).sum()),
        }
    eik = np.stack([twins[i]["eikonal_lat"] for i in draws])
    eik_stats = lat_statistics(eik)
    fields["lat_eikonal_mean"], fields["lat_eikonal_std"] = eik_stats["mean"], eik_stats["std"]
    write_band_csv(out / "ecg_band.csv", bands, leads, rates.pop())
    with atomic(out / "lat_uncertainty.vtu") as tmp:
        write_vtu(Path(str(tmp)), heart.nodes, heart.tetrahedra, fields)
    counts = {str(i): draws.count(i) for i in dict.fromkeys(draws)}
    summary = {
        "draws": len(draws),
        "particles": counts,
        "weighting": "the K particles are drawn by weight (systematic resampling): each draw counts once",
        "configurations": per_config,
        "lat_eikonal_std_ms": {"mean": float(eik_stats["std"].mean()), "max": float(eik_stats["std"].max())},
        "files": {"ecg_band": str(out / "ecg_band.csv"), "lat_uncertainty": str(out / "lat_uncertainty.vtu")},
    }
    write_json(out / "population.json", summary)
    return summary


def _spread(x: np.ndarray) -> dict:
    """``mean``, ``min``, ``max`` of the finite values of ``x`` (None where none is finite)."""
    x = x[np.isfinite(x)]
    if not x.size:
        return {"mean": None, "min": None, "max": None}
    return {"mean": float(x.mean()), "min": float(x.min()), "max": float(x.max())}


def check_select(select, configurations) -> None:
    """Raise ConfigError unless ``select`` is :data:`SELECT_MEAN` or one of ``configurations``."""
    allowed = (SELECT_MEAN, *configurations)
    if select not in allowed:
        raise ConfigError(f"{where('twin', '--select')}: expected one of {allowed}, got {select!r}")


def select_particle(out, twins: dict, select: str, *, draws, eikonal_best: int, discrepancy=None) -> dict:
    """Choose the particle whose twin best reproduces the clinical QRS and write ``selected.json``.

    ``twins``: particle index -> :func:`particle_record` (the drawn ones and the Eikonal's best);
    ``select``: a configuration (its lead-averaged ``pcc_clinical``) or :data:`SELECT_MEAN`
    (that PCC averaged over the configurations all twins finished); the highest score wins, the
    first in draw order on a tie, a NaN score never. ``eikonal_best``: the lowest-discrepancy
    particle's index; ``discrepancy``: (n_particles,) the inference's, reported beside each.
    Returns the ``selected.json`` dict."""
    names = common_configurations(twins)
    if select != SELECT_MEAN and select not in names:
        raise ConfigError(
            f"{where('twin', '--select')}: configuration {select!r} was not finished by every twin (finished: {names})"
        )
    used = names if select == SELECT_MEAN else [select]
    metric = f"pcc_clinical of {select}" if select != SELECT_MEAN else f"pcc_clinical averaged over {', '.join(used)}"
    draws = [int(i) for i in draws]
    rows = []
    for i, rec in twins.items():
        res = rec["results"]
        pcc = {name: res[name].pcc for name in names}
        score = float(np.mean([pcc[n] for n in used]))
        rows.append(
            {
                "particle": int(i),
                "folder": rec["folder"],
                "draws": draws.count(int(i)),
                "score": score if math.isfinite(score) else None,
                "pcc_clinical": pcc,
                "pcc_clinical_per_lead": {name: res[name].pcc_per_lead for name in names},
                "pcc_eikonal": {name: res[name].pcc_eikonal for name in names},
                "eikonal_pcc_clinical": rec["eikonal_pcc_clinical"],
                "discrepancy": None if discrepancy is None else float(discrepancy[int(i)]),
            }
        )
    scored = [r for r in rows if r["score"] is not None]
    if not scored:
        raise ConfigError(f"{where('twin', '--select')}: no twin has a finite {metric}")
    best = max(scored, key=lambda r: r["score"])  # max keeps the first of equal scores
    eik = next(r for r in rows if r["particle"] == int(eikonal_best))
    result = {
        "metric": metric,
        "select": select,
        "selected": best,
        "eikonal_best": {**eik, "criterion": "lowest inference discrepancy (the particle --particle best twins)"},
        "gain_over_eikonal_best": None if eik["score"] is None else best["score"] - eik["score"],
        "particles": rows,
    }
    write_json(Path(out) / "selected.json", result)
    return result


__all__ = [
    "BAND_QUANTILES",
    "SELECT_MEAN",
    "check_select",
    "common_configurations",
    "ecg_band",
    "eikonal_fit",
    "held_ecgs",
    "lat_statistics",
    "particle_record",
    "select_particle",
    "write_band_csv",
    "write_population",
]
