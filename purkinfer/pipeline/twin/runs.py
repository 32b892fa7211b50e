"""Files of a twin (``purkinfer twin --out DIR``): its search runs, finished configurations and
summary, written atomically and read back for ``--resume``.

Per configuration ``C`` (``roots``, ``minimal``, ``full``): ``C/ecg.csv`` (monodomain QRS,
normalised as in the inference), ``C/result.json`` (its metrics; written last, so its presence
means the configuration is finished and ``--resume`` skips it), ``C/lat.npz`` (tissue LAT on the
heart's nodes and Purkinje LAT, ms), ``C/pmj_delays.csv`` (networks), ``activation_C.vtu`` (heart
mesh with ``lat_monodomain``, ``lat_eikonal`` and their difference) and ``network_C.vtp`` (the
resampled network with its monodomain ``lat``). Twin-wide: ``summary.json``, ``ecg_clinical.csv``
and ``ecg_eikonal.csv`` (normalised), beside the figures of :mod:`.figures`. While a
configuration's endocardial-factor search runs, ``C/search/`` holds its finished runs
(``k<factor>.npz``) and the running one's checkpoint (``k<factor>.ckpt``); it is removed once the
configuration is written.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from ...signals import ECG
from ..outputs import atomic, write_json
from .result import ConfigurationResult

_RUN_SCALARS = ("factor", "rv_ratio", "qrs_duration_ms", "activated_fraction", "onset_ms", "wall_time_s", "steps")
_PMJ_KEYS = ("terminal", "purkinje_lat", "upstream_lat", "tissue_lat", "first_tissue_lat", "delay", "direction", "blocked")


def _ecg_csv(path: Path, ecg: ECG) -> None:
    with atomic(path) as tmp:
        ecg.to_csv(tmp)


def run_path(out: Path | None, configuration: str, factor: float, rv_ratio: float, suffix: str) -> Path | None:
    """Where the search keeps one run of ``configuration`` at LV factor ``factor`` and RV ratio
    ``rv_ratio``: ``out/C/search/k<factor>[_rv<ratio>]<suffix>`` (None without ``out``)."""
    if out is None:
        return None
    rv = "" if rv_ratio == 1.0 else f"_rv{rv_ratio:.9g}"
    return Path(out) / configuration / "search" / f"k{factor:.9g}{rv}{suffix}"


def write_run(path: Path, run: dict) -> None:
    """One finished search run (:meth:`Twin._simulate`'s dict, less its domain) as ``path`` (.npz);
    Vm frames in float32."""
    arrays = {k: np.asarray(run[k]) for k in _RUN_SCALARS}
    arrays.update(tissue_lat=run["tissue_lat"], frames=np.asarray(run["frames"], np.float32), frame_times=run["frame_times"])
    if run["purkinje_lat"] is not None:
        arrays["purkinje_lat"] = run["purkinje_lat"]
    if run["pmj"] is not None:
        arrays.update({f"pmj_{k}": np.asarray(run["pmj"][k]) for k in _PMJ_KEYS})
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def read_run(path: Path) -> dict:
    """The dict :func:`write_run` wrote (``domain`` left for the caller); a file without
    ``rv_ratio`` holds a one-factor run (ratio 1)."""
    with np.load(path, allow_pickle=False) as z:
        run = {k: z[k].item() for k in _RUN_SCALARS if k != "rv_ratio"}
        run["rv_ratio"] = z["rv_ratio"].item() if "rv_ratio" in z else 1.0
        run.update(
            tissue_lat=z["tissue_lat"],
            frames=z["frames"].astype(np.float64),
            frame_times=z["frame_times"],
            purkinje_lat=z.get("purkinje_lat"),
            pmj={k: z[f"pmj_{k}"] for k in _PMJ_KEYS} if "pmj_delay" in z else None,
        )
    return run


def write_configuration(out: Path, result: ConfigurationResult, best: dict, heart, eikonal_lat: np.ndarray) -> None:
    """Everything of one finished configuration into ``out`` (see the module docstring): ``best``
    is its kept run (for the network's LAT and the PMJ delays), ``eikonal_lat`` (N,) ms the
    Eikonal's LAT on ``heart``'s nodes."""
    from ...geometry.vtk_io import write_vtu
    from ...monodomain.outputs import write_purkinje_vtp

    name = result.name
    folder = Path(out) / name
    folder.mkdir(parents=True, exist_ok=True)
    _ecg_csv(folder / "ecg.csv", result.ecg)
    with atomic(folder / "lat.npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, lat=result.lat, purkinje_lat=np.zeros(0) if result.purkinje_lat is None else result.purkinje_lat)
    eik = eikonal_lat
    with atomic(Path(out) / f"activation_{name}.vtu") as tmp:
        write_vtu(
            Path(str(tmp)),
            heart.nodes,
            heart.tetrahedra,
            {
                "lat_monodomain": np.where(np.isfinite(result.lat), result.lat, -1.0),
                "lat_eikonal": eik,
                "lat_difference": np.where(np.isfinite(result.lat), result.lat - eik, 0.0),
            },
        )
    if result.domain is not None:
        plat = result.purkinje_lat - best["onset_ms"]
        write_purkinje_vtp(Path(out) / f"network_{name}.vtp", result.domain, np.where(np.isfinite(plat), plat, -1.0))
    pmj = best["pmj"]
    if pmj is not None:
        with atomic(folder / "pmj_delays.csv") as tmp, open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            keys = ["terminal", "purkinje_lat", "upstream_lat", "tissue_lat", "delay", "direction"]
            w.writerow([k if k in ("terminal", "direction") else f"{k}_ms" for k in keys])
            w.writerows(zip(*(pmj[k] for k in keys)))
    write_json(folder / "result.json", result.metrics)


def read_configuration(out: Path, name: str) -> ConfigurationResult | None:
    """The finished configuration ``name`` from ``out`` (None if it is not finished)."""
    folder = Path(out) / name
    if not (folder / "result.json").is_file():
        return None
    metrics = json.loads((folder / "result.json").read_text())
    with np.load(folder / "lat.npz", allow_pickle=False) as z:
        lat, plat = z["lat"], z["purkinje_lat"]
    return ConfigurationResult(name, metrics, ECG.from_csv(folder / "ecg.csv"), lat, plat if plat.size else None)


def write_summary(out: Path, summary: dict, clinical: ECG, eikonal: ECG) -> None:
    """``ecg_clinical.csv`` and ``ecg_eikonal.csv`` (the normalised clinical and Eikonal QRS), then
    ``summary.json``, the file whose presence marks the twin finished."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _ecg_csv(out / "ecg_clinical.csv", clinical)
    _ecg_csv(out / "ecg_eikonal.csv", eikonal)
    write_json(out / "summary.json", summary)


__all__ = ["read_configuration", "read_run", "run_path", "write_configuration", "write_run", "write_summary"]
