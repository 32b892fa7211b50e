"""The minimal Purkinje network: the union of the His->root paths of a root set, as one tree.

Both bundles start at their ventricle's His point; the two His points are joined through a
*junction* node at their midpoint (it has no Heart node, ``heart_node = -1``), which fires at
``-d/v`` (``d`` its distance to each His point) so that both His points fire at 0 ms and each root
keeps exactly the time of :meth:`PurkinjeSystem.root_times` (the paper's "distance to the His
bundle / Purkinje speed").

The network is built as a prefix tree of the paths (shortest root first): two roots share network
nodes exactly as far as their paths coincide from the His point, so no edge is ever used twice and
the result is a tree by construction. When a path later touches a Heart node the network already
holds through another prefix, it joins there if that shifts its time by no more than a tolerance
(default 0.5 ms and 0.5 % of its length; the shift is what :meth:`PurkinjeSystem.root_time_error_ms`
reports) and keeps going without revisiting that prefix; otherwise the two stay separate
(insulated) cables over the same point, counted in :attr:`PurkinjeNetwork.crossings`. With the
paper's rules this happens in the RV, where septal branches come back up from the apical bundle
across the ribs that leave the bundle higher up. No path revisits a node, so there are no U-turns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import ConductionConfig

JUNCTION = 2  #: ``ventricle`` code of the junction node (0 = LV, 1 = RV)


@dataclass(frozen=True, eq=False)
class PurkinjeNetwork:
    """A Purkinje tree on the endocardium.

    Attributes:
        points: (M, 3) mm.
        heart_node: (M,) int64 Heart node behind each network node (-1 for the junction).
        parent: (M,) int64 parent network node (-1 for the junction, node 0).
        edges: (M-1, 2) int64 (parent, child) pairs.
        ventricle: (M,) int8, 0 LV, 1 RV, 2 junction.
        is_pmj: (M,) bool, the roots (Purkinje-myocardial junctions).
        distance_mm: (M,) path length from the His points (negative half-join for the junction).
        lat: (M,) activation time, ms, for ``config``.
        config: the conduction configuration the times are for.
    """

    points: np.ndarray
    heart_node: np.ndarray
    parent: np.ndarray
    edges: np.ndarray
    ventricle: np.ndarray
    is_pmj: np.ndarray
    distance_mm: np.ndarray
    lat: np.ndarray
    config: ConductionConfig

    @property
    def n_nodes(self) -> int:
        """Number of network nodes M (the junction included)."""
        return len(self.points)

    @property
    def edge_lengths_mm(self) -> np.ndarray:
        """(M-1,) mm, from the point coordinates."""
        return np.linalg.norm(self.points[self.edges[:, 1]] - self.points[self.edges[:, 0]], axis=1)

    @property
    def length_mm(self) -> float:
        """Total cable length (mm)."""
        return float(self.edge_lengths_mm.sum())

    @property
    def pmj_nodes(self) -> np.ndarray:
        """(P,) network indices of the roots."""
        return np.flatnonzero(self.is_pmj)

    @property
    def crossings(self) -> int:
        """Heart nodes that back more than one network node (insulated cable crossings)."""
        h = self.heart_node[self.heart_node >= 0]
        return int(h.size - np.unique(h).size)

    def with_config(self, config: ConductionConfig) -> PurkinjeNetwork:
        """The same network with times for another configuration."""
        return PurkinjeNetwork(
            self.points,
            self.heart_node,
            self.parent,
            self.edges,
            self.ventricle,
            self.is_pmj,
            self.distance_mm,
            times_from_distance(self.distance_mm, config),
            config,
        )


def times_from_distance(distance_mm: np.ndarray, config: ConductionConfig) -> np.ndarray:
    """Activation times (ms) for path lengths (mm): ``d / v``, or zeros for simultaneous roots."""
    distance_mm = np.asarray(distance_mm, dtype=np.float64)
    if config.simultaneous:
        return np.zeros_like(distance_mm)
    return distance_mm / config.purkinje_speed


def build_network(
    trees,
    heart_xyz: np.ndarray,
    roots,
    config: ConductionConfig,
    merge_tolerance_ms: float = 0.5,
    merge_tolerance_rel: float = 0.005,
) -> PurkinjeNetwork:
    """Prefix-tree union of the paths to ``roots`` (processed shortest first).

    Where a path reaches a Heart node that the network already holds through another prefix, it
    joins the network there if that changes its running length by at most
    ``min(merge_tolerance_ms * speed, merge_tolerance_rel * root length)`` and its remaining path
    does not revisit a node on the network's path to the junction point; otherwise it crosses as a
    separate cable (counted in :attr:`PurkinjeNetwork.crossings`). ``merge_tolerance_ms = 0``
    keeps every root time exact.

    Args:
        trees: ``{0: lv_tree, 1: rv_tree}`` (:class:`~purkinfer.conduction.tree.VentricleTree`).
        heart_xyz: (N, 3) Heart node positions, mm.
        roots: iterable of ``(ventricle code, local node)`` pairs.
        config: times for this configuration.
        merge_tolerance_ms: largest shift of a root's time (ms, converted to mm with the Purkinje
            speed) that joining an existing prefix may cause; for simultaneous roots (infinite
            speed) a positive value sets no limit.
        merge_tolerance_rel: largest shift of a root's path length, as a fraction of that length; the
            smaller of the two tolerances applies.
    """
    his = {code: int(tree.graph.nodes[tree.bundle.his]) for code, tree in trees.items()}
    mid = 0.5 * (heart_xyz[his[0]] + heart_xyz[his[1]])
    half = 0.5 * float(np.linalg.norm(heart_xyz[his[0]] - heart_xyz[his[1]]))
    heart_node, parent, vent, dist = [-1], [-1], [JUNCTION], [-half]
    index: dict[tuple[int, int, int], int] = {}
    first: dict[tuple[int, int], int] = {}
    pmj = set()
    speed = np.inf if config.simultaneous else config.purkinje_speed
    roots = sorted({(int(c), int(n)) for c, n in roots}, key=lambda r: (trees[r[0]].distance_mm[r[1]], r))
    for code, local in roots:
        tree = trees[code]
        path = tree.path(local)
        xyz = tree.graph.xyz
        seg = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz[path], axis=0), axis=1))])
        tol = min(merge_tolerance_ms * speed, merge_tolerance_rel * seg[-1])
        at, offset = 0, 0.0
        for k, node in enumerate(path.tolist()):
            nxt = index.get((code, at, node))
            if nxt is None:
                other = first.get((code, node))
                if (
                    other is not None
                    and abs(dist[other] - seg[k]) <= tol
                    and _can_join(other, path[k + 1 :], parent, heart_node, tree.graph.nodes)
                ):
                    nxt, offset = other, dist[other] - seg[k]
                else:
                    nxt = len(heart_node)
                    index[(code, at, node)] = nxt
                    first.setdefault((code, node), nxt)
                    heart_node.append(int(tree.graph.nodes[node]))
                    parent.append(at)
                    vent.append(code)
                    dist.append(float(seg[k] + offset))
            at = nxt
        pmj.add(at)
    heart_node = np.asarray(heart_node, dtype=np.int64)
    parent = np.asarray(parent, dtype=np.int64)
    points = np.empty((len(heart_node), 3))
    points[0] = mid
    points[1:] = heart_xyz[heart_node[1:]]
    is_pmj = np.zeros(len(heart_node), bool)
    is_pmj[list(pmj)] = True
    distance = np.asarray(dist)
    edges = np.stack([parent[1:], np.arange(1, len(parent))], axis=1)
    return PurkinjeNetwork(
        points,
        heart_node,
        parent,
        edges,
        np.asarray(vent, dtype=np.int8),
        is_pmj,
        distance,
        times_from_distance(distance, config),
        config,
    )


def _can_join(node: int, rest: np.ndarray, parent: list, heart_node: list, local_to_heart: np.ndarray) -> bool:
    """True if none of ``rest`` (local nodes still to come) lies on the network path to ``node``."""
    if rest.size == 0:
        return True
    ahead = set(local_to_heart[rest].tolist())
    while node > 0:
        if heart_node[node] in ahead:
            return False
        node = parent[node]
    return True


def length_from_his(network: PurkinjeNetwork, node: int) -> float:
    """His->``node`` length (mm) summed over the network's edges from the point coordinates (the
    junction half-join excluded); independent of :attr:`PurkinjeNetwork.distance_mm`."""
    p, parent = network.points, network.parent
    total = 0.0
    while parent[node] > 0:
        q = parent[node]
        total += float(np.linalg.norm(p[node] - p[q]))
        node = q
    return total
