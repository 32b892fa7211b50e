"""A monodomain run compared with the Eikonal it translates and with the clinical QRS: its
pseudo-ECG over the QRS, the PCCs, the endocardial LAT agreement and each ventricle's lag.

A run is the dict of :meth:`purkinfer.pipeline.twin.Twin._simulate`: ``tissue_lat`` (n_cells,) ms
on the grid, ``onset_ms`` (the first tissue activation), ``qrs_duration_ms``, ``frames``
(n_frames, n_cells) mV and ``frame_times`` (n_frames,) ms. ``eikonal``: the twin's
``{"lat": (N,) ms on the heart's nodes, "ecg": the normalised Eikonal QRS (1, L, T) at 1 kHz,
"length": its QRS samples, "qrs_duration_ms"}``.
"""

from __future__ import annotations

import math

import numpy as np

from ...errors import SimulationError, where
from ...signals import ECG


def run_lat(run: dict, grid, heart) -> np.ndarray:
    """(N,) ms: the run's tissue LAT on the heart's nodes (nearest voxel), from its onset."""
    from ...monodomain.outputs import heart_to_grid_map

    return run["tissue_lat"][heart_to_grid_map(grid, heart)] - run["onset_ms"]


def endocardial_lags(run: dict, grid, heart, eikonal_lat: np.ndarray) -> dict:
    """ms: how far a run's endocardium lags the Eikonal's, per ventricle — the mean of
    monodomain minus Eikonal LAT (both from their first activation; ``eikonal_lat`` (N,) ms) over
    each ventricle's fast-layer nodes (``lv``, ``rv``; nan where none activated), and ``rv_lat``,
    the run's mean LAT there."""
    from ...geometry.fast_endocardium import fast_layer

    lat = run_lat(run, grid, heart)
    eik = eikonal_lat - eikonal_lat.min()
    lv, rv, _ = fast_layer(heart)
    lv, rv = lv & np.isfinite(lat), rv & np.isfinite(lat)

    def mean(x, m):
        return float(np.mean(x[m])) if m.any() else math.nan

    return {"lv": mean(lat - eik, lv), "rv": mean(lat - eik, rv), "rv_lat": mean(lat, rv)}


def monodomain_qrs(run: dict, configuration: str, *, simulator, grid, heart, frame_ms: float) -> ECG:
    """The run's pseudo-ECG over its QRS (from the Vm frame at the first tissue activation,
    ``qrs_duration_ms`` long; the Eikonal's lead field ``simulator.ecg_operator``), at 1 kHz and
    normalised with the target's lead polarity as in the inference (``simulator.normaliser``):
    (1, L, T), dimensionless. Raises SimulationError for a run that did not activate the whole tissue or
    has fewer than 3 frames in its QRS."""
    from ...monodomain.outputs import pseudo_ecg

    if not math.isfinite(run["qrs_duration_ms"]):
        raise SimulationError(
            f"{where('twin ' + configuration, 'activation')}: only "
            f"{100 * run['activated_fraction']:.1f} % of the tissue activated in every run "
            "of the endocardial-factor search; check the conduction system and conductivities"
        )
    qrs = run["qrs_duration_ms"]
    times, frames = run["frame_times"], run["frames"]
    i0 = int(np.searchsorted(times, run["onset_ms"], side="right")) - 1
    n = round(qrs / frame_ms) + 1
    stop = min(len(times), i0 + n + 1)
    if stop - i0 < 3:
        raise SimulationError(f"{where('twin ' + configuration, 'frames')}: fewer than 3 Vm frames in the QRS")
    raw = pseudo_ecg(simulator.ecg_operator, grid, heart, frames[i0:stop], times[i0:stop] - times[i0])
    if abs(raw.sampling_hz - 1000.0) > 1e-6:
        from ...signals.resample import resample_ecg

        raw = resample_ecg(raw, 1000.0)
    return ECG(simulator.normaliser(raw.data), raw.leads, raw.sampling_hz, f"monodomain {configuration}")


def ecg_agreement(ecg: ECG, qrs_ms: float, target: ECG, eikonal: dict) -> tuple[np.ndarray, np.ndarray]:
    """(L,) PCC per lead of the monodomain QRS ``ecg`` (its first ``qrs_ms`` + 1 samples) against
    the clinical ``target`` and against the Eikonal QRS (``eikonal["ecg"]``, its first
    ``eikonal["length"]`` samples)."""
    from ...discrepancy.correlation import pcc_per_lead

    length = int(min(round(qrs_ms) + 1, ecg.samples))
    clinical = pcc_per_lead(ecg.data, target.data, lengths=[length]).double().numpy()[0]
    eik = pcc_per_lead(ecg.data, eikonal["ecg"].data[0], lengths=[length], target_length=eikonal["length"]).double().numpy()[0]
    return clinical, eik


def lat_agreement(lat: np.ndarray, eikonal_lat: np.ndarray, endocardium) -> tuple[float, float]:
    """(mean |ΔLAT| ms, Pearson) of the monodomain LAT ``lat`` (N,) ms against the Eikonal's over
    the activated ``endocardium`` (N,) bool nodes (Pearson nan with fewer than 3)."""
    endo = np.asarray(endocardium, bool) & np.isfinite(lat)
    d = lat[endo] - eikonal_lat[endo]
    pearson = float(np.corrcoef(lat[endo], eikonal_lat[endo])[0, 1]) if endo.sum() > 2 else math.nan
    return float(np.abs(d).mean()), pearson


__all__ = ["ecg_agreement", "endocardial_lags", "lat_agreement", "monodomain_qrs", "run_lat"]
