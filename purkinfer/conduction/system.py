"""The conduction system of one heart: candidate roots, their His->root paths and times, networks.

Build it once per heart; everything an inference needs afterwards is array look-ups::

    system = PurkinjeSystem(heart, rules=DEFAULT_RULES, lv_spacing_mm=15, rv_spacing_mm=25)
    system.candidates            # (K,) Heart node indices, LV first
    system.candidate_ventricle   # (K,) 0 = LV, 1 = RV
    system.path_length_mm        # (K,) His->candidate path length (mm)
    system.root_times(config)    # (K,) ms
    system.minimal_network([0, 3, 7])   # PurkinjeNetwork for candidates 0, 3 and 7
    system.adaptations           # how the rules adapted to this geometry (empty: as written)
"""

from __future__ import annotations

import logging
from functools import cached_property

import numpy as np
from scipy.sparse import csgraph

from ..errors import ConfigError, GeometryError, where
from .bullseye import bullseye_segments
from .candidates import sample_candidates
from .config import ConductionConfig
from .network import PurkinjeNetwork, build_network, length_from_his, times_from_distance
from .rules import DEFAULT_RULES, RuleTable
from .surface_graph import ventricle_graph
from .tree import build_tree

VENTRICLE_CODES = {"lv": 0, "rv": 1}

log = logging.getLogger(__name__)


class PurkinjeSystem:
    """Candidate roots and the rule-based Purkinje tree of a :class:`~purkinfer.geometry.Heart`.

    Args:
        heart: the geometry (needs ``ab``, ``rt``, endocardial masks; mesh edges or a node cloud).
        rules: routing-rule table (default: the paper's).
        lv_spacing_mm, rv_spacing_mm: candidate spacing (paper: 15 and 25 mm).
        metric: ``"geodesic"`` or ``"euclidean"`` distance for the candidate sampling.
        neighbour_factor: candidates closer than ``factor * spacing`` (geodesic) are neighbours.

    Attributes:
        candidates: (K,) int64 Heart node indices (LV candidates first, then RV).
        candidate_ventricle: (K,) int8, 0 LV, 1 RV.
        candidate_rule: (K,) names of the rule that routes each candidate (``"trunk"`` if it lies on the
            bundle or a His->waypoint leg, whose prefix is then its path).
        path_length_mm: (K,) float64 His->candidate path length along the tree.
        node_path_length_mm: (N,) float64 His->node path length for every Heart node (inf: no path).
        trees: ``{0: lv, 1: rv}`` :class:`~purkinfer.conduction.tree.VentricleTree`.
        unreachable: ``{"lv": k, "rv": k}`` eligible endocardial nodes without a path.
        adaptations: tuple of :class:`~purkinfer.conduction.rules.Adaptation`, LV rules then RV,
            in table order: where a rule's bundle part, waypoint or region is empty on this heart
            and how the rule adapted (rule, field, requested, used); each is also logged as a
            warning. Empty when every rule applies as written.
    """

    def __init__(
        self,
        heart,
        rules: RuleTable = DEFAULT_RULES,
        lv_spacing_mm: float = 15.0,
        rv_spacing_mm: float = 25.0,
        metric: str = "geodesic",
        neighbour_factor: float = 2.0,
    ):
        if not isinstance(rules, RuleTable):
            raise ConfigError(f"{where(heart.source, 'rules')}: expected a RuleTable, got {type(rules).__name__}")
        self.heart = heart
        self.rules = rules
        self.spacing_mm = {"lv": float(lv_spacing_mm), "rv": float(rv_spacing_mm)}
        self.neighbour_factor = float(neighbour_factor)
        self.trees = {}
        cands, vents, local = [], [], []
        n_all = heart.n_nodes
        node_len = np.full(n_all, np.inf)
        for name, code in VENTRICLE_CODES.items():
            graph = ventricle_graph(heart, name)
            tree = build_tree(graph, rules, source=heart.source or heart.name)
            self.trees[code] = tree
            node_len[graph.nodes] = np.minimum(node_len[graph.nodes], tree.distance_mm)
            pool = tree.eligible & np.isfinite(tree.distance_mm)
            picked = sample_candidates(graph, pool, self.spacing_mm[name], metric)
            if picked.size == 0:
                raise GeometryError(
                    f"{where(heart.source, name + '_endocardium')}: no endocardial node with a Purkinje path "
                    f"below ab {rules.max_ab}; cannot place candidate roots"
                )
            local.append(picked)
            cands.append(graph.nodes[picked])
            vents.append(np.full(picked.size, code, np.int8))
        self._local = local
        self.candidates = np.concatenate(cands).astype(np.int64)
        self.candidate_ventricle = np.concatenate(vents)
        self.path_length_mm = np.concatenate([self.trees[c].distance_mm[loc] for c, loc in enumerate(local)])
        names = rules.names
        self.candidate_rule = tuple(
            names[r] if (r := int(self.trees[c].rule[i])) >= 0 and self.trees[c].kind[i] == 2 else "trunk"
            for c, loc in enumerate(local)
            for i in loc
        )
        self.node_path_length_mm = node_len
        self.unreachable = {name: int(self.trees[code].unreachable.sum()) for name, code in VENTRICLE_CODES.items()}
        self.adaptations = tuple(a for code in VENTRICLE_CODES.values() for a in self.trees[code].adaptations)
        for adaptation in self.adaptations:
            log.warning("%s: %s: %s", heart.source or heart.name, rules.source, adaptation)
        for a in (self.candidates, self.candidate_ventricle, self.path_length_mm, self.node_path_length_mm):
            a.setflags(write=False)

    @classmethod
    def from_config(cls, heart, config: ConductionConfig, **kwargs) -> PurkinjeSystem:
        """System with the rules and candidate spacings of ``config``."""
        return cls(heart, rules=config.rules, lv_spacing_mm=config.lv_spacing_mm, rv_spacing_mm=config.rv_spacing_mm, **kwargs)

    # ----------------------------------------------------------------- sizes
    @property
    def n_candidates(self) -> int:
        """Number of candidate roots K (both ventricles)."""
        return int(self.candidates.size)

    @property
    def n_lv(self) -> int:
        """Number of LV candidate roots."""
        return int((self.candidate_ventricle == 0).sum())

    @property
    def n_rv(self) -> int:
        """Number of RV candidate roots."""
        return int((self.candidate_ventricle == 1).sum())

    # ----------------------------------------------------------------- times
    def root_times(self, config: ConductionConfig) -> np.ndarray:
        """(K,) candidate activation times, ms: path length / speed, or zeros (simultaneous)."""
        return times_from_distance(self.path_length_mm, config)

    def root_times_for_speeds(self, speeds_mm_per_ms) -> np.ndarray:
        """(B, K) times (ms) for a batch of Purkinje speeds (B,) in mm/ms (= m/s)."""
        v = np.asarray(speeds_mm_per_ms, dtype=np.float64).reshape(-1, 1)
        if not (np.isfinite(v).all() and (v > 0).all()):
            raise ConfigError(f"{where('root_times_for_speeds', 'speeds')}: expected positive finite speeds")
        return self.path_length_mm[None, :] / v

    # ----------------------------------------------------------------- neighbours
    @cached_property
    def candidate_distance_mm(self) -> np.ndarray:
        """(K, K) geodesic distance between candidates of the same ventricle, mm; ``inf`` across
        ventricles and beyond ``3 * spacing``."""
        k = self.n_candidates
        out = np.full((k, k), np.inf)
        offset = 0
        for code, name in ((0, "lv"), (1, "rv")):
            loc = self._local[code]
            d = csgraph.dijkstra(self.trees[code].graph.csr, directed=False, indices=loc, limit=3.0 * self.spacing_mm[name])
            out[offset : offset + loc.size, offset : offset + loc.size] = d[:, loc]
            offset += loc.size
        return out

    @cached_property
    def candidate_neighbours(self) -> tuple[np.ndarray, ...]:
        """Adjacency list: for candidate i, the same-ventricle candidates within
        ``neighbour_factor * spacing`` (geodesic), nearest first; at least the nearest one."""
        d = self.candidate_distance_mm.copy()
        np.fill_diagonal(d, np.inf)
        out = []
        for i in range(self.n_candidates):
            spacing = self.spacing_mm["lv" if self.candidate_ventricle[i] == 0 else "rv"]
            order = np.argsort(d[i], kind="stable")
            near = order[d[i, order] <= self.neighbour_factor * spacing]
            if near.size == 0 and np.isfinite(d[i, order[0]]):
                near = order[:1]
            out.append(near.astype(np.int64))
        return tuple(out)

    @cached_property
    def candidate_segment(self) -> np.ndarray:
        """(K,) int8 bull's-eye segment 1..17 of each candidate (pair it with
        :attr:`candidate_ventricle` for the paper's 17 x 2 chart)."""
        return bullseye_segments(self.heart.ab[self.candidates], self.heart.rt[self.candidates])

    def neighbour_matrix(self, k: int) -> np.ndarray:
        """(K, k) int64: each candidate's ``k`` nearest same-ventricle candidates by geodesic
        distance (within ``3 * spacing``), nearest first, padded with ``-1`` where there are fewer."""
        if int(k) < 1:
            raise ConfigError(f"{where('neighbour_matrix', 'k')}: expected k >= 1, got {k!r}")
        d = self.candidate_distance_mm.copy()
        np.fill_diagonal(d, np.inf)
        order = np.argsort(d, axis=1, kind="stable")[:, : int(k)]
        ok = np.isfinite(np.take_along_axis(d, order, axis=1))
        out = np.where(ok, order, -1).astype(np.int64)
        if out.shape[1] < int(k):
            out = np.pad(out, ((0, 0), (0, int(k) - out.shape[1])), constant_values=-1)
        return out

    # ----------------------------------------------------------------- networks
    def minimal_network(
        self, root_indices, config: ConductionConfig | None = None, merge_tolerance_ms: float = 0.5
    ) -> PurkinjeNetwork:
        """Network for candidate indices ``root_indices`` (into :attr:`candidates`).

        ``config`` sets the node times (default: 2 m/s). Paths that touch join the network where
        that shifts a root's time by at most ``merge_tolerance_ms`` (and 0.5 % of its path), else
        they cross as separate cables; 0 keeps every root time exact (see
        :func:`~purkinfer.conduction.network.build_network`).
        """
        idx = np.asarray(root_indices, dtype=np.int64).ravel()
        if idx.size == 0:
            raise ConfigError(f"{where('minimal_network', 'root_indices')}: expected at least one root")
        bad = idx[(idx < 0) | (idx >= self.n_candidates)]
        if bad.size:
            raise ConfigError(
                f"{where('minimal_network', 'root_indices')}: candidate index {int(bad[0])} out of range [0, {self.n_candidates})"
            )
        return self.network_for_nodes(self.candidates[idx], config, merge_tolerance_ms)

    def network_for_nodes(
        self, heart_nodes, config: ConductionConfig | None = None, merge_tolerance_ms: float = 0.5
    ) -> PurkinjeNetwork:
        """Network for arbitrary Heart node indices that have a Purkinje path (as :meth:`minimal_network`)."""
        nodes = np.asarray(heart_nodes).ravel()
        if nodes.size == 0 or not np.issubdtype(nodes.dtype, np.integer):
            raise ConfigError(f"{where('network', 'roots')}: expected a non-empty list of integer node indices")
        roots = []
        for node in nodes.tolist():
            found = None
            for code, tree in self.trees.items():
                local = self._local_index(code, node)
                if local is not None and np.isfinite(tree.distance_mm[local]):
                    found = (code, local)
            if found is None:
                raise ConfigError(
                    f"{where('network', 'roots')}: Heart node {node} has no Purkinje path (not on an endocardium, "
                    f"above ab {self.rules.max_ab}, or unreachable)"
                )
            roots.append(found)
        if not (np.isfinite(merge_tolerance_ms) and merge_tolerance_ms >= 0):
            raise ConfigError(f"{where('network', 'merge_tolerance_ms')}: expected a number >= 0, got {merge_tolerance_ms!r}")
        return build_network(
            self.trees,
            np.asarray(self.heart.nodes),
            roots,
            config or ConductionConfig(),
            merge_tolerance_ms=merge_tolerance_ms,
            merge_tolerance_rel=0.005 if merge_tolerance_ms else 0.0,
        )

    def _local_index(self, code: int, node: int):
        nodes = self.trees[code].graph.nodes
        i = int(np.searchsorted(nodes, node))
        return i if i < nodes.size and nodes[i] == node else None

    def root_time_error_ms(self, network: PurkinjeNetwork, config: ConductionConfig | None = None) -> float:
        """Max |network time at a root - root time| (ms), the network time summed from its edges."""
        config = config or network.config
        if config.simultaneous:
            return float(np.abs(network.lat[network.is_pmj]).max())
        errs = []
        for i in network.pmj_nodes:
            node = int(network.heart_node[i])
            want = self.node_path_length_mm[node] / config.purkinje_speed
            have = length_from_his(network, i) / config.purkinje_speed
            errs.append(abs(have - want))
        return float(max(errs))
