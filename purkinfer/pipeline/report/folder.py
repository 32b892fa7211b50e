"""What a run folder holds, read into a :class:`Content` the page renders.

A folder's kind is recognised from its files (:func:`folder_kind`): ``cohort`` (``cohort.csv``),
``twin`` (``ecg_clinical.csv`` or a summary with ``configurations``), ``twin_particles``
(``particle_<i>/`` twins), ``virtual_patient`` (a summary with ``"kind": "virtual_patient"`` or
``truth_lat.vtu``), ``score`` (``score.json`` of ``purkinfer score``), ``predict``
(``lat_uncertainty.vtu`` or ``ecg_band.csv``) and ``inference`` (``posterior.npz``)."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import InputFileError, where
from .surface import DisplaySurface, display_surface

#: Folder kinds :func:`folder_kind` recognises, most specific first.
KINDS = ("cohort", "twin", "twin_particles", "virtual_patient", "score", "predict", "inference")

#: Figures a run writes, shown as images when present: file name -> caption.
FIGURES = {
    "best_ecg.png": "Best particle against the target, every lead",
    "ecg_band.png": "Posterior predictive QRS (5-95 % band)",
    "ecg_overlay.png": "Twin ECGs: clinical, Eikonal and each conduction-system configuration",
    "roots.png": "Root-node density on the bull's-eye segments (LV, RV)",
    "speeds.png": "Posterior speed marginals and pairs (mm/ms)",
    "lat_std.png": "Posterior LAT standard deviation on the endocardium (ms)",
    "lat_maps.png": "Twin LAT maps (monodomain vs Eikonal)",
    "pcc_qrs.png": "Twin PCC and QRS duration per configuration",
    "cohort.png": "Cohort summary",
    "score.png": "Score of the virtual patient",
}


@dataclass
class Field:
    """One field on the display surface: ``key`` (DOM value), ``label``, ``unit`` and ``values`` (V,)."""

    key: str
    label: str
    unit: str
    values: np.ndarray


@dataclass
class Points:
    """Markers in 3D: ``points`` (K, 3) mm, ``values`` (K,) (colour and hover), ``label``/``unit``,
    ``nodes`` (K,) mesh nodes (hover) or None, and the ``lines`` (index sequences) joining them."""

    name: str
    points: np.ndarray
    values: np.ndarray
    label: str
    unit: str
    nodes: np.ndarray | None = None
    lines: list = field(default_factory=list)
    pmj: np.ndarray | None = None  # (K,) bool: the markers drawn as PMJs; None: all are markers


@dataclass
class Trace:
    """One ECG: ``name``, ``time_ms`` (T,), ``leads`` and ``data`` (L, T); ``band``: (2, L, T)
    lower and upper curves of a band drawn around it, or None."""

    name: str
    time_ms: np.ndarray
    leads: tuple
    data: np.ndarray
    band: np.ndarray | None = None


@dataclass
class Content:
    """Everything a report shows of one folder."""

    folder: Path
    kind: str
    summary: dict = field(default_factory=dict)
    command: list | None = None
    surface: DisplaySurface | None = None
    fields: list[Field] = field(default_factory=list)
    points: list[Points] = field(default_factory=list)
    ecgs: list[Trace] = field(default_factory=list)
    images: list[tuple[str, Path]] = field(default_factory=list)
    tables: list[tuple[str, dict]] = field(default_factory=list)  # (title, flat dict) shown as key/value
    cohort: dict | None = None  # {"columns": [...], "rows": [[...]], "links": [href or None]}
    links: list[tuple[str, str]] = field(default_factory=list)  # (text, relative href)
    notes: list[str] = field(default_factory=list)


def read_json(path: Path) -> dict:
    """A JSON object from ``path`` (an error naming the file when it is not one)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputFileError(f"{where(str(path), 'json')}: expected a JSON object ({exc})") from None
    if not isinstance(data, dict):
        raise InputFileError(f"{where(str(path), 'json')}: expected a JSON object, got {type(data).__name__}")
    return data


def folder_kind(folder) -> str:
    """The kind of run folder ``folder`` is (one of :data:`KINDS`), from its files."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(f"{where(str(folder), 'DIR')}: expected a run folder, got no folder")
    summary = read_json(folder / "summary.json") if (folder / "summary.json").is_file() else {}
    if (folder / "cohort.csv").is_file():
        return "cohort"
    if (folder / "ecg_clinical.csv").is_file() or "configurations" in summary:
        return "twin"
    if any(p.is_dir() and (p / "summary.json").is_file() for p in folder.glob("particle_*")):
        return "twin_particles"
    if summary.get("kind") == "virtual_patient" or (folder / "truth_lat.vtu").is_file():
        return "virtual_patient"
    if (folder / "score.json").is_file():
        return "score"
    if (folder / "lat_uncertainty.vtu").is_file() or (folder / "ecg_band.csv").is_file():
        return "predict"
    if (folder / "posterior.npz").is_file():
        return "inference"
    raise InputFileError(
        f"{where(str(folder), 'files')}: not a purkinfer run folder: expected posterior.npz (inference), "
        "lat_uncertainty.vtu (predict), ecg_clinical.csv (twin), truth_lat.vtu (virtual patient), "
        "score.json (score) or cohort.csv (cohort)"
    )


def read_vtu(path: Path):
    """(nodes (N, 3), tetrahedra (T, 4), point fields) of a tetrahedral VTU."""
    import meshio

    try:
        mesh = meshio.read(path)
    except Exception as exc:  # noqa: BLE001 -- meshio raises many types on a bad file
        raise InputFileError(f"{where(str(path), 'vtu')}: cannot read the mesh ({type(exc).__name__}: {exc})") from None
    tets = [c.data for c in mesh.cells if c.type == "tetra"]
    if not tets:
        raise InputFileError(f"{where(str(path), 'cells')}: expected tetrahedra")
    return np.asarray(mesh.points, float), np.concatenate(tets), {k: np.asarray(v) for k, v in mesh.point_data.items()}


def read_polylines(path: Path):
    """(points (K, 3), lines, verts, point fields) of the ASCII VTK PolyData purkinfer writes
    (:func:`purkinfer.geometry.vtk_io.polydata_xml`); ``lines``/``verts``: index arrays."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise InputFileError(f"{where(str(path), 'xml')}: not a VTK XML file ({exc})") from None
    piece = root.find("PolyData/Piece")
    if piece is None:
        raise InputFileError(f"{where(str(path), 'Piece')}: no PolyData piece")

    def array(node, name):
        if node is None or node.get("format") != "ascii":
            raise InputFileError(f"{where(str(path), name)}: expected an ascii DataArray")
        return np.array((node.text or "").split(), dtype=np.float64)

    pts = array(piece.find("Points/DataArray"), "Points").reshape(-1, 3)
    cells = {}
    for tag in ("Lines", "Verts"):
        block = piece.find(tag)
        if block is None:
            cells[tag] = []
            continue
        conn = array(block.find("DataArray[@Name='connectivity']"), tag + ".connectivity").astype(np.int64)
        offsets = array(block.find("DataArray[@Name='offsets']"), tag + ".offsets").astype(np.int64)
        cells[tag] = np.split(conn, offsets[:-1]) if len(offsets) else []
    fields = {a.get("Name"): array(a, a.get("Name")) for a in piece.findall("PointData/DataArray")}
    return pts, cells["Lines"], cells["Verts"], fields


def read_ecg(path: Path, name: str) -> Trace:
    """An ECG CSV (``time_ms`` and one column per lead) as a :class:`Trace`."""
    from ...signals import ECG

    ecg = ECG.from_csv(path)
    return Trace(name, np.asarray(ecg.time_ms, float), tuple(ecg.leads), np.asarray(ecg.data[0], float))


def read_band(path: Path) -> Trace:
    """``ecg_band.csv`` (``time_ms``, ``<lead>_median``, ``_q05``, ``_q95``) as a median trace with its band."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0] if rows else []
    if not head or head[0] != "time_ms" or (len(head) - 1) % 3:
        raise InputFileError(f"{where(str(path), 'header')}: expected time_ms then <lead>_median, _q05, _q95 per lead")
    try:
        values = np.array([[float(v) for v in r] for r in rows[1:] if r], dtype=float)
    except ValueError as exc:
        raise InputFileError(f"{where(str(path), 'values')}: expected numbers ({exc})") from None
    leads = tuple(h[: -len("_median")] for h in head[1::3])
    cube = values[:, 1:].T.reshape(len(leads), 3, -1)  # lead, (median, q05, q95), time
    return Trace("posterior median", values[:, 0], leads, cube[:, 0], np.stack([cube[:, 1], cube[:, 2]]))


def read_twin_band(path: Path) -> list[Trace]:
    """A twin population's ``ecg_band.csv`` (``configuration``, ``time_ms``, then per lead
    ``<lead>_median``, ``_q05``, ``_q95``, ``_mean``): one median trace with its 5-95 % band per
    configuration."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0] if rows else []
    if head[:2] != ["configuration", "time_ms"] or (len(head) - 2) % 4:
        raise InputFileError(
            f"{where(str(path), 'header')}: expected configuration, time_ms, then <lead>_median, _q05, _q95, _mean per lead"
        )
    leads = tuple(h[: -len("_median")] for h in head[2::4])
    traces = []
    for name in dict.fromkeys(r[0] for r in rows[1:] if r):
        try:
            values = np.array([[float(v) for v in r[1:]] for r in rows[1:] if r and r[0] == name], dtype=float)
        except ValueError as exc:
            raise InputFileError(f"{where(str(path), 'values')}: expected numbers ({exc})") from None
        cube = values[:, 1:].T.reshape(len(leads), 4, -1)  # lead, (median, q05, q95, mean), time
        band = np.stack([cube[:, 1], cube[:, 2]])
        traces.append(Trace(f"twin population median, {name}", values[:, 0], leads, cube[:, 0], band))
    return traces


def read_cohort_table(folder: Path) -> dict:
    """``cohort.csv`` as columns, rows (strings) and each row's link to its job's report."""
    path = folder / "cohort.csv"
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or "job" not in rows[0]:
        raise InputFileError(f"{where(str(path), 'header')}: expected a 'job' column")
    columns, body = rows[0], [r for r in rows[1:] if r]
    j = columns.index("job")
    links = [f"{r[j]}/report.html" if (folder / r[j] / "summary.json").is_file() else None for r in body]
    return {"columns": columns, "rows": body, "links": links}


def add_images(content: Content) -> None:
    """The run's PNG figures (:data:`FIGURES`) that exist in its folder."""
    for name, caption in FIGURES.items():
        if (content.folder / name).is_file():
            content.images.append((caption, content.folder / name))


def add_mesh(content: Content, nodes, tetrahedra, source: str, *, max_triangles: int | None = None) -> DisplaySurface:
    """Set the display surface of ``content`` from a mesh (see :func:`display_surface`)."""
    from .surface import MAX_TRIANGLES

    content.surface = display_surface(nodes, tetrahedra, max_triangles=max_triangles or MAX_TRIANGLES, source=source)
    return content.surface


def add_field(content: Content, key: str, label: str, unit: str, node_values) -> None:
    """A node field (N,) carried to the display vertices; non-finite values are refused."""
    v = np.asarray(node_values, float)
    if not np.all(np.isfinite(v)):
        raise InputFileError(f"{where(str(content.folder), key)}: {int((~np.isfinite(v)).sum())} non-finite node values")
    content.fields.append(Field(key, label, unit, content.surface.carry(v)))
