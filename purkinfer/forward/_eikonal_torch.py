"""Torch kernels of the graph Eikonal: batched edge relaxation (forward) and pointer jumping (backward).

Forward: Bellman-Ford-style Jacobi sweeps over all directed edges for the whole batch at once,
``T <- min(T, scatter_amin(dst, T[:, src] + W))``, until nothing changes (at most N - 1 sweeps;
in practice about the hop diameter of the graph). Exact shortest paths, like Dijkstra, on any
device; meant for GPUs, correct (but slow) on CPU.

Backward: the shortest-path tree is read off the converged times (an edge is on the tree when
``T[src] + W == T[dst]`` exactly, the same float sum as in the sweep); per-node path derivatives
d LAT / d v (5 channels) and tree roots are accumulated up the tree by pointer jumping
(log2(depth) steps, all nodes in parallel).
"""

from __future__ import annotations

import torch

#: Upper bound on elements of one (chunk, 2E) work array per device type; larger batches are
#: processed in chunks (a few such arrays are alive at once: 4 bytes per element each).
CHUNK_ELEMENTS = {"cuda": 1 << 28, "cpu": 1 << 25}


class TorchGraph:
    """Device copies of an :class:`~purkinfer.forward.stencil.EikonalGraph`'s arrays."""

    def __init__(self, graph, device):
        self.device = torch.device(device)
        self.n_nodes = graph.n_nodes
        self.src = torch.as_tensor(graph.row, dtype=torch.int64, device=self.device)
        self.dst = torch.as_tensor(graph.nbr, dtype=torch.int64, device=self.device)
        self.coef = torch.as_tensor(graph.coef, dtype=torch.float32, device=self.device)
        kind = torch.as_tensor(graph.kind, dtype=torch.int64, device=self.device)
        self.tissue = kind == 0
        self.dense = kind == 1
        self.sparse = kind == 2
        self.iperm = torch.as_tensor(graph.iperm, dtype=torch.int64, device=self.device)

    def weights(self, w: torch.Tensor) -> torch.Tensor:
        """(B, 2E) float32 directed edge costs (ms) from ``w`` (B, 5) = (1/v_f^2, 1/v_s^2, 1/v_n^2, 1/v_d, 1/v_s)."""
        c = self.coef
        tissue = torch.sqrt(c[:, 0] * w[:, 0:1] + c[:, 1] * w[:, 1:2] + c[:, 2] * w[:, 2:3])
        fast = c[:, 0] * torch.where(self.dense, w[:, 3:4], w[:, 4:5])
        return torch.where(self.tissue, tissue, fast)


def _seed(n_nodes, root_nodes, root_times):
    """(B, N) times with roots set (min over duplicate slots), +inf elsewhere."""
    b = root_nodes.shape[0]
    t = torch.full((b, n_nodes), float("inf"), dtype=torch.float32, device=root_nodes.device)
    valid = root_nodes >= 0
    idx = torch.where(valid, root_nodes, torch.zeros_like(root_nodes))
    val = torch.where(valid, root_times, torch.full_like(root_times, float("inf")))
    return t.scatter_reduce(1, idx, val, reduce="amin", include_self=True)


def relax(tg: TorchGraph, w, root_nodes, root_times, max_sweeps=None):
    """(B, N) float32 activation times in internal node order, and the number of sweeps used."""
    n = tg.n_nodes
    t = _seed(n, root_nodes, root_times)
    weights = tg.weights(w)
    dst = tg.dst.expand(t.shape[0], -1)
    limit = n if max_sweeps is None else max_sweeps
    sweeps = 0
    while sweeps < limit:
        cand = t[:, tg.src] + weights
        new = t.scatter_reduce(1, dst, cand, reduce="amin", include_self=True)
        sweeps += 1
        if torch.equal(new, t):
            break
        t = new
    return t, sweeps


def tree(tg: TorchGraph, w, t, root_nodes, root_times, active):
    """(B, N) int64 parent edge of each node (internal order), ``-(r+1)`` for active root slot r."""
    weights = tg.weights(w)
    cand = t[:, tg.src] + weights
    tight = cand == t[:, tg.dst]
    eidx = torch.arange(tg.src.numel(), device=t.device).expand_as(cand)
    parent = torch.full_like(t, -(1 << 40), dtype=torch.int64).scatter_reduce(
        1,
        tg.dst.expand_as(cand),
        torch.where(tight, eidx, torch.full_like(eidx, -(1 << 40))),
        reduce="amax",
        include_self=True,
    )
    slot = torch.arange(root_nodes.shape[1], device=t.device).expand_as(root_nodes)
    idx = torch.where(active, root_nodes, torch.zeros_like(root_nodes))
    cur = parent.gather(1, idx)
    return parent.scatter(1, idx, torch.where(active, -(slot + 1), cur))


def backward(tg: TorchGraph, w, v, parent, grad_out, n_roots):
    """Gradients (B, 5) w.r.t. speeds and (B, R) w.r.t. root times, given ``grad_out`` (B, N) internal order."""
    b, n = parent.shape
    is_edge = parent >= 0
    e = torch.where(is_edge, parent, torch.zeros_like(parent))
    c = tg.coef[e]  # (B, N, 3)
    # d cost / d v per node's incoming tree edge.
    w3 = w[:, None, :3]
    cost = torch.sqrt((c * w3).sum(-1, keepdim=True))
    g_tissue = -c * w3 / (cost * v[:, None, :3])
    length = c[..., 0]
    g = torch.zeros(b, n, 5, dtype=torch.float32, device=parent.device)
    tissue = is_edge & tg.tissue[e]
    dense = is_edge & tg.dense[e]
    sparse = is_edge & tg.sparse[e]
    g[..., :3] = torch.where(tissue[..., None], g_tissue, torch.zeros_like(g_tissue))
    g[..., 3] = torch.where(dense, -length / v[:, None, 3] ** 2, torch.zeros_like(length))
    g[..., 4] = torch.where(sparse, -length / v[:, None, 4] ** 2, torch.zeros_like(length))
    node = torch.arange(n, device=parent.device).expand(b, n)
    anc = torch.where(is_edge, tg.src[e], node)
    rootslot = torch.where(is_edge, torch.zeros_like(parent), -parent - 1)
    acc = g
    for _ in range(64):
        nxt = anc.gather(1, anc)
        if torch.equal(nxt, anc):
            break
        acc = acc + acc.gather(1, anc[..., None].expand(-1, -1, 5)) * (anc != node)[..., None]
        anc = nxt
    grad_v = (grad_out[..., None] * acc).sum(1)
    top = rootslot.gather(1, anc)
    grad_t = torch.zeros(b, n_roots, dtype=grad_out.dtype, device=parent.device).scatter_add(1, top, grad_out)
    return grad_v, grad_t
