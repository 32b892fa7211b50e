"""Loader for the Camps et al. CSV layout (e.g. the DTI004 subject).

Layout under ``folder`` (the upstream ``meta_data`` folder)::

    geometric_data/<S>/<S>_<res>/<S>_<res>_xyz.csv                      node positions (N, 3)
    geometric_data/<S>/<S>_<res>/<S>_<res>_nodefield_{fibre,sheet,normal}.csv   (N, 3) unit vectors
    geometric_data/<S>/<S>_<res>/<S>_<res>_nodefield_{ab,rt,tm,tv}.csv  (N,) coordinates
    geometric_data/<S>/<S>_<res>/<S>_<res>_boundarynodefield_{lv,rv}endo.csv  endocardial node indices
    geometric_data/<S>/<S>_electrode_xyz.csv                             electrodes, one row each
    clinical_data/<S>_clinical_qrs_ecg.csv                               QRS, one row per lead

All CSVs are headerless. Positions are in ``units`` (cm for DTI004) and converted to mm;
endocardial indices are ``index_base``-based (1 for DTI004) and may be stored as floats. The
element connectivity is not part of the layout we have, so the node cloud is tetrahedralised by
:func:`purkinfer.geometry.meshing.tetrahedralise_node_cloud`.
"""

from __future__ import annotations

import copy
import hashlib
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputFileError
from ..signals import ECG
from ..units import length_scale_to_mm
from .completion import check_geometry
from .heart import Heart
from .loaders_common import (
    check_unit_vectors,
    mask_from_indices,
    read_ecg_rows,
    read_numeric_csv,
    require_electrodes,
)
from .meshing import tetrahedralise_node_cloud

log = logging.getLogger(__name__)

#: Row order of ``<S>_electrode_xyz.csv`` (upstream ``ecg_functions.py``).
CAMPS_ELECTRODE_ORDER: tuple[str, ...] = ("LA", "RA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6")
#: Row order of ``<S>_clinical_qrs_ecg.csv`` (upstream ``personalise_to_QRS.py``).
CAMPS_ECG_LEADS: tuple[str, ...] = ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6")


#: In-process cache of generated meshes (the tetrahedralisation is the slow part of loading),
#: keyed by a digest of every input of the tetrahedralisation. Bounded to a few entries.
_MESH_CACHE: dict[tuple, tuple[np.ndarray, dict]] = {}
_MESH_CACHE_SIZE = 4


def _cached_mesh(nodes: np.ndarray, fields: dict, source: str, options: dict):
    digest = hashlib.sha1(nodes.tobytes())
    for name in ("tv", "tm", "lv_endocardium", "rv_endocardium"):
        digest.update(np.ascontiguousarray(fields[name]).tobytes())
    key = (digest.hexdigest(), tuple(sorted(options.items())))
    if key not in _MESH_CACHE:
        tets, report = tetrahedralise_node_cloud(
            nodes,
            fields["tv"],
            fields["tm"],
            lv_endocardium=fields["lv_endocardium"],
            rv_endocardium=fields["rv_endocardium"],
            source=source,
            **options,
        )
        tets.setflags(write=False)
        if len(_MESH_CACHE) >= _MESH_CACHE_SIZE:
            _MESH_CACHE.pop(next(iter(_MESH_CACHE)))
        _MESH_CACHE[key] = (tets, report)
    tets, report = _MESH_CACHE[key]
    return tets, copy.deepcopy(report)


def camps_subject_name(folder: Path) -> str:
    """The single subject folder under ``folder/geometric_data`` (e.g. ``"DTI004"``)."""
    geo = Path(folder) / "geometric_data"
    if not geo.is_dir():
        raise InputFileError(f"{geo}: field 'geometric_data': folder not found (not a Camps CSV layout)")
    names = sorted(p.name for p in geo.iterdir() if p.is_dir())
    if len(names) != 1:
        raise InputFileError(f"{geo}: field 'subject': expected exactly one subject folder, found {names}; name one explicitly")
    return names[0]


def is_camps_folder(folder: Path) -> bool:
    """True if ``folder`` looks like a Camps CSV layout (one subject with an ``_xyz.csv``)."""
    geo = Path(folder) / "geometric_data"
    return geo.is_dir() and any(geo.glob("*/*/*_xyz.csv"))


def load_camps_csv(
    folder: str | Path,
    *,
    subject: str | None = None,
    resolution: str = "coarse",
    units: str = "cm",
    index_base: int = 1,
    electrodes_file: str | Path | None = None,
    electrode_order: Sequence[str] = CAMPS_ELECTRODE_ORDER,
    ecg_file: str | Path | None = None,
    ecg_leads: Sequence[str] = CAMPS_ECG_LEADS,
    ecg_sampling_hz: float = 1000.0,
    mesh_options: dict | None = None,
    return_report: bool = False,
):
    """Read a Camps CSV subject into a tetrahedralised :class:`Heart` (mm) and its target ECG.

    Args:
        folder: the layout's root (holding ``geometric_data/`` and ``clinical_data/``).
        subject: subject folder name (default: the only one there).
        resolution: mesh resolution in the file names ``<subject>_<resolution>_*.csv``, e.g.
            ``"coarse"``.
        units: length unit of positions and electrodes (converted to mm).
        index_base: base of the endocardial node indices (1 for DTI004).
        electrodes_file: electrode positions file, overriding
            ``geometric_data/<subject>/<subject>_electrode_xyz.csv`` (relative to ``folder`` or
            absolute).
        electrode_order: names of the electrode rows.
        ecg_file: ECG file, overriding ``clinical_data/<subject>_clinical_qrs_ecg.csv`` (relative
            to ``folder`` or absolute). A missing default ECG gives ``ecg=None``; a missing named
            one is an error.
        ecg_leads: names of the ECG rows.
        ecg_sampling_hz: sampling rate of the ECG (Hz).
        mesh_options: keyword arguments for :func:`tetrahedralise_node_cloud`.
        return_report: also return a dict with the unit conversion, timings and mesh report.

    Returns:
        ``(heart, ecg)`` or ``(heart, ecg, report)``; ``ecg`` is an :class:`ECG` (1, L, T) or None.
    """
    t0 = time.perf_counter()
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(f"{folder}: field 'data': folder not found")
    subject = subject or camps_subject_name(folder)
    scale = length_scale_to_mm(units, str(folder))
    stem = f"{subject}_{resolution}"
    geo = folder / "geometric_data" / subject / stem

    xyz_path = geo / f"{stem}_xyz.csv"
    nodes = read_numeric_csv(xyz_path, "nodes", columns=3) * scale
    n = len(nodes)
    fields = {}
    for name in ("fibre", "sheet", "normal"):
        path = geo / f"{stem}_nodefield_{name}.csv"
        vec = read_numeric_csv(path, name, columns=3, rows=n)
        check_unit_vectors(vec, path, name)
        fields[name] = vec
    for name in ("ab", "rt", "tm", "tv"):
        path = geo / f"{stem}_nodefield_{name}.csv"
        val = read_numeric_csv(path, name, columns=1, rows=n)
        lo, hi = float(val.min()), float(val.max())
        if lo < -1e-6 or hi > 1 + 1e-6:
            raise GeometryError(f"{path}: field '{name}': expected values in [0, 1], got [{lo:.4g}, {hi:.4g}]")
        fields[name] = val
    for side in ("lv", "rv"):
        path = geo / f"{stem}_boundarynodefield_{side}endo.csv"
        idx = read_numeric_csv(path, f"{side}_endocardium", columns=1)
        fields[f"{side}_endocardium"] = mask_from_indices(idx, n, index_base, path, f"{side}_endocardium")

    e_path = folder / electrodes_file if electrodes_file else folder / "geometric_data" / subject / f"{subject}_electrode_xyz.csv"
    e_xyz = read_numeric_csv(e_path, "electrodes", columns=3)
    if len(e_xyz) != len(electrode_order):
        raise GeometryError(
            f"{e_path}: field 'electrodes': expected {len(electrode_order)} rows ({', '.join(electrode_order)}), got {len(e_xyz)}"
        )
    electrodes = {name: pos * scale for name, pos in zip(electrode_order, e_xyz)}
    require_electrodes(electrodes, e_path)
    t_read = time.perf_counter() - t0

    tets, mesh_report = _cached_mesh(nodes, fields, str(xyz_path), mesh_options or {})
    arrays = {"nodes": nodes, "tetrahedra": tets, "electrodes": electrodes, **fields}
    mesh_checks = check_geometry(arrays, str(xyz_path)).as_dict()
    heart = Heart(name=subject, source=str(folder), **arrays)

    default_ecg = folder / "clinical_data" / f"{subject}_clinical_qrs_ecg.csv"
    ecg_path = folder / ecg_file if ecg_file else default_ecg
    ecg: ECG | None
    if ecg_file is None and not default_ecg.is_file():
        log.warning("%s: no ECG at %s; loading the geometry only", folder, default_ecg)
        ecg = None
    else:
        ecg = read_ecg_rows(ecg_path, ecg_leads, ecg_sampling_hz)

    report = {
        "format": "camps-csv",
        "converted": f"positions and electrodes {units} -> mm (x{scale:g})" if scale != 1 else "none (mm)",
        "endocardium_index_base": int(index_base),
        "seconds_read": round(t_read, 3),
        "seconds_total": round(time.perf_counter() - t0, 3),
        "mesh": {**mesh_report, "volume_ml": mesh_report["volume"] / 1000.0},
        "mesh_checks": mesh_checks,
    }
    log.info(
        "%s: loaded %d nodes (%s), %d tetrahedra in %.2f s",
        folder,
        heart.n_nodes,
        report["converted"],
        heart.n_tetrahedra,
        report["seconds_total"],
    )
    return (heart, ecg, report) if return_report else (heart, ecg)
