"""Export: VTK XML PolyData (.vtp) for viewers, and a plain-text network for monodomain codes.

- :func:`write_network_vtp`: the tree as polylines (one per unbranched chain) with point data
  ``lat`` (ms), ``ventricle`` (0 LV, 1 RV, 2 junction), ``is_pmj`` (0/1) and ``heart_node``.
- :func:`write_points_vtp`: candidate roots as vertices with ``lat``, ``ventricle``, ``node``.
- :func:`write_network_text` / :func:`read_network_text`: the text format below, in mm and ms::

      # purkinfer purkinje network 1
      # units: length mm, time ms; indices 0-based
      nodes M
      x y z lat ventricle heart_node        (M lines)
      edges E
      parent child                          (E lines)
      pmjs P
      node                                  (P lines)

  Floats are written with 17 significant digits, so a round trip is exact.

- :func:`write_full_network_vtp`: a :class:`~purkinfer.conduction.full_network.FullNetwork` as
  polylines with point data ``lat``, ``ventricle``, ``is_pmj``, ``target_lat`` and ``lat_error``
  (ms, NaN off the PMJs), ``generation``, ``branch_kind`` (0 minimal, 1 intermediate, 2 active)
  and ``heart_node``.
- :func:`write_monoalg3d_network` / :func:`write_monoalg3d_pmjs`: the legacy-VTK files the
  MonoAlg3D Purkinje module reads (``[purkinje] network_file`` and ``pmj_location_file``), in
  **micrometres** (MonoAlg3D's length unit; lengths here are mm, so coordinates are x1000):

      # vtk DataFile Version 3.0                # network_file
      ...
      DATASET POLYDATA
      POINTS M float                          (x y z in um, M lines)
      LINES E 3E                              ("2 parent child", E lines)

  No POINT_DATA in the network file: MonoAlg3D would read any as per-point conductivities. The
  PMJ file holds the PMJ positions as VERTICES and, as point data, ``Rpmj`` (kOhm) and
  ``Nmin_pmj`` (tissue cells coupled), in that order, which is how MonoAlg3D reads them. It
  activates the network terminal nearest to each listed PMJ. :func:`purkinfer.geometry.vtk_io.read_legacy_polydata`
  reads both back.

The VTP files are ASCII, written by :func:`purkinfer.geometry.vtk_io.polydata_xml`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputFileError
from ..geometry.vtk_io import polydata_xml
from .network import PurkinjeNetwork

TEXT_MAGIC = "# purkinfer purkinje network 1"


def network_chains(network: PurkinjeNetwork) -> list[np.ndarray]:
    """Decompose the tree into maximal unbranched chains (each a node sequence, parent first)."""
    m = network.n_nodes
    children = [[] for _ in range(m)]
    for p, c in network.edges:
        children[int(p)].append(int(c))
    chains = []
    starts = [0]
    while starts:
        s = starts.pop()
        for c in children[s]:
            chain = [s, c]
            while len(children[chain[-1]]) == 1:
                chain.append(children[chain[-1]][0])
            starts.append(chain[-1])
            chains.append(np.asarray(chain, dtype=np.int64))
    return chains


def write_network_vtp(network: PurkinjeNetwork, path: str | Path) -> Path:
    """Write ``network`` as polylines (see module docstring); returns the path."""
    path = Path(path)
    xml = polydata_xml(
        network.points,
        {
            "lat": (network.lat, "Float64"),
            "ventricle": (network.ventricle, "Int8"),
            "is_pmj": (network.is_pmj.astype(np.uint8), "UInt8"),
            "heart_node": (network.heart_node, "Int64"),
        },
        lines=network_chains(network),
    )
    path.write_text(xml)
    return path


def write_points_vtp(points: np.ndarray, path: str | Path, **fields) -> Path:
    """Write (K, 3) points as vertices with point fields ``name=(values, vtk type)`` or arrays."""
    path = Path(path)
    data = {}
    for name, value in fields.items():
        if isinstance(value, tuple):
            data[name] = value
        else:
            arr = np.asarray(value)
            data[name] = (arr, "Float64" if arr.dtype.kind == "f" else "Int64")
    verts = [np.array([i]) for i in range(len(points))]
    path.write_text(polydata_xml(np.asarray(points, dtype=np.float64), data, verts=verts))
    return path


def write_network_text(network: PurkinjeNetwork, path: str | Path) -> Path:
    """Write the plain-text network format (module docstring)."""
    path = Path(path)
    lines = [TEXT_MAGIC, "# units: length mm, time ms; indices 0-based", f"nodes {network.n_nodes}"]
    for (x, y, z), t, v, h in zip(network.points, network.lat, network.ventricle, network.heart_node):
        lines.append(f"{x:.17g} {y:.17g} {z:.17g} {t:.17g} {int(v)} {int(h)}")
    lines.append(f"edges {len(network.edges)}")
    lines += [f"{int(a)} {int(b)}" for a, b in network.edges]
    pmjs = network.pmj_nodes
    lines.append(f"pmjs {len(pmjs)}")
    lines += [str(int(i)) for i in pmjs]
    path.write_text("\n".join(lines) + "\n")
    return path


@dataclass(frozen=True)
class NetworkFile:
    """A network read back from the text format (arrays as in :class:`PurkinjeNetwork`)."""

    points: np.ndarray  # (M, 3) mm
    lat: np.ndarray  # (M,) ms
    ventricle: np.ndarray  # (M,) int8
    heart_node: np.ndarray  # (M,) int64
    edges: np.ndarray  # (E, 2) int64 (parent, child)
    pmjs: np.ndarray  # (P,) int64


def read_network_text(path: str | Path) -> NetworkFile:
    """Read :func:`write_network_text` output; malformed files raise :class:`InputFileError`."""
    path = Path(path)
    try:
        rows = [ln.strip() for ln in path.read_text().splitlines()]
    except FileNotFoundError:
        raise InputFileError(f"{path}: field 'network': file not found") from None
    if not rows or rows[0] != TEXT_MAGIC:
        raise InputFileError(f"{path}: field 'header': expected first line {TEXT_MAGIC!r}")
    rows = [r for r in rows if r and not r.startswith("#")]
    pos = 0

    def block(name: str, width: int):
        nonlocal pos
        if pos >= len(rows):
            raise InputFileError(f"{path}: field '{name}': section missing")
        head = rows[pos].split()
        if len(head) != 2 or head[0] != name or not head[1].isdigit():
            raise InputFileError(f"{path}: field '{name}': expected '{name} <count>', got {rows[pos]!r}")
        count = int(head[1])
        body = rows[pos + 1 : pos + 1 + count]
        if len(body) != count:
            raise InputFileError(f"{path}: field '{name}': expected {count} lines, got {len(body)}")
        try:
            arr = np.array([[float(x) for x in r.split()] for r in body], dtype=np.float64).reshape(count, -1)
        except ValueError as exc:
            raise InputFileError(f"{path}: field '{name}': not numbers ({exc})") from None
        if count and arr.shape[1] != width:
            raise InputFileError(f"{path}: field '{name}': expected {width} columns, got {arr.shape[1]}")
        pos += 1 + count
        return arr.reshape(count, width)

    nodes = block("nodes", 6)
    edges = block("edges", 2).astype(np.int64)
    pmjs = block("pmjs", 1).astype(np.int64).ravel()
    m = len(nodes)
    for name, idx in (("edges", edges), ("pmjs", pmjs)):
        if idx.size and (idx.min() < 0 or idx.max() >= m):
            raise InputFileError(f"{path}: field '{name}': node index out of range [0, {m})")
    return NetworkFile(
        points=nodes[:, :3].copy(),
        lat=nodes[:, 3].copy(),
        ventricle=nodes[:, 4].astype(np.int8),
        heart_node=nodes[:, 5].astype(np.int64),
        edges=edges,
        pmjs=pmjs,
    )


UM_PER_MM = 1000.0  #: MonoAlg3D lengths are micrometres


def write_full_network_vtp(full, path: str | Path) -> Path:
    """Write a :class:`~purkinfer.conduction.full_network.FullNetwork` as polylines (module docstring)."""
    path = Path(path)
    net = full.network
    xml = polydata_xml(
        net.points,
        {
            "lat": (net.lat, "Float64"),
            "ventricle": (net.ventricle, "Int8"),
            "is_pmj": (net.is_pmj.astype(np.uint8), "UInt8"),
            "target_lat": (full.target_lat, "Float64"),
            "lat_error": (full.lat_error, "Float64"),
            "generation": (full.generation, "Int64"),
            "branch_kind": (full.branch_kind, "Int8"),
            "heart_node": (net.heart_node, "Int64"),
        },
        lines=network_chains(net),
    )
    path.write_text(xml)
    return path


def _legacy_points(points_mm: np.ndarray) -> list[str]:
    um = np.asarray(points_mm, dtype=np.float64) * UM_PER_MM
    return [f"POINTS {len(um)} float"] + [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in um]


def write_monoalg3d_network(network: PurkinjeNetwork, path: str | Path) -> Path:
    """MonoAlg3D ``network_file``: the tree as legacy-VTK POLYDATA LINES, coordinates in um.

    Point ``i`` is network node ``i`` (node 0, the His junction, is the root of the tree); each
    line is one (parent, child) edge.
    """
    path = Path(path)
    lines = ["# vtk DataFile Version 3.0", "purkinfer Purkinje network (units: um)", "ASCII", "DATASET POLYDATA"]
    lines += _legacy_points(network.points)
    lines.append(f"LINES {len(network.edges)} {3 * len(network.edges)}")
    lines += [f"2 {int(a)} {int(b)}" for a, b in network.edges]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_monoalg3d_pmjs(network: PurkinjeNetwork, path: str | Path, rpmj_kohm=1000.0, nmin_pmj=10) -> Path:
    """MonoAlg3D ``pmj_location_file``: the network's PMJs as VERTICES (um) with ``Rpmj`` (kOhm)
    and ``Nmin_pmj`` point data (scalars or (P,) arrays; MonoAlg3D defaults 1000 and 10)."""
    path = Path(path)
    pmj = network.pmj_nodes
    p = pmj.size
    rpmj = np.broadcast_to(np.asarray(rpmj_kohm, dtype=np.float64), (p,))
    nmin = np.broadcast_to(np.asarray(nmin_pmj), (p,))
    if not (np.isfinite(rpmj).all() and (rpmj > 0).all()):
        raise InputFileError(f"{path}: field 'Rpmj': expected positive resistances (kOhm)")
    if not (np.asarray(nmin) >= 1).all() or not np.all(np.mod(nmin, 1) == 0):
        raise InputFileError(f"{path}: field 'Nmin_pmj': expected positive integers")
    lines = ["# vtk DataFile Version 3.0", "purkinfer PMJ locations (units: um)", "ASCII", "DATASET POLYDATA"]
    lines += _legacy_points(network.points[pmj])
    lines.append(f"VERTICES {p} {2 * p}")
    lines += [f"1 {i}" for i in range(p)]
    lines += [f"POINT_DATA {p}", "FIELD FieldData 2", f"Rpmj 1 {p} float"]
    lines += [f"{float(r):.9g}" for r in rpmj]
    lines.append(f"Nmin_pmj 1 {p} float")
    lines += [str(int(n)) for n in nmin]
    path.write_text("\n".join(lines) + "\n")
    return path
