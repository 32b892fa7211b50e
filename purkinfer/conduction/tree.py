"""The rule-based Purkinje tree of one ventricle: a His->node path for every eligible endocardial node.

For each rule of the table (in order) the branches are found with one Dijkstra per source set on
the ventricle's endocardial graph, with predecessors kept, so no path is ever truncated:

- ``attach = "nearest"``: one multi-source Dijkstra from the allowed bundle nodes; each node takes
  the path from its geodesically nearest source (the paper's "closest point in the bundle").
- ``attach = "same_ab"``: each node takes the bundle node with the closest ``ab``; one Dijkstra
  per bundle node that is actually used.
- waypoints (``via``) are connected first, each becoming the single source of the next leg.

Where a rule's bundle part, waypoint or region is empty on this geometry the rule adapts as
:mod:`~purkinfer.conduction.rules` describes, and the tree lists each :class:`~purkinfer.conduction.rules.Adaptation`.

No U-turns: a branch may *leave* its trunk (the bundle, and the His->waypoint legs it hangs from)
but never *enter* a trunk node again, so every His->node path is a simple path and never runs back
over the bundle (the defect the authors patched by deleting bundle edges). A node's path length is
its trunk offset plus the branch length.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import GeometryError, where
from .his import Bundle, his_bundle
from .rules import Adaptation, Rule, RuleTable, bundle_part, coordinate_distance
from .surface_graph import VentricleGraph, shortest_paths, walk_back

#: ``kind`` codes of a node's path.
NONE, TRUNK, BRANCH = 0, 1, 2


@dataclass(eq=False)
class VentricleTree:
    """His->node paths of one ventricle (local node indices of ``graph``).

    Attributes:
        graph, bundle: the surface graph and its His bundle.
        eligible: (n,) bool, in the main component with ``ab <= max_ab``.
        rule: (n,) int, table index of the serving rule (-1: none).
        distance_mm: (n,) His->node path length; ``inf`` where there is no path.
        kind: (n,) NONE / TRUNK (path is a trunk prefix) / BRANCH.
        unreachable: (n,) bool, eligible but no path (cut off by the trunks).
        adaptations: how the rules adapted to this geometry, in table order (empty: as written).
    """

    graph: VentricleGraph
    bundle: Bundle
    eligible: np.ndarray
    rule: np.ndarray
    distance_mm: np.ndarray
    kind: np.ndarray
    unreachable: np.ndarray
    adaptations: list[Adaptation] = field(default_factory=list)
    # path encoding
    trunks: list = field(default_factory=list)  # list of (m,) local paths from the His point
    trunk_of: np.ndarray | None = None  # (n,) trunk id or -1
    trunk_pos: np.ndarray | None = None  # (n,) position on that trunk
    preds: list = field(default_factory=list)  # list of (n,) predecessor arrays
    pred_id: np.ndarray | None = None  # (n,) which predecessor array (BRANCH nodes)
    origin: np.ndarray | None = None  # (n,) trunk node the branch leaves from

    def path(self, local: int) -> np.ndarray:
        """(m,) local nodes from the His point to ``local`` (inclusive)."""
        kind = self.kind[local]
        if kind == TRUNK:
            return self.trunks[self.trunk_of[local]][: self.trunk_pos[local] + 1]
        if kind == BRANCH:
            o = int(self.origin[local])
            head = self.trunks[self.trunk_of[o]][: self.trunk_pos[o] + 1]
            return np.concatenate([head, walk_back(self.preds[self.pred_id[local]], local)[1:]])
        raise GeometryError(
            f"<tree>: field '{self.graph.ventricle}_endocardium': node {int(self.graph.nodes[local])} has no "
            "Purkinje path (above max_ab, outside the main component, or unreachable)"
        )


def build_tree(graph: VentricleGraph, table: RuleTable, source: str | None = None) -> VentricleTree:
    """Apply ``table``'s rules for ``graph.ventricle`` (see the module docstring)."""
    n = graph.n
    v = graph.ventricle
    bundle = his_bundle(graph, table.his, table.apex, source)
    eligible = graph.main & (graph.ab <= table.max_ab)
    table.check_coverage(v, graph.ab[eligible], graph.rt[eligible], source=f"{table.source} on {source}")
    rule_of = table.assign(v, graph.ab, graph.rt)
    rule_of[~eligible] = -1

    tree = VentricleTree(
        graph=graph,
        bundle=bundle,
        eligible=eligible,
        rule=rule_of,
        distance_mm=np.full(n, np.inf),
        kind=np.zeros(n, np.int8),
        unreachable=np.zeros(n, bool),
        trunk_of=np.full(n, -1, np.int64),
        trunk_pos=np.full(n, -1, np.int64),
        pred_id=np.full(n, -1, np.int64),
        origin=np.full(n, -1, np.int64),
    )
    trunk_dist = np.full(n, np.inf)
    _add_trunk(tree, bundle.path, bundle.distance_mm, trunk_dist)
    on_bundle = np.zeros(n, bool)
    on_bundle[bundle.path] = True

    for index, rule in table.for_ventricle(v):
        name = f"{table.source}: rule {rule.name!r}"
        targets = np.flatnonzero(rule_of == index)
        if targets.size == 0:
            tree.adaptations.append(
                Adaptation(
                    rule.name,
                    v,
                    "region",
                    tuple((box.ab, box.rt) for box in rule.region),
                    None,
                    f"no eligible {v.upper()} endocardial node (ab <= {table.max_ab}, main component) lies in the "
                    "region and not in an earlier rule's; the rule serves no node",
                )
            )
            continue
        part, adapted = bundle_part(rule, graph.ab[bundle.path])
        if adapted is not None:
            tree.adaptations.append(adapted)
        sources = bundle.path[part]
        blocked = on_bundle.copy()
        attach = rule.attach
        for k, (ab, rt) in enumerate(rule.via):
            w = _waypoint_node(graph, rule, k, tree.adaptations)
            if tree.trunk_of[w] < 0:
                dist, pred, origin = _attach(graph, blocked, sources, [w], attach, graph.ab)
                if not np.isfinite(dist[w]):
                    raise GeometryError(
                        f"{name}: field 'via': waypoint ({ab}, rt {rt}) at node {int(graph.nodes[w])} cannot be "
                        f"reached from the bundle on {source}"
                    )
                o = int(origin[w])
                head = tree.trunks[tree.trunk_of[o]][: tree.trunk_pos[o] + 1]
                leg = walk_back(pred, w)
                path = np.concatenate([head, leg[1:]])
                _add_trunk(tree, path, _cumulative(graph.xyz, path), trunk_dist, force_last=True)
            trunk = tree.trunks[tree.trunk_of[w]][: tree.trunk_pos[w] + 1]
            blocked[trunk] = True
            sources, attach = np.asarray([w]), "nearest"

        on_trunk = tree.trunk_of[targets] >= 0
        for t in targets[on_trunk]:
            tree.kind[t] = TRUNK
            tree.distance_mm[t] = trunk_dist[t]
        targets = targets[~on_trunk]
        if targets.size == 0:
            continue
        groups = _source_groups(graph, sources, targets, attach)
        for group_sources, group_targets in groups:
            dist, pred, origin = _attach(graph, blocked, group_sources, group_targets, "nearest", graph.ab)
            tree.preds.append(pred.astype(np.int32))
            pid = len(tree.preds) - 1
            d = dist[group_targets]
            ok = np.isfinite(d)
            hit = group_targets[ok]
            tree.kind[hit] = BRANCH
            tree.pred_id[hit] = pid
            tree.origin[hit] = origin[hit]
            tree.distance_mm[hit] = trunk_dist[origin[hit]] + d[ok]
            tree.unreachable[group_targets[~ok]] = True
    return tree


def _waypoint_node(graph: VentricleGraph, rule: Rule, k: int, adaptations: list) -> int:
    """Local node of waypoint ``rule.via[k]``: the main-component node nearest to it in (ab, rt).

    The waypoint counts as met when it lies within that node's longest edge (measured in (ab, rt)),
    i.e. inside the mesh around the node; otherwise the endocardium has no node near it and the
    snap is recorded in ``adaptations``.
    """
    point = rule.via[k]
    w = graph.nearest(*point)
    gap = float(coordinate_distance(graph.ab[w], graph.rt[w], point))
    neighbours = graph.cols[graph.rows == w]
    reach = float(coordinate_distance(graph.ab[neighbours], graph.rt[neighbours], (graph.ab[w], graph.rt[w])).max())
    if gap > reach:
        adaptations.append(
            Adaptation(
                rule.name,
                graph.ventricle,
                f"via[{k}]",
                tuple(float(c) for c in point),
                (float(graph.ab[w]), float(graph.rt[w])),
                f"no {graph.ventricle.upper()} endocardial node lies within one edge of the waypoint (the nearest is "
                f"{gap:.3f} away in (ab, rt), its edges reach {reach:.3f}); the leg runs to that nearest node",
            )
        )
    return w


def _add_trunk(tree: VentricleTree, path, dist, trunk_dist, force_last: bool = False) -> None:
    tid = len(tree.trunks)
    tree.trunks.append(np.asarray(path, dtype=np.int64))
    new = tree.trunk_of[path] < 0
    if force_last:
        new[-1] = True
    tree.trunk_of[path[new]] = tid
    tree.trunk_pos[path[new]] = np.flatnonzero(new)
    trunk_dist[path[new]] = np.asarray(dist)[new]


def _cumulative(xyz: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(m,) length (mm) along ``path`` from its first node."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz[path], axis=0), axis=1))])


def _source_groups(graph: VentricleGraph, sources, targets, attach):
    if attach == "nearest" or len(sources) == 1:
        return [(np.asarray(sources), targets)]
    # same_ab: each target takes the source with the closest ab (ties: the first along the bundle)
    pick = np.argmin(np.abs(graph.ab[targets][:, None] - graph.ab[sources][None, :]), axis=1)
    return [(np.asarray([sources[s]]), targets[pick == s]) for s in np.unique(pick)]


def _attach(graph: VentricleGraph, blocked, sources, targets, attach, ab):
    """Dijkstra from ``sources`` on the graph whose blocked nodes may be left but not entered."""
    sources = np.asarray(sources, dtype=np.int64)
    if attach == "same_ab" and len(sources) > 1:
        t = int(np.asarray(targets)[0])
        sources = sources[[int(np.argmin(np.abs(ab[sources] - ab[t])))]]
    dist, pred, origin = shortest_paths(graph.blocked_csr(blocked), sources, min_only=True)
    return dist, pred, origin.astype(np.int64)


def describe_unreachable(tree: VentricleTree, source: str | None) -> str:
    """One line naming how many eligible nodes have no path (for reports)."""
    k = int(tree.unreachable.sum())
    return f"{where(source, tree.graph.ventricle + '_endocardium')}: {k} eligible nodes have no Purkinje path"
