"""``purkinfer purkinje``: candidates, root times and a minimal network for one subject, on disk.

ROOTS.json: an activation JSON (:mod:`purkinfer.forward.activation`; speeds optional, the root
times are recomputed from the conduction system) or the older ``{"roots": [node, ...]}``; 0-based
Heart node indices (any endocardial node with a Purkinje path, not only candidates); duplicates
are an error. Without it the network joins all candidates.

Writes ``DIR/candidates.vtp`` (points with ``lat``, ``ventricle``, ``node``), ``DIR/network.vtp``
(polylines with ``lat``, ``ventricle``, ``is_pmj``, ``heart_node``), ``DIR/network.txt`` (the
plain-text format of :mod:`purkinfer.conduction.export`) and ``DIR/summary.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..conduction.config import ConductionConfig
from ..conduction.export import write_network_text, write_network_vtp, write_points_vtp
from ..conduction.system import PurkinjeSystem
from ..errors import ConfigError, InputFileError
from ..forward.activation import Activation


def load_config(spec=None) -> ConductionConfig:
    """The conduction configuration of ``purkinfer purkinje --config``: a TOML path or a shipped
    name; None: the built-in 2 m/s configuration with the paper's rules."""
    from .recipes import load_conduction

    return ConductionConfig() if spec is None else load_conduction(spec)


def read_roots(path: str | Path, n_nodes: int) -> np.ndarray:
    """(R,) int64 root node indices from a ROOTS.json file (format: module docstring)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputFileError(f"{path}: field 'roots': file not found") from None
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{path}: field 'roots': not valid JSON ({exc})") from None
    roots = data.get("roots") if isinstance(data, dict) else None
    if isinstance(roots, list) and roots and all(isinstance(r, dict) for r in roots):
        try:
            roots = Activation.from_dict(data, str(path), need_speeds=False).root_nodes.tolist()
        except ConfigError as exc:
            raise InputFileError(str(exc)) from None
    if not isinstance(roots, list) or not roots:
        raise InputFileError(
            f'{path}: field \'roots\': expected {{"roots": [{{"node": i, '
            f'"time": t_ms}}, ...]}} (or {{"roots": [node, ...]}}) with at '
            "least one node"
        )
    if not all(isinstance(r, int) and not isinstance(r, bool) for r in roots):
        raise InputFileError(f"{path}: field 'roots': expected integer node indices, got {roots!r}")
    arr = np.asarray(roots, dtype=np.int64)
    bad = arr[(arr < 0) | (arr >= n_nodes)]
    if bad.size:
        raise InputFileError(f"{path}: field 'roots': node {int(bad[0])} out of range [0, {n_nodes})")
    if np.unique(arr).size != arr.size:
        raise InputFileError(f"{path}: field 'roots': duplicate node indices")
    return arr


def posterior_activation(folder, particle="best") -> Activation:
    """Particle ``particle`` (``"best"`` or an index) of an inference folder (``posterior.npz``)
    as an :class:`Activation`: every speed (fixed ones included), mesh root nodes and times."""
    from ..infer import Posterior
    from .predict import activations

    post = Posterior.load(folder)
    if particle == "best":
        i = post.best_index()
    else:
        try:
            i = int(particle)
        except ValueError:
            i = -1
        if not 0 <= i < post.n_particles:
            raise ConfigError(
                f"{folder}: field '--particle': expected 'best' or an index in [0, {post.n_particles}), got {particle!r}"
            )
    return activations(post, [i])[0]


def read_lat(path, n_nodes: int) -> np.ndarray:
    """(N,) ms: the point field ``lat`` of a VTU written for this heart (e.g. ``activation.vtu``)."""
    import meshio

    try:
        mesh = meshio.read(path)
    except (OSError, ValueError, meshio.ReadError) as exc:
        raise InputFileError(f"{path}: field 'lat': cannot read the mesh ({exc})") from None
    if "lat" not in mesh.point_data:
        raise InputFileError(f"{path}: field 'lat': no point field 'lat' (has {sorted(mesh.point_data)})")
    lat = np.asarray(mesh.point_data["lat"], dtype=np.float64).reshape(-1)
    if lat.shape != (n_nodes,):
        raise InputFileError(f"{path}: field 'lat': {lat.size} values for a heart of {n_nodes} nodes")
    if not np.isfinite(lat).all():
        raise InputFileError(f"{path}: field 'lat': {int((~np.isfinite(lat)).sum())} values are not finite")
    return lat


def run_purkinje(
    heart,
    config: ConductionConfig,
    out: str | Path,
    roots_path: str | Path | None = None,
    *,
    full: bool = False,
    full_config=None,
    lat_path=None,
    posterior=None,
    particle="best",
) -> dict:
    """Build the system, write the files, return the summary (also written to ``summary.json``).

    ``full``: also grow the full network (:func:`purkinfer.conduction.grow_full_network`) towards
    a target LAT, read from ``lat_path`` (a VTU with point field ``lat``) or simulated from
    particle ``particle`` of the inference folder ``posterior`` (whose roots are then the
    minimal network's, unless ``roots_path`` is given); ``full_config``: a FullNetworkConfig or
    a TOML path (default: the paper's parameters). Adds ``full_network.vtp``,
    ``full_network.txt``, ``monoalg3d_network.vtk``, ``monoalg3d_pmjs.vtk`` and the growth
    statistics to the summary.
    """
    from .outputs import write_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    system = PurkinjeSystem.from_config(heart, config)
    times = system.root_times(config)
    activation = None
    if full:
        if (lat_path is None) == (posterior is None):
            raise ConfigError("purkinje --full: field '--lat/--posterior': give exactly one target LAT source")
        if posterior is not None:
            activation = posterior_activation(posterior, particle).check_nodes(heart.n_nodes, str(posterior))
    if roots_path is not None or activation is not None:
        roots = read_roots(roots_path, heart.n_nodes) if roots_path is not None else activation.root_nodes
        try:
            network = system.network_for_nodes(roots, config)
        except ConfigError as exc:
            raise InputFileError(f"{roots_path}: {exc}") from None
    else:
        roots = system.candidates
        network = system.minimal_network(np.arange(system.n_candidates), config)
    write_points_vtp(
        heart.nodes[system.candidates],
        out / "candidates.vtp",
        lat=(times, "Float64"),
        ventricle=(system.candidate_ventricle, "Int8"),
        node=(system.candidates, "Int64"),
    )
    write_network_vtp(network, out / "network.vtp")
    write_network_text(network, out / "network.txt")
    if config.simultaneous:
        root_times = np.zeros(len(roots))
    else:
        root_times = system.node_path_length_mm[roots] / config.purkinje_speed
    summary = {
        "subject": heart.name,
        "config": config.name,
        "mode": config.mode,
        "purkinje_speed_mm_per_ms": None if config.simultaneous else config.purkinje_speed,
        "lv_candidates": system.n_lv,
        "rv_candidates": system.n_rv,
        "roots": [int(r) for r in roots],
        "root_times_ms": [float(t) for t in root_times],
        "network_nodes": network.n_nodes,
        "network_length_mm": network.length_mm,
        "network_crossings": network.crossings,
        "max_time_error_ms": system.root_time_error_ms(network),
        "rule_adaptations": [a.as_dict() for a in system.adaptations],
        "unreachable_nodes": system.unreachable,
    }
    if full:
        summary.update(_full_network(heart, system, network, out, full_config, lat_path, activation))
    write_json(out / "summary.json", summary)
    return summary


def _full_network(heart, system, minimal, out: Path, full_config, lat_path, activation) -> dict:
    from ..conduction import FullNetworkConfig, grow_full_network
    from ..conduction.export import write_full_network_vtp, write_monoalg3d_network, write_monoalg3d_pmjs

    if full_config is None or isinstance(full_config, (str, Path)):
        full_config = FullNetworkConfig() if full_config is None else FullNetworkConfig.from_toml(full_config)
    if lat_path is not None:
        lat = read_lat(lat_path, heart.n_nodes)
    else:
        from ..forward import Simulator
        from ..forward.activation import batch

        lat = Simulator(heart, normalise=False).simulate(*batch([activation])).lat[0].double().numpy()
    grown = grow_full_network(system, minimal, lat, full_config)
    write_full_network_vtp(grown, out / "full_network.vtp")
    write_network_text(grown.network, out / "full_network.txt")
    write_monoalg3d_network(grown.network, out / "monoalg3d_network.vtk")
    write_monoalg3d_pmjs(grown.network, out / "monoalg3d_pmjs.vtk")
    return {**grown.stats, "full_network_config": full_config.as_dict()}
