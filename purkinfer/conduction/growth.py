"""Growth of one ventricle's Purkinje tree on its endocardial surface (paper Algorithm A1).

The tree lives on the endocardial surface graph (local nodes of a
:class:`~purkinfer.conduction.surface_graph.VentricleGraph`). Each local node is in one state:

- ``FREE``: a new branch may run through it;
- ``TREE``: on the tree and open for attachment; a branch may *end* there but not run through;
- ``BLOCK``: may not be entered: PMJ candidates still waiting (they become terminals), connected
  PMJs (terminals stay terminals), nodes above the Purkinje ceiling, other components.

A new branch to a point ``p`` is found by one Dijkstra *from* ``p`` with ``limit = l_d`` on that
graph (:func:`limited_dijkstra`): every ``TREE`` node it settles is a feasible attachment point, the
Dijkstra distance is the exact added length, and the path back is a geodesic on the surface that
crosses no cable, reuses no edge and never revisits a node (so the result stays a tree, without
U-turns). Settled sinks come out in increasing distance, so "the N nearest feasible segments" of
the paper are simply the first N sinks. This replaces Shocker's N_p / N_a full-mesh Dijkstras per
terminal with one local search of radius l_d.

- Intermediate branch (CF_i): attach ``p`` to the nearest feasible sink among the first N_i
  (bifurcation angle permitting; the paper's least added length), or with
  ``intermediate_cost = "lat"`` to the one among them whose time at ``p`` is closest to the
  target there (a LAT-guided scaffold; ties by length). Points farther than l_d from the tree
  wait for a later pass.
- Active branch (CF_a): among the first N_a feasible sinks within ``active_branch_length_mm``
  (default l_d) choose the one minimising ``|(d_tree(t) + d(t, p)) / v - LAT_target(p)|``; accept
  only if that is below L_error. A PMJ that failed is retried only once new tree nodes appear
  within that reach (Euclidean, a lower bound of the geodesic) of it, since otherwise its search
  gives the same answer.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

FREE, TREE, BLOCK = 0, 1, 2
#: ``branch_kind`` of a network node.
MINIMAL, INTERMEDIATE, ACTIVE = 0, 1, 2


@njit(cache=True)
def _push(hd, hn, size, d, n):
    i = size
    hd[i] = d
    hn[i] = n
    while i > 0:
        parent = (i - 1) // 2
        if hd[parent] <= hd[i]:
            break
        hd[parent], hd[i] = hd[i], hd[parent]
        hn[parent], hn[i] = hn[i], hn[parent]
        i = parent
    return size + 1


@njit(cache=True)
def _pop(hd, hn, size):
    d, n = hd[0], hn[0]
    size -= 1
    hd[0], hn[0] = hd[size], hn[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and hd[left + 1] < hd[left]:
            child = left + 1
        if hd[i] <= hd[child]:
            break
        hd[child], hd[i] = hd[i], hd[child]
        hn[child], hn[i] = hn[i], hn[child]
        i = child
    return d, n, size


@njit(cache=True)
def limited_dijkstra(indptr, indices, weights, state, source, limit, dist, pred, done, touched, sinks, sink_d, hd, hn):
    """Dijkstra from ``source`` up to ``limit`` (mm) on a CSR graph with node states.

    ``TREE`` nodes are settled but not expanded (sinks), ``BLOCK`` nodes are never entered; the
    source's own state is ignored. Scratch arrays ``dist`` (inf), ``pred`` (-1), ``done`` (False)
    must be clean on entry; ``touched`` lists what to reset with :func:`reset_scratch`. Writes the
    sinks in increasing distance to ``sinks`` / ``sink_d``; returns ``(n_touched, n_sinks)``.
    """
    n_t = 0
    n_s = 0
    dist[source] = 0.0
    touched[n_t] = source
    n_t += 1
    size = _push(hd, hn, 0, 0.0, source)
    while size > 0:
        d, u, size = _pop(hd, hn, size)
        if done[u]:
            continue
        done[u] = True
        if u != source and state[u] == 1:
            sinks[n_s] = u
            sink_d[n_s] = d
            n_s += 1
            continue
        for k in range(indptr[u], indptr[u + 1]):
            v = indices[k]
            if done[v] or state[v] == 2:
                continue
            nd = d + weights[k]
            if nd <= limit and nd < dist[v]:
                if dist[v] == np.inf:
                    touched[n_t] = v
                    n_t += 1
                dist[v] = nd
                pred[v] = u
                size = _push(hd, hn, size, nd, v)
    return n_t, n_s


@njit(cache=True)
def reset_scratch(dist, pred, done, touched, n_touched):
    """Restore the scratch arrays of a :func:`limited_dijkstra` (dist inf, pred -1, done False) at the
    first ``n_touched`` nodes of ``touched``, so the next search starts clean without an O(n) reset.
    """
    for i in range(n_touched):
        u = touched[i]
        dist[u] = np.inf
        pred[u] = -1
        done[u] = False


class SurfaceSearch:
    """Reusable limited Dijkstra on one surface graph (scratch arrays kept between calls)."""

    def __init__(self, graph):
        csr = graph.csr
        n = graph.n
        self.indptr = csr.indptr.astype(np.int64)
        self.indices = csr.indices.astype(np.int64)
        self.weights = csr.data.astype(np.float64)
        self.dist = np.full(n, np.inf)
        self.pred = np.full(n, -1, np.int64)
        self.done = np.zeros(n, np.bool_)
        self.touched = np.zeros(n, np.int64)
        self.sinks = np.zeros(n, np.int64)
        self.sink_d = np.zeros(n)
        m = len(self.indices) + 1
        self.hd = np.zeros(m)
        self.hn = np.zeros(m, np.int64)
        self._n_touched = 0
        self.calls = 0

    def search(self, state: np.ndarray, source: int, limit: float):
        """Sinks ``(t (k,), d (k,) mm)`` within ``limit`` of ``source``, nearest first."""
        reset_scratch(self.dist, self.pred, self.done, self.touched, self._n_touched)
        n_t, n_s = limited_dijkstra(
            self.indptr,
            self.indices,
            self.weights,
            state,
            int(source),
            float(limit),
            self.dist,
            self.pred,
            self.done,
            self.touched,
            self.sinks,
            self.sink_d,
            self.hd,
            self.hn,
        )
        self._n_touched = n_t
        self.calls += 1
        return self.sinks[:n_s].copy(), self.sink_d[:n_s].copy()

    def branch(self, sink: int) -> np.ndarray:
        """Local path ``[sink, ..., source]`` of the last search (attachment first)."""
        path = [int(sink)]
        node = int(self.pred[sink])
        while node >= 0:
            path.append(node)
            node = int(self.pred[node])
        return np.asarray(path, dtype=np.int64)


class NetworkBuilder:
    """Growable network arrays (both ventricles), seeded with a minimal network's nodes."""

    def __init__(self, minimal):
        self.points = [p for p in np.asarray(minimal.points)]
        self.heart_node = minimal.heart_node.tolist()
        self.parent = minimal.parent.tolist()
        self.ventricle = minimal.ventricle.tolist()
        self.distance = minimal.distance_mm.tolist()
        self.is_pmj = minimal.is_pmj.tolist()
        self.kind = [MINIMAL] * minimal.n_nodes
        self.generation = [0] * minimal.n_nodes
        self.branch = [-1] * minimal.n_nodes
        self.n_branches = 0
        self.children = [[] for _ in range(minimal.n_nodes)]
        for p, c in minimal.edges:
            self.children[int(p)].append(int(c))

    def add(self, xyz, heart_node, parent, ventricle, kind, generation) -> int:
        """Append one network node as a child of ``parent`` and return its index.

        Its path length from the His points is the parent's plus the straight segment between them (mm);
        it is not a PMJ and belongs to branch number :attr:`n_branches` (the branch being added).

        Args:
            xyz: (3,) position, mm.
            heart_node: Heart node behind it.
            parent: index of its parent network node.
            ventricle: 0 LV, 1 RV.
            kind: ``MINIMAL``, ``INTERMEDIATE`` or ``ACTIVE``.
            generation: branch generation (the minimal network's nodes are 0).
        """
        i = len(self.heart_node)
        self.points.append(np.asarray(xyz, dtype=np.float64))
        self.heart_node.append(int(heart_node))
        self.parent.append(int(parent))
        self.ventricle.append(int(ventricle))
        self.distance.append(self.distance[parent] + float(np.linalg.norm(self.points[i] - self.points[parent])))
        self.is_pmj.append(False)
        self.kind.append(int(kind))
        self.generation.append(int(generation))
        self.branch.append(self.n_branches)
        self.children.append([])
        self.children[parent].append(i)
        return i


class VentricleGrower:
    """Algorithm A1 on one ventricle (see the module docstring).

    Args:
        builder: the shared :class:`NetworkBuilder` (holds the minimal network).
        code: 0 LV, 1 RV.
        tree: the ventricle's :class:`~purkinfer.conduction.tree.VentricleTree` (graph, bundle).
        target: (n,) target LAT at the local nodes, ms (same clock as the network: His at 0 ms).
        pmj_local: (P,) local PMJ candidate nodes; pmj_dense: (P,) bool.
        speed: Purkinje speed, mm/ms. config: :class:`FullNetworkConfig`.
    """

    def __init__(self, builder: NetworkBuilder, code: int, tree, target, pmj_local, pmj_dense, speed, config):
        self.b = builder
        self.code = int(code)
        self.graph = g = tree.graph
        self.tree = tree
        self.cfg = config
        self.speed = float(speed)
        self.target = np.asarray(target, dtype=np.float64)
        self.search = SurfaceSearch(g)
        self.state = np.full(g.n, FREE, np.int8)
        self.state[~g.main | (g.ab > config.max_ab)] = BLOCK
        self.tnet = np.full(g.n, -1, np.int64)
        local_of = {int(h): i for i, h in enumerate(g.nodes.tolist())}
        hn = np.asarray(builder.heart_node)
        vent = np.asarray(builder.ventricle)
        dist = np.asarray(builder.distance)
        for i in np.flatnonzero(vent == self.code):
            loc = local_of.get(int(hn[i]))
            if loc is None:
                continue
            if self.tnet[loc] < 0 or dist[i] < dist[self.tnet[loc]]:
                self.tnet[loc] = i
            self.state[loc] = BLOCK if builder.is_pmj[i] else TREE
        on = np.flatnonzero(self.tnet >= 0)
        for loc in on:
            if builder.is_pmj[self.tnet[loc]]:
                self.state[loc] = BLOCK
        self.tdist = np.full(g.n, np.inf)
        self.tdist[on] = dist[self.tnet[on]]
        self.pmj_local = np.asarray(pmj_local, dtype=np.int64)
        self.pmj_dense = np.asarray(pmj_dense, bool)
        self.state[self.pmj_local] = BLOCK
        self.pmj_net = np.full(self.pmj_local.size, -1, np.int64)
        self.dirty = np.ones(self.pmj_local.size, bool)
        self.pmj_kd = cKDTree(g.xyz[self.pmj_local]) if self.pmj_local.size else None
        self.cos_max = float(np.cos(np.radians(config.min_bifurcation_angle_deg)))
        self.reach = config.active_reach_mm
        self.k_term = 0
        self.grown = 0
        self.attempts = 0

    # ------------------------------------------------------------------ helpers
    def _angle_ok(self, path: np.ndarray) -> bool:
        """New branch ``path`` (attachment first) leaves at least ``min angle`` from every cable."""
        if self.cfg.min_bifurcation_angle_deg <= 0:
            return True
        at = int(self.tnet[path[0]])
        xyz = self.graph.xyz
        new = xyz[path[1]] - xyz[path[0]]
        new = new / np.linalg.norm(new)
        pts = self.b.points
        others = list(self.b.children[at])
        if self.b.parent[at] >= 0:
            others.append(self.b.parent[at])
        for o in others:
            e = pts[o] - pts[at]
            n = np.linalg.norm(e)
            if n > 0 and float(new @ e) / n > self.cos_max:
                return False
        return True

    def _add(self, path: np.ndarray, kind: int, pmj: bool) -> int:
        at = int(self.tnet[path[0]])
        gen = self.b.generation[at] + 1
        g = self.graph
        for loc in path[1:].tolist():
            at = self.b.add(g.xyz[loc], g.nodes[loc], at, self.code, kind, gen)
            self.tnet[loc] = at
            self.tdist[loc] = self.b.distance[at]
            self.state[loc] = TREE
        if pmj:
            self.b.is_pmj[at] = True
            self.state[int(path[-1])] = BLOCK
        if self.pmj_kd is not None:
            near = self.pmj_kd.query_ball_point(g.xyz[path[1:]], r=self.reach)
            for lst in near:
                self.dirty[lst] = True
        self.grown += 1
        self.b.n_branches += 1
        return at

    # ------------------------------------------------------------------ the two branch kinds
    def intermediate(self, p: int, min_gap: float) -> str:
        """Intermediate branch to local node ``p``: ``"added"``, ``"skip"`` or ``"defer"``."""
        if self.state[p] != FREE:
            return "skip"
        sinks, d = self.search.search(self.state, p, self.cfg.branch_length_mm)
        if sinks.size == 0:
            return "defer"
        if d[0] < min_gap:
            return "skip"
        order = np.arange(min(self.cfg.n_intermediate, sinks.size))
        if self.cfg.intermediate_cost == "lat" and np.isfinite(self.target[p]):
            err = np.abs((self.tdist[sinks[order]] + d[order]) / self.speed - self.target[p])
            order = order[np.lexsort((d[order], err))]
        for j in order:
            path = self.search.branch(sinks[j])
            if self._angle_ok(path):
                self._add(path, INTERMEDIATE, pmj=False)
                return "added"
        return "defer"

    def active(self, i: int) -> bool:
        """Try to connect PMJ candidate ``i``; True if accepted (error below L_error)."""
        p = int(self.pmj_local[i])
        self.attempts += 1
        sinks, d = self.search.search(self.state, p, self.reach)
        if sinks.size == 0:
            return False
        err = np.abs((self.tdist[sinks] + d) / self.speed - self.target[p])
        order = np.argsort(err, kind="stable")
        checked = 0
        best = None
        if self.cfg.min_bifurcation_angle_deg <= 0:
            k = order[order < self.cfg.n_active]
            best = int(k[0])
        else:
            feasible = []
            for j in range(sinks.size):
                if checked == self.cfg.n_active:
                    break
                if self._angle_ok(self.search.branch(sinks[j])):
                    feasible.append(j)
                    checked += 1
            if feasible:
                f = np.asarray(feasible)
                best = int(f[np.argmin(err[f])])
        if best is None or not err[best] < self.cfg.lat_error_ms:
            return False
        self.pmj_net[i] = self._add(self.search.branch(sinks[best]), ACTIVE, pmj=True)
        return True

    def sweep(self, pending: list) -> None:
        """Attempt every pending PMJ whose surroundings changed, until a sweep connects none."""
        while True:
            connected = False
            for i in list(pending):
                if not self.dirty[i]:
                    continue
                self.dirty[i] = False
                if self.active(i):
                    pending.remove(i)
                    connected = True
            if not connected:
                return

    # ------------------------------------------------------------------ Algorithm A1
    def grow(self, phases) -> None:
        """Run the phases in order (the dense region, then the sparse region).

        Args:
            phases: ``[(queue (m,), pmj_mask (P,) bool), ...]``: the intermediate terminals of that
                region in visiting order (see :func:`visiting_order`) and the PMJ candidates the
                phase adds to the pending set (earlier phases' leftovers stay pending).
        """
        cfg = self.cfg
        pending: list = []
        min_gap = 0.5 * cfg.intermediate_spacing_mm
        for queue, pmj_mask in phases:
            pending += [int(i) for i in np.flatnonzero(pmj_mask)]
            queue = [int(p) for p in queue]
            while queue:
                deferred = []
                added = 0
                for p in queue:
                    r = self.intermediate(p, min_gap)
                    if r == "added":
                        added += 1
                        self.k_term += 1
                        if self.k_term % cfg.connection_rate == 0:
                            self.sweep(pending)
                    elif r == "defer":
                        deferred.append(p)
                if added == 0:
                    break
                queue = deferred
            self.sweep(pending)


def visiting_order(graph, apex: int, cloud: np.ndarray, jitter_mm: float, rng) -> np.ndarray:
    """``cloud`` (m,) local nodes sorted by geodesic distance from ``apex`` plus a uniform
    ``[0, jitter_mm)`` jitter drawn from ``rng`` (Shocker's outward growth from the root)."""
    cloud = np.asarray(cloud, dtype=np.int64)
    if cloud.size == 0:
        return cloud
    from_apex = csgraph.dijkstra(graph.csr, directed=False, indices=int(apex))
    key = from_apex[cloud] + rng.uniform(0.0, jitter_mm, cloud.size)
    return cloud[np.argsort(key, kind="stable")]
