"""Subjects: a Heart plus (optionally) its target ECG, resolved from a short spec.

A spec is ``"synthetic"`` (the built-in biventricle, 1.2 mm spacing) or ``"synthetic:S"`` (spacing S
mm, e.g. ``synthetic:3``), the name of a shipped subject TOML (``"dti004"``; :func:`subject_tomls`
lists them), a path to such a TOML, or a data folder whose layout a loader recognises. Data folders
named in subject TOMLs are resolved against :func:`purkinfer.resources.data_root`.

Formats (the ``format`` key of a subject TOML):

* ``"camps-csv"`` — :func:`load_camps_csv` (node cloud in CSVs, tetrahedralised here).
* ``"vtk"`` — :func:`load_vtk_heart` (tetrahedral VTK/VTU mesh, fibres, .obj endocardia, JSON electrodes).
* ``"surfaces"`` — :func:`load_surface_heart` (closed labelled surface, tetrahedralised here).
* ``"opencarp"`` — :func:`purkinfer.geometry.loaders_opencarp.load_opencarp_heart` (``.pts`` in µm,
  ``.elem`` with Tt/Hx/Pr/Py elements and region tags, ``.lon`` fibres per element, ``.vtx``
  vertex lists; ``units = "um"`` converts positions and electrodes to mm).

Subject TOML schema (shipped ones: ``models/subjects/<name>.toml``)::

    name = "dti004"                     # required, short label
    description = "..."                 # optional
    format = "camps-csv"                # required, one of FORMATS
    data = "camps-dti004-biv-clinical-ecg"   # required: folder, relative to data_root() (or absolute)
    units = "cm"                        # required: length unit of the files (converted to mm)

    [files]                             # format-specific file names, relative to `data`
    ...
    [mesh]                              # optional, how tetrahedra are built (see _MESH):
    radius_factor = 1.5                 #   camps-csv: node-cloud filter factors
    max_size = 2.0                      #   surfaces: largest interior element (mm)
    join_tolerance_mm = 0.001           #   vtk, opencarp: merge coincident nodes of separate
                                        #   sub-meshes (e.g. LV and RV grids meeting at the septum)
    myocardium_tags = [1, 2]            #   opencarp: keep elements with these region tags

    vtk and opencarp [files] also take optional landmarks for the coordinate solver:
    base = "base.vtx"                   # surface file (nodes matched by position) or .vtx list
    apex = "apex.vtx"
    epicardium = "epi.vtx"

    [ecg]                               # optional target ECG
    file = "clinical_data/DTI004_clinical_qrs_ecg.csv"
    layout = "rows"                     # "rows": headerless, one row per lead, one column per sample
                                        # "table": header row, a time column (ms) + one column per lead
    leads = ["I", "II", "V1", ...]      # rows: names of the rows; table: leads to keep (default all)
    sampling_hz = 1000.0                # rows only (table: from the time column)
    time_column = "t_ms"                # table only
    rename = { E1 = "I" }               # table only: header name -> standard lead name

Every key is checked; a wrong or unknown key raises :class:`ConfigError` naming the TOML and key.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import check_schema, is_dir, is_file, read_toml
from .errors import ConfigError, InputFileError, printable, where
from .geometry.heart import Heart
from .geometry.loaders_camps import (
    CAMPS_ECG_LEADS,
    CAMPS_ELECTRODE_ORDER,
    is_camps_folder,
    load_camps_csv,
)
from .resources import DATA_ROOT_ENV, data_root, shipped
from .signals import ECG
from .signals.readers import read_ecg_rows, read_ecg_table
from .units import length_scale_to_mm

__all__ = [
    "CAMPS_ECG_LEADS",
    "FORMATS",
    "Subject",
    "load_subject",
    "load_subject_toml",
    "read_subject_toml",
    "subject_tomls",
]


@dataclass(frozen=True, eq=False)
class Subject:
    """A named heart with its (optional) target ECG.

    ``info`` holds what the loader did (format, unit conversion, timings, and for generated meshes
    the mesh-quality report under ``"mesh"``), as JSON-ready values.
    """

    name: str
    heart: Heart
    ecg: ECG | None = None
    source: str | None = None
    info: Mapping[str, Any] = field(default_factory=dict)


FORMATS = ("camps-csv", "vtk", "surfaces", "opencarp")

# key -> (type, required) per table; "files" tables differ per format.
_TOP = {
    "name": (str, True),
    "description": (str, False),
    "format": (str, True),
    "data": (str, True),
    "units": (str, True),
    "files": (dict, False),
    "ecg": (dict, False),
    "mesh": (dict, False),
}
_FILES = {
    "camps-csv": {
        "subject": (str, False),
        "resolution": (str, False),
        "index_base": (int, False),
        "electrodes": (str, False),
        "electrode_order": (list, False),
    },
    "vtk": {
        "mesh": (str, True),
        "fibres": (str, False),
        "fibre_field": (str, False),
        "lv_endocardium": (str, True),
        "rv_endocardium": (str, True),
        "electrodes": (str, True),
        "coordinates": (str, False),
        "base": (str, False),
        "apex": (str, False),
        "epicardium": (str, False),
    },
    "surfaces": {"surface": (str, True), "label_field": (str, False), "labels": (dict, False), "electrodes": (str, False)},
    "opencarp": {
        "mesh": (str, True),
        "lv_endocardium": (str, True),
        "rv_endocardium": (str, True),
        "electrodes": (str, False),
        "fibres": (str, False),
        "base": (str, False),
        "apex": (str, False),
        "epicardium": (str, False),
    },
}
_ECG = {
    "file": (str, True),
    "layout": (str, True),
    "leads": (list, False),
    "sampling_hz": ((int, float), False),
    "time_column": (str, False),
    "rename": (dict, False),
}
#: [mesh] keys per format: how the loader builds tetrahedra (camps-csv: node-cloud filter factors;
#: surfaces: largest interior element size in mm). Formats that ship tetrahedra take none.
_MESH = {
    "camps-csv": {"radius_factor": ((int, float), False), "edge_factor": ((int, float), False)},
    "vtk": {"join_tolerance_mm": ((int, float), False)},
    "surfaces": {"max_size": ((int, float), False)},
    "opencarp": {"join_tolerance_mm": ((int, float), False), "myocardium_tags": (list, False)},
}


def _check_items(values, kind, path: Path, key: str) -> None:
    for value in values:
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ConfigError(f"{path}: field '{key}': expected {kind.__name__} items, got {value!r}")


def read_subject_toml(path: str | Path) -> dict[str, Any]:
    """Parse and validate a subject TOML; returns its tables as plain dicts (paths not resolved)."""
    path = Path(path)
    cfg = read_toml(path, "subject")
    check_schema(cfg, _TOP, str(path))
    fmt = cfg["format"]
    if fmt not in FORMATS:
        raise ConfigError(f"{path}: field 'format': unknown format {fmt!r}; expected one of {list(FORMATS)}")
    length_scale_to_mm(cfg["units"], str(path))  # UnitError naming the TOML and 'units'
    files = cfg.setdefault("files", {})
    check_schema(files, _FILES[fmt], str(path), "files.")
    if "ecg" in cfg:
        ecg = cfg["ecg"]
        check_schema(ecg, _ECG, str(path), "ecg.")
        layout = ecg["layout"]
        if layout not in ("rows", "table"):
            raise ConfigError(f"{path}: field 'ecg.layout': expected 'rows' or 'table', got {layout!r}")
        if layout == "rows":
            for key in ("leads", "sampling_hz"):
                if key not in ecg:
                    raise ConfigError(f"{path}: field 'ecg.{key}': required for layout 'rows'")
            if ecg["sampling_hz"] <= 0:
                raise ConfigError(f"{path}: field 'ecg.sampling_hz': expected > 0, got {ecg['sampling_hz']}")
        elif "time_column" not in ecg:
            raise ConfigError(f"{path}: field 'ecg.time_column': required for layout 'table'")
        _check_items(ecg.get("leads", []), str, path, "ecg.leads")
    check_schema(cfg.get("mesh", {}), _MESH[fmt], str(path), "mesh.")
    _check_items(cfg.get("mesh", {}).get("myocardium_tags", []), int, path, "mesh.myocardium_tags")
    tol = cfg.get("mesh", {}).get("join_tolerance_mm")
    if tol is not None and not tol > 0:
        raise ConfigError(f"{path}: field 'mesh.join_tolerance_mm': expected a positive distance in mm, got {tol!r}")
    _check_items(files.get("electrode_order", []), str, path, "files.electrode_order")
    _check_items(list(files.get("labels", {}).values()), int, path, "files.labels")
    _check_items(list(cfg.get("ecg", {}).get("rename", {}).values()), str, path, "ecg.rename")
    return cfg


def subject_tomls() -> dict[str, Path]:
    """Shipped subject TOMLs: name -> path."""
    return shipped("subjects")


def _data_folder(cfg: dict, path: Path) -> Path:
    """The subject's data folder: ``data`` as given when absolute, else under :func:`data_root`."""
    if not cfg["data"].strip():
        raise ConfigError(f"{where(str(path), 'data')}: expected a data folder (absolute, or relative to {data_root()}), got ''")
    folder = Path(cfg["data"]).expanduser()
    if not folder.is_absolute():
        folder = data_root() / folder
    if not is_dir(folder):
        raise InputFileError(
            f"{where(str(path), 'data')}: data folder {printable(str(folder))} not found (data root {data_root()}; "
            f"set ${DATA_ROOT_ENV} to point elsewhere)"
        )
    return folder


def load_subject_toml(path: str | Path):
    """A :class:`purkinfer.subjects.Subject` from a subject TOML (see the module docstring)."""
    path = Path(path)
    cfg = read_subject_toml(path)
    folder = _data_folder(cfg, path)
    files, fmt = cfg["files"], cfg["format"]
    info: dict[str, Any] = {"toml": str(path), "format": fmt, "data": str(folder)}
    if fmt == "camps-csv":
        heart, _, report = load_camps_csv(
            folder,
            subject=files.get("subject"),
            resolution=files.get("resolution", "coarse"),
            units=cfg["units"],
            index_base=files.get("index_base", 1),
            electrodes_file=files.get("electrodes"),
            electrode_order=tuple(files.get("electrode_order", CAMPS_ELECTRODE_ORDER)),
            ecg_file=None,
            mesh_options=dict(cfg.get("mesh", {})),
            return_report=True,
        )
        info.update(report)
    elif fmt == "vtk":
        from .geometry.loaders_vtk import load_vtk_heart

        heart, report = load_vtk_heart(folder, units=cfg["units"], return_report=True, **files, **cfg.get("mesh", {}))
        info.update(report)
    elif fmt == "opencarp":
        from .geometry.loaders_opencarp import load_opencarp_heart

        heart, report = load_opencarp_heart(folder, units=cfg["units"], return_report=True, **files, **cfg.get("mesh", {}))
        info.update(report)
    else:
        from .geometry.loaders_surfaces import load_surface_heart

        heart, report = load_surface_heart(folder, units=cfg["units"], return_report=True, **files, **cfg.get("mesh", {}))
        info.update(report)
    ecg = _load_ecg(cfg, folder) if "ecg" in cfg else None
    heart = heart.replace(name=cfg["name"])
    return Subject(cfg["name"], heart, ecg, str(path), info)


def _load_ecg(cfg: dict, folder: Path):
    ecg = cfg["ecg"]
    path = folder / ecg["file"]
    if ecg["layout"] == "rows":
        return read_ecg_rows(path, ecg["leads"], float(ecg["sampling_hz"]))
    return read_ecg_table(path, ecg["time_column"], ecg.get("leads"), ecg.get("rename"))


def _load_subject_path(spec: str):
    """Resolve a subject spec other than ``"synthetic"`` into a :class:`purkinfer.subjects.Subject`.

    ``spec`` is a subject name under ``models/subjects/`` (``"dti004"``), a path to a subject TOML,
    or a data folder: one named by a shipped subject TOML loads with that TOML; a folder in the
    Camps CSV layout loads with that layout's defaults.
    """
    shipped = subject_tomls()
    path = Path(spec).expanduser()
    if spec in shipped:
        return load_subject_toml(shipped[spec])
    if is_file(path):
        if path.suffix != ".toml":
            raise ConfigError(f"{path}: not a subject TOML (expected a .toml file or a data folder)")
        return load_subject_toml(path)
    if is_dir(path):
        resolved = path.resolve()
        for toml in shipped.values():
            try:
                folder = _data_folder(read_subject_toml(toml), toml)
            except InputFileError:
                continue
            if folder.resolve() == resolved:
                return load_subject_toml(toml)
        if is_camps_folder(path):
            heart, ecg, report = load_camps_csv(path, return_report=True)
            return Subject(heart.name.lower(), heart, ecg, str(path), {"format": "camps-csv", **report})
        raise InputFileError(
            f"{path}: field 'data': no loader recognises this folder (not named by a subject TOML "
            f"in {sorted(shipped)} and not a Camps CSV layout); write a subject TOML for it"
        )
    raise ConfigError(f"{spec}: unknown subject; expected 'synthetic', one of {sorted(shipped)}, a subject TOML or a data folder")


def load_subject(spec: str | Path) -> Subject:
    """Resolve ``spec`` (see the module docstring) into a :class:`Subject`."""
    text = str(spec)
    if text == "synthetic" or text.startswith("synthetic:"):
        from .geometry.synthetic import synthetic_biventricle

        if text == "synthetic":
            return Subject("synthetic", synthetic_biventricle(), None, "built-in")
        value = text.partition(":")[2]
        try:
            spacing = float(value)
        except ValueError:
            spacing = float("nan")
        if not spacing > 0:
            raise ConfigError(
                f"{text}: field 'subject': expected synthetic:SPACING with a "
                f"positive spacing in mm (e.g. synthetic:3), got {value!r}"
            )
        heart = synthetic_biventricle(spacing_mm=spacing)
        return Subject(text, heart, None, "built-in", {"spacing_mm": spacing})
    return _load_subject_path(text)
