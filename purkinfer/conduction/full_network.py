"""The full Purkinje network: the minimal network grown into a dense, LAT-consistent tree.

Paper section 2.7 and Appendix 8.5 (Algorithm A1, the extra branching of Arantes Berg et al.
2023)::

    system = PurkinjeSystem(heart)                              # once per heart
    minimal = system.minimal_network(roots, pk200)              # the inferred roots
    full = grow_full_network(system, minimal, lat, FullNetworkConfig())   # lat: (N,) ms
    full.network                    # PurkinjeNetwork: minimal nodes first (unchanged), then grown
    full.candidates                 # every PMJ candidate: target, achieved LAT, connected or not
    full.stats["pmj_within_threshold_fraction"]

Per ventricle (LV then RV; they stay joined at the His through the minimal network's junction):

1. PMJ candidates (:mod:`~purkinfer.conduction.pmj`): geodesic Poisson-disk samples at 5 mm
   (dense region) and 10 mm (sparse region) below the ceiling ``ab <= 0.8``; candidates already on
   the minimal network are left out (they could not be terminals) and counted.
2. Growth (:class:`~purkinfer.conduction.growth.VentricleGrower`): the dense region first, then the
   sparse region; intermediate branches (CF_i: least added length over the N_i nearest feasible
   attachment points, or with ``intermediate_cost = "lat"`` the least LAT error there) to a
   space-filling terminal cloud (``intermediate_spacing_mm``, never on a PMJ candidate) visited
   outward from the bundle's apex point, and every L_rate branches a sweep that connects each
   pending PMJ by the branch, among its N_a nearest feasible attachment points, with the least
   LAT error (CF_a), only if that error is below L_error. Every branch is a surface geodesic of
   at most l_d (PMJ branches: ``active_branch_length_mm``, default l_d). No forced
   post-processing: PMJs that never meet the tolerance stay unconnected and are reported.
3. With ``prune`` the intermediate branches that lead to no PMJ are removed (the "minimum
   network" of Shocker; times are unaffected).

The target LAT is on the network's clock (His points at 0 ms). With ``lat_offset_ms="roots"``
(default) a constant offset is removed first: the median over the minimal network's roots of
``target - network time``, which is 0 for an Eikonal fired at the roots' network times and the
onset shift for an onset-aligned map (what ``Simulator`` returns). Pass a number to fix it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, where
from ..geometry.fast_endocardium import dense_endocardium
from .candidates import sample_candidates
from .full_config import FullNetworkConfig
from .growth import (
    ACTIVE,
    INTERMEDIATE,
    MINIMAL,
    NetworkBuilder,
    VentricleGrower,
    visiting_order,
)
from .network import PurkinjeNetwork, times_from_distance
from .pmj import REGIONS, endocardial_areas, graph_dense, sample_pmj_candidates

_SRC = "grow_full_network"


@dataclass(frozen=True, eq=False)
class PMJCandidates:
    """All PMJ candidates of a growth, connected or not.

    Attributes:
        heart_node: (P,) int64 Heart node. ventricle: (P,) int8 0 LV, 1 RV. dense: (P,) bool.
        target_lat: (P,) ms, on the network clock (offset removed).
        network_node: (P,) int64 index into the full network, -1 if not connected.
        achieved_lat: (P,) ms Purkinje time at the PMJ, NaN if not connected.
    """

    heart_node: np.ndarray
    ventricle: np.ndarray
    dense: np.ndarray
    target_lat: np.ndarray
    network_node: np.ndarray
    achieved_lat: np.ndarray

    @property
    def connected(self) -> np.ndarray:
        """(P,) bool."""
        return self.network_node >= 0

    @property
    def lat_error(self) -> np.ndarray:
        """(P,) ms achieved - target (NaN where not connected)."""
        return self.achieved_lat - self.target_lat


@dataclass(frozen=True, eq=False)
class FullNetwork:
    """A grown Purkinje network and how well its PMJs meet the target LAT.

    Attributes:
        network: the tree (:class:`PurkinjeNetwork`); its first ``minimal.n_nodes`` nodes are the
            minimal network's, unchanged; ``is_pmj`` marks the roots and the connected PMJs.
        minimal: the network it was grown from.
        target_lat: (M,) ms target at each PMJ (roots included), NaN elsewhere.
        lat_error: (M,) ms network time - target at each PMJ, NaN elsewhere.
        generation: (M,) int 0 for the minimal network, else 1 + that of the attachment node.
        branch_kind: (M,) int8 0 minimal, 1 intermediate, 2 active (PMJ) branch.
        branch: (M,) int64 index of the grown branch that added the node (-1: minimal network);
            a branch is one geodesic from its attachment node, at most ``l_d`` long.
        candidates: :class:`PMJCandidates`.
        stats: summary (see :func:`grow_full_network`).
        config: the :class:`FullNetworkConfig` used.
    """

    network: PurkinjeNetwork
    minimal: PurkinjeNetwork
    target_lat: np.ndarray
    lat_error: np.ndarray
    generation: np.ndarray
    branch_kind: np.ndarray
    branch: np.ndarray
    candidates: PMJCandidates
    stats: dict
    config: FullNetworkConfig

    @property
    def pmj_heart_nodes(self) -> np.ndarray:
        """(P,) Heart nodes of every PMJ (roots + connected candidates), for an Eikonal."""
        return self.network.heart_node[self.network.is_pmj]

    @property
    def pmj_times(self) -> np.ndarray:
        """(P,) ms Purkinje time at those PMJs (network clock)."""
        return self.network.lat[self.network.is_pmj]

    def summary(self) -> dict:
        """JSON-ready summary: :attr:`stats` plus the configuration (``config``) and the Purkinje
        speed's configuration name (``conduction``); for ``summary.json``."""
        return {
            **self.stats,
            "config": self.config.as_dict(),
            "conduction": self.network.config.name,
        }


@dataclass(frozen=True, eq=False)
class VentricleInputs:
    """What the growth of one ventricle starts from (local node indices of ``tree.graph``).

    Attributes:
        code: 0 LV, 1 RV. tree: its :class:`~purkinfer.conduction.tree.VentricleTree`.
        target: (n,) ms target LAT on the local nodes (network clock).
        pmj_local: (P,) PMJ candidates; pmj_dense: (P,) bool.
        phases: ``[(dense cloud in visiting order, dense PMJ mask), (sparse ..., sparse mask)]``.
        on_minimal: candidates dropped because the minimal network runs through them.
        without_target: candidates dropped for a non-finite target.
    """

    code: int
    tree: object
    target: np.ndarray
    pmj_local: np.ndarray
    pmj_dense: np.ndarray
    phases: list
    on_minimal: int
    without_target: int


def growth_inputs(system, minimal: PurkinjeNetwork, target: np.ndarray, config: FullNetworkConfig):
    """Per-ventricle :class:`VentricleInputs` (PMJ candidates, ordered intermediate clouds) for a
    target already on the network clock; deterministic for ``config.seed``."""
    rng = np.random.default_rng(config.seed)
    out = []
    for code in (0, 1):
        tree = system.trees[code]
        g = tree.graph
        dense = graph_dense(g)
        eligible = g.main & (g.ab <= config.max_ab)
        mine = np.isin(g.nodes, minimal.heart_node[minimal.ventricle == code])
        local, is_dense = sample_pmj_candidates(g, eligible, dense, config.dense_spacing_mm, config.sparse_spacing_mm)
        keep = ~mine[local]
        on_minimal = int((~keep).sum())
        local, is_dense = local[keep], is_dense[keep]
        t_local = target[g.nodes]
        finite = np.isfinite(t_local[local])
        local, is_dense = local[finite], is_dense[finite]
        free = eligible & ~mine
        free[local] = False  # the cloud never sits on a PMJ candidate
        phases = []
        for region, mask in ((dense, is_dense), (~dense, ~is_dense)):
            cloud = sample_candidates(g, free & region, config.intermediate_spacing_mm)
            order = visiting_order(g, tree.bundle.apex, cloud, config.intermediate_spacing_mm, rng)
            phases.append((order, mask))
        out.append(VentricleInputs(code, tree, t_local, local, is_dense, phases, on_minimal, int((~finite).sum())))
    return out


def _offset(minimal: PurkinjeNetwork, target: np.ndarray, lat_offset_ms) -> float:
    if isinstance(lat_offset_ms, str):
        if lat_offset_ms != "roots":
            raise ConfigError(f"{where(_SRC, 'lat_offset_ms')}: expected 'roots' or a number, got {lat_offset_ms!r}")
        roots = minimal.pmj_nodes
        diff = target[minimal.heart_node[roots]] - minimal.lat[roots]
        diff = diff[np.isfinite(diff)]
        if diff.size == 0:
            raise ConfigError(f"{where(_SRC, 'target_lat')}: no finite target LAT at the minimal network's roots")
        return float(np.median(diff))
    value = float(lat_offset_ms)
    if not np.isfinite(value):
        raise ConfigError(f"{where(_SRC, 'lat_offset_ms')}: expected a finite number, got {lat_offset_ms!r}")
    return value


def grow_full_network(
    system,
    minimal: PurkinjeNetwork,
    target_lat,
    config: FullNetworkConfig | None = None,
    *,
    lat_offset_ms="roots",
) -> FullNetwork:
    """Grow ``minimal`` into the full network (module docstring) against ``target_lat``.

    Args:
        system: the heart's :class:`~purkinfer.conduction.PurkinjeSystem` (surface graphs, bundles).
        minimal: the minimal network (``system.minimal_network``); its configuration sets the
            Purkinje speed (mode ``"purkinje"`` required).
        target_lat: (N,) ms target LAT on the Heart nodes (e.g. an Eikonal solution).
        config: growth parameters (default: the paper's).
        lat_offset_ms: ``"roots"`` (estimate the clock offset at the roots) or a number (ms)
            subtracted from ``target_lat``.

    Returns:
        :class:`FullNetwork`; ``stats`` holds ``pmj_candidates``, ``pmj_connected``,
        ``pmj_within_threshold_fraction``, ``pmj_lat_error_ms`` {mean, max} (|error| over connected
        candidates), ``pmj_count`` and ``pmj_density_per_mm2`` per lv_dense / lv_sparse /
        rv_dense / rv_sparse (every PMJ, roots included, over the endocardial area below the
        ceiling, ``area_mm2``), ``pmj_on_minimal_network``, ``full_length_mm``,
        ``minimal_length_mm``, ``branches`` (grown branches kept), ``branches_grown``,
        ``searches`` (local Dijkstras run), ``target_lat_offset_ms`` and ``wall_time_s``.
    """
    start = time.perf_counter()
    config = config or FullNetworkConfig()
    if not isinstance(config, FullNetworkConfig):
        raise ConfigError(f"{where(_SRC, 'config')}: expected a FullNetworkConfig, got {type(config).__name__}")
    if minimal.config.simultaneous:
        raise ConfigError(
            f"{where(minimal.config.source, 'mode')}: a full network needs Purkinje conduction "
            "(mode = 'purkinje' with a purkinje_speed); simultaneous roots have no network times"
        )
    heart = system.heart
    target = np.asarray(target_lat, dtype=np.float64)
    if target.shape != (heart.n_nodes,):
        raise ConfigError(f"{where(_SRC, 'target_lat')}: expected shape ({heart.n_nodes},) ms, got {target.shape}")
    offset = _offset(minimal, target, lat_offset_ms)
    target = target - offset
    speed = float(minimal.config.purkinje_speed)
    builder = NetworkBuilder(minimal)
    inputs = growth_inputs(system, minimal, target, config)
    cand_node, cand_vent, cand_dense, cand_target, cand_net = [], [], [], [], []
    searches = 0
    for vin in inputs:
        g = vin.tree.graph
        grower = VentricleGrower(builder, vin.code, vin.tree, vin.target, vin.pmj_local, vin.pmj_dense, speed, config)
        grower.grow(vin.phases)
        searches += grower.search.calls
        cand_node.append(g.nodes[vin.pmj_local])
        cand_vent.append(np.full(vin.pmj_local.size, vin.code, np.int8))
        cand_dense.append(vin.pmj_dense)
        cand_target.append(vin.target[vin.pmj_local])
        cand_net.append(grower.pmj_net)
    on_minimal = sum(v.on_minimal for v in inputs)
    dropped_nan = sum(v.without_target for v in inputs)

    kind = np.asarray(builder.kind, np.int8)
    parent = np.asarray(builder.parent, np.int64)
    is_pmj = np.asarray(builder.is_pmj, bool)
    m = parent.size
    keep = np.ones(m, bool)
    if config.prune:
        needed = is_pmj | (kind == MINIMAL)
        for i in range(m - 1, 0, -1):  # children always come after their parent
            if needed[i]:
                needed[parent[i]] = True
        keep = needed
    new_id = np.cumsum(keep) - 1
    old = np.flatnonzero(keep)
    par = parent[old]
    par = np.where(par >= 0, new_id[np.maximum(par, 0)], -1)
    points = np.asarray(builder.points)[old]
    dist = np.asarray(builder.distance)[old]
    heart_node = np.asarray(builder.heart_node, np.int64)[old]
    ventricle = np.asarray(builder.ventricle, np.int8)[old]
    is_pmj = is_pmj[old]
    edges = np.stack([par[1:], np.arange(1, old.size)], axis=1).astype(np.int64)
    lat = times_from_distance(dist, minimal.config)
    lat[: minimal.n_nodes] = minimal.lat  # the minimal network's times, bit for bit
    network = PurkinjeNetwork(points, heart_node, par, edges, ventricle, is_pmj, dist, lat, minimal.config)

    cand_net = np.concatenate(cand_net)
    cand_net = np.where(cand_net >= 0, new_id[np.maximum(cand_net, 0)], -1)
    achieved = np.where(cand_net >= 0, lat[np.maximum(cand_net, 0)], np.nan)
    candidates = PMJCandidates(
        heart_node=np.concatenate(cand_node).astype(np.int64),
        ventricle=np.concatenate(cand_vent),
        dense=np.concatenate(cand_dense),
        target_lat=np.concatenate(cand_target),
        network_node=cand_net,
        achieved_lat=achieved,
    )
    node_target = np.full(old.size, np.nan)
    node_target[is_pmj] = target[heart_node[is_pmj]]
    lat_error = lat - node_target

    kinds = kind[old]
    branch = np.asarray(builder.branch, np.int64)[old]
    stats = _stats(heart, network, minimal, candidates, kinds, config)
    stats.update(
        pmj_on_minimal_network=on_minimal,
        pmj_without_target=dropped_nan,
        branches=int(np.unique(branch[branch >= 0]).size),
        branches_grown=int(builder.n_branches),
        searches=int(searches),
        target_lat_offset_ms=offset,
        purkinje_speed=speed,
        wall_time_s=time.perf_counter() - start,
    )
    return FullNetwork(
        network=network,
        minimal=minimal,
        target_lat=node_target,
        lat_error=lat_error,
        generation=np.asarray(builder.generation, np.int64)[old],
        branch_kind=kinds,
        branch=branch,
        candidates=candidates,
        stats=stats,
        config=config,
    )


def _stats(heart, network, minimal, cand: PMJCandidates, kinds, config) -> dict:
    conn = cand.connected
    err = np.abs(cand.lat_error[conn])
    p = int(cand.heart_node.size)
    dense = dense_endocardium(heart.ab, heart.rt, heart.lv_endocardium, heart.rv_endocardium)
    pmj = network.heart_node[network.is_pmj]
    vent = network.ventricle[network.is_pmj]
    counts = {
        "lv_dense": int(((vent == 0) & dense[pmj]).sum()),
        "lv_sparse": int(((vent == 0) & ~dense[pmj]).sum()),
        "rv_dense": int(((vent == 1) & dense[pmj]).sum()),
        "rv_sparse": int(((vent == 1) & ~dense[pmj]).sum()),
    }
    areas = endocardial_areas(heart, config.max_ab)
    density = {r: (counts[r] / areas[r] if areas[r] > 0 else float("nan")) for r in REGIONS}
    fraction = {}
    for code, name in ((0, "lv"), (1, "rv")):
        for flag, region in ((True, "dense"), (False, "sparse")):
            sel = (cand.ventricle == code) & (cand.dense == flag)
            fraction[f"{name}_{region}"] = float(conn[sel].mean()) if sel.any() else float("nan")
    return {
        "pmj_candidates": p,
        "pmj_connected": int(conn.sum()),
        "pmj_within_threshold_fraction": float(conn.sum() / p) if p else float("nan"),
        "pmj_connected_fraction_by_region": fraction,
        "pmj_lat_error_ms": {
            "mean": float(err.mean()) if err.size else float("nan"),
            "max": float(err.max()) if err.size else float("nan"),
        },
        "pmj_count": counts,
        "area_mm2": areas,
        "pmj_density_per_mm2": density,
        "full_length_mm": network.length_mm,
        "minimal_length_mm": minimal.length_mm,
        "nodes": network.n_nodes,
        "intermediate_nodes": int((kinds == INTERMEDIATE).sum()),
        "active_nodes": int((kinds == ACTIVE).sum()),
    }
