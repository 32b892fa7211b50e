"""Outputs of a monodomain run: Vm snapshots / activation maps to VTU, Purkinje activation times
on the network to VTP (polylines, point data), the PMJ delay table (CSV), and the pseudo-ECG
through the Eikonal's lead field (:class:`purkinfer.forward.ecg.PseudoECG`). Works for
:class:`~purkinfer.monodomain.solver.MonodomainResult` and, for the tissue part,
:class:`~purkinfer.monodomain.coupled.CoupledResult`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError, where
from .grid import VoxelGrid


def voxel_mesh(grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray]:
    """(points (P, 3) mm, hexahedra (n, 8) int64) of the active cubes, VTK corner order."""
    corners = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.int64)
    lattice_pts = (grid.ijk[:, None, :] + corners[None]).reshape(-1, 3)
    shape = np.asarray(grid.shape) + 1
    key = np.ravel_multi_index(lattice_pts.T, shape)
    uniq, inverse = np.unique(key, return_inverse=True)
    pts = np.stack(np.unravel_index(uniq, shape), 1) * grid.dx + grid.origin[None]
    return pts.astype(np.float64), inverse.reshape(-1, 8).astype(np.int64)


def write_vtu(path, grid: VoxelGrid, cell_data: dict[str, np.ndarray]) -> Path:
    """Write the voxel grid with per-cell fields (each (n_cells,) or (n_cells, k)) to ``path``."""
    import meshio

    n = grid.n_cells
    data = {}
    for name, values in cell_data.items():
        arr = np.asarray(values)
        if arr.shape[0] != n:
            raise ConfigError(f"{where(str(path), name)}: expected {n} values (one per cell), got {arr.shape}")
        data[name] = [np.where(np.isfinite(arr), arr, -1.0) if arr.dtype.kind == "f" else arr]
    pts, hexes = voxel_mesh(grid)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meshio.write(str(path), meshio.Mesh(pts, [("hexahedron", hexes)], cell_data=data))
    return path


def _tissue_fields(result):
    if hasattr(result, "vm_tissue"):  # CoupledResult
        return result.vm_tissue, result.tissue_activation
    return result.vm, result.activation_times


def write_snapshots(folder, grid: VoxelGrid, result, every: int = 1) -> list[Path]:
    """One VTU per stored Vm frame of ``result`` (``vm_every`` must have been set), named
    ``vm_<t in µs>.vtu``, each with ``Vm`` (mV) and ``activation_time`` (ms, −1 = never).
    For a coupled result these are the tissue fields (the network: :func:`write_purkinje_vtp`)."""
    vm, act = _tissue_fields(result)
    if vm.shape[0] == 0:
        raise ConfigError(f"{where('write_snapshots', 'result.vm')}: no Vm frames; run with vm_every=...")
    out = []
    for k in range(0, len(result.vm_times), max(1, int(every))):
        t = result.vm_times[k]
        out.append(write_vtu(Path(folder) / f"vm_{round(t * 1000):08d}.vtu", grid, {"Vm": vm[k], "activation_time": act}))
    return out


def purkinje_as_network(purkinje, lat=None):
    """A :class:`~purkinfer.conduction.PurkinjeNetwork` view of a resampled Purkinje domain (one
    network node per element, ``lat`` (n,) ms as its times, −1 where never activated;
    ``heart_node`` holds the source network node, −1 for resampled points), for the
    conduction exporters."""
    from ..conduction.config import ConductionConfig
    from ..conduction.network import PurkinjeNetwork

    n = purkinje.n_elements
    lat = np.zeros(n) if lat is None else np.asarray(lat, dtype=np.float64)
    if lat.shape != (n,):
        raise ConfigError(f"{where('purkinje_as_network', 'lat')}: expected ({n},) times, got {lat.shape}")
    return PurkinjeNetwork(
        purkinje.points,
        purkinje.network_node.astype(np.int64),
        purkinje.parent,
        purkinje.edges,
        purkinje.ventricle,
        purkinje.is_pmj,
        purkinje.path_mm,
        np.where(np.isfinite(lat), lat, -1.0),
        ConductionConfig(),
    )


def write_purkinje_vtp(path, purkinje, lat) -> Path:
    """The resampled network as VTK PolyData polylines with point data ``lat`` (ms, −1 = never),
    ``ventricle``, ``is_pmj`` and ``heart_node`` (= source network node); ``lat`` (n_elements,),
    e.g. ``CoupledResult.purkinje_activation``."""
    from ..conduction.export import write_network_vtp

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_network_vtp(purkinje_as_network(purkinje, lat), path)


PMJ_COLUMNS = (
    "pmj",
    "terminal",
    "x_mm",
    "y_mm",
    "z_mm",
    "r_pmj_kohm",
    "n_pmj",
    "purkinje_lat_ms",
    "upstream_lat_ms",
    "tissue_lat_ms",
    "first_tissue_lat_ms",
    "delay_ms",
    "direction",
    "blocked",
)


def pmj_delay_table(result) -> list[dict]:
    """One row per PMJ of a :class:`~purkinfer.monodomain.coupled.CoupledResult` (columns
    :data:`PMJ_COLUMNS`; times ms, nan where not activated)."""
    d = result.pmj_delays()
    links, pts = result.links, result.purkinje.points
    rows = []
    for k in range(links.n):
        x, y, z = pts[links.terminal[k]]
        rows.append(
            {
                "pmj": k,
                "terminal": int(links.terminal[k]),
                "x_mm": float(x),
                "y_mm": float(y),
                "z_mm": float(z),
                "r_pmj_kohm": float(links.r_pmj[k]),
                "n_pmj": int(links.n_pmj[k]),
                "purkinje_lat_ms": float(d["purkinje_lat"][k]),
                "upstream_lat_ms": float(d["upstream_lat"][k]),
                "tissue_lat_ms": float(d["tissue_lat"][k]),
                "first_tissue_lat_ms": float(d["first_tissue_lat"][k]),
                "delay_ms": float(d["delay"][k]),
                "direction": str(d["direction"][k]),
                "blocked": bool(d["blocked"][k]),
            }
        )
    return rows


def write_pmj_delays(path, result) -> Path:
    """:func:`pmj_delay_table` as CSV (header row, ``nan`` for missing times)."""
    import csv

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=PMJ_COLUMNS)
        w.writeheader()
        w.writerows(pmj_delay_table(result))
    return path


def heart_to_grid_map(grid: VoxelGrid, heart) -> np.ndarray:
    """(N,) the voxel cell nearest to each heart node (to sample voxel fields on the heart)."""
    return grid.nearest_cell(heart.nodes)


def pseudo_ecg(ecg_operator, grid: VoxelGrid, heart, vm: np.ndarray, vm_times: np.ndarray):
    """:class:`purkinfer.signals.ECG` from voxel Vm frames through the Eikonal's lead field.

    Vm is sampled at each heart node from its nearest voxel, then weighted by the same lead field.

    Args:
        ecg_operator: a :class:`purkinfer.forward.ecg.PseudoECG` built on ``heart``.
        grid: the voxel grid the frames live on.
        heart: the heart whose nodes sample the frames (the one ``ecg_operator`` was built on).
        vm: (T, n_cells) mV.
        vm_times: (T,) ms, uniformly spaced (their spacing sets the ECG's sampling rate).
    """
    vm = np.asarray(vm)
    times = np.asarray(vm_times, dtype=np.float64)
    if vm.ndim != 2 or vm.shape[1] != grid.n_cells or len(times) != vm.shape[0] or len(times) < 2:
        raise ConfigError(
            f"{where('pseudo_ecg', 'vm')}: expected (T >= 2, {grid.n_cells}) frames with T times, "
            f"got {vm.shape} and {times.shape}"
        )
    step = np.diff(times)
    if np.ptp(step) > 1e-6 * step.mean():
        raise ConfigError(f"{where('pseudo_ecg', 'vm_times')}: frames must be uniformly spaced")
    node_vm = vm[:, heart_to_grid_map(grid, heart)]
    return ecg_operator.from_vm(node_vm, sampling_hz=1000.0 / float(step.mean()))
