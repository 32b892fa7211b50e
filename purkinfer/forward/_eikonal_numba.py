"""Compiled CPU kernels of the graph Eikonal: batched Dijkstra (forward) and tree accumulation (backward).

One particle per ``prange`` iteration, so a batch uses every core numba is allowed (set
``NUMBA_NUM_THREADS`` or :func:`numba.set_num_threads`). Each particle runs Dijkstra over the CSR
graph of :mod:`purkinfer.forward.stencil`, with Dial's bucket queue (:func:`dial_batch`, the
default: exact, O(1) queue operations) or a binary heap with decrease-key (:func:`heap_batch`).
Edge costs are computed when an edge is relaxed (three multiply-adds and a square root), never
stored.

Conventions (internal node order): ``w[b] = (1/v_f^2, 1/v_s^2, 1/v_n^2, 1/v_dense, 1/v_sparse)``;
``parent[b, j]`` is the directed-edge index through which node ``j`` was reached, or ``-(r + 1)``
if it fired itself as root slot ``r``; ``order[b]`` lists the nodes in the order they were settled.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _sift_up(hkey, hnode, pos, i):
    key = hkey[i]
    node = hnode[i]
    while i > 0:
        p = (i - 1) >> 1
        if hkey[p] <= key:
            break
        hkey[i] = hkey[p]
        hnode[i] = hnode[p]
        pos[hnode[i]] = i
        i = p
    hkey[i] = key
    hnode[i] = node
    pos[node] = i


@njit(cache=True, inline="always")
def _sift_down(hkey, hnode, pos, size):
    i = 0
    key = hkey[0]
    node = hnode[0]
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and hkey[c + 1] < hkey[c]:
            c += 1
        if hkey[c] >= key:
            break
        hkey[i] = hkey[c]
        hnode[i] = hnode[c]
        pos[hnode[i]] = i
        i = c
    hkey[i] = key
    hnode[i] = node
    pos[node] = i


@njit(cache=True, inline="always")
def _relax(v, nd, k, dist, par, hkey, hnode, pos, size):
    """Offer time ``nd`` to node ``v`` through edge ``k``; returns the new heap size."""
    if nd < dist[v]:
        dist[v] = nd
        par[v] = k
        p = pos[v]
        if p < 0:
            hkey[size] = nd
            hnode[size] = v
            _sift_up(hkey, hnode, pos, size)
            return size + 1
        hkey[p] = nd
        _sift_up(hkey, hnode, pos, p)
    return size


@njit(cache=True, parallel=True)
def heap_batch(indptr, fast_ptr, sparse_ptr, nbr, coef, perm, w, root_nodes, root_times, out, record, parent, order):
    """Same contract as :func:`dial_batch` with a binary min-heap (decrease-key) as the queue."""
    n_batch = w.shape[0]
    n = indptr.shape[0] - 1
    n_roots = root_nodes.shape[1]
    for b in prange(n_batch):
        dist = np.full(n, np.inf, np.float32)
        par = np.full(n, -(1 << 30), np.int32)
        pos = np.full(n, -1, np.int32)  # heap slot; -1 never queued; -2 settled
        hkey = np.empty(n, np.float32)
        hnode = np.empty(n, np.int32)
        w0 = w[b, 0]
        w1 = w[b, 1]
        w2 = w[b, 2]
        wd = w[b, 3]
        ws = w[b, 4]
        size = 0
        for r in range(n_roots):
            u = root_nodes[b, r]
            if u >= 0:
                size = _relax(u, root_times[b, r], -(r + 1), dist, par, hkey, hnode, pos, size)
        cnt = 0
        while size > 0:
            u = hnode[0]
            du = hkey[0]
            size -= 1
            pos[u] = -2
            if size > 0:
                hkey[0] = hkey[size]
                hnode[0] = hnode[size]
                _sift_down(hkey, hnode, pos, size)
            if record:
                order[b, cnt] = u
            cnt += 1
            for k in range(indptr[u], indptr[u + 1]):
                if k < fast_ptr[u]:
                    nd = du + np.sqrt(coef[k, 0] * w0 + coef[k, 1] * w1 + coef[k, 2] * w2)
                elif k < sparse_ptr[u]:
                    nd = du + coef[k, 0] * wd
                else:
                    nd = du + coef[k, 0] * ws
                x = nbr[k]
                if nd < dist[x]:
                    size = _relax(x, nd, k, dist, par, hkey, hnode, pos, size)
        for i in range(n):
            out[b, perm[i]] = dist[i]
        if record:
            for i in range(n):
                parent[b, i] = par[i]


@njit(cache=True, inline="always")
def _unlink(v, bk, nxt, prv, head):
    b = bk[v]
    if prv[v] >= 0:
        nxt[prv[v]] = nxt[v]
    else:
        head[b] = nxt[v]
    if nxt[v] >= 0:
        prv[nxt[v]] = prv[v]


@njit(cache=True, inline="always")
def _link(v, b, bk, nxt, prv, head):
    h = head[b]
    nxt[v] = h
    prv[v] = -1
    if h >= 0:
        prv[h] = v
    head[b] = v
    bk[v] = b


@njit(cache=True, parallel=True)
def dial_batch(indptr, fast_ptr, sparse_ptr, nbr, coef, perm, bounds, w, v, root_nodes, root_times, out, record, parent, order):
    """Fill ``out`` (B, N) float32 (original node order) with activation times (ms).

    Dial's bucket queue, exact: with bucket width ``delta`` below the cheapest edge of the
    particle, no node can improve another node of its own bucket, so every node of the lowest
    non-empty bucket is final and can be settled in any order (O(1) queue operations instead of
    a heap's O(log N)). ``bounds`` = (min, max) edge length (mm) of tissue, dense and sparse
    edges gives ``delta`` and the bucket count without touching every edge.

    ``root_nodes`` (B, R) int32 internal indices (-1 = padding), ``root_times`` (B, R) float32,
    ``w`` (B, 5) float32 as in the module docstring, ``v`` (B, 5) float64 speeds. If ``record``,
    also fill ``parent`` and ``order`` (B, N) int32 (internal order) for the backward pass;
    otherwise they may be (1, 1) dummies.
    """
    n_batch = w.shape[0]
    n = indptr.shape[0] - 1
    n_roots = root_nodes.shape[1]
    for b in prange(n_batch):
        w0 = w[b, 0]
        w1 = w[b, 1]
        w2 = w[b, 2]
        wd = w[b, 3]
        ws = w[b, 4]
        vmax = max(v[b, 0], max(v[b, 1], v[b, 2]))
        vmin = min(v[b, 0], min(v[b, 1], v[b, 2]))
        lo = min(bounds[0, 0] / vmax, min(bounds[1, 0] / v[b, 3], bounds[2, 0] / v[b, 4]))
        hi = max(bounds[0, 1] / vmin, max(bounds[1, 1] / v[b, 3], bounds[2, 1] / v[b, 4]))
        t0 = np.inf
        t1 = -np.inf
        for r in range(n_roots):
            if root_nodes[b, r] >= 0:
                t0 = min(t0, np.float64(root_times[b, r]))
                t1 = max(t1, np.float64(root_times[b, r]))
        delta = 0.999 * lo
        inv = np.float32(1.0 / delta)
        n_buckets = int(max(hi, t1 - t0) / delta) + 3
        t0f = np.float32(t0)
        dist = np.full(n, np.inf, np.float32)
        par = np.full(n, -(1 << 30), np.int32)
        bk = np.full(n, -1, np.int32)  # bucket of a queued node; -1 never queued; -2 settled
        nxt = np.empty(n, np.int32)
        prv = np.empty(n, np.int32)
        head = np.full(n_buckets, -1, np.int32)
        queued = 0
        for r in range(n_roots):
            u = root_nodes[b, r]
            if u >= 0 and root_times[b, r] < dist[u]:
                if bk[u] >= 0:
                    _unlink(u, bk, nxt, prv, head)
                    queued -= 1
                dist[u] = root_times[b, r]
                par[u] = -(r + 1)
                _link(u, int((dist[u] - t0f) * inv) % n_buckets, bk, nxt, prv, head)
                queued += 1
        cur = 0
        cnt = 0
        while queued > 0:
            while head[cur] < 0:
                cur += 1
                if cur == n_buckets:
                    cur = 0
            u = head[cur]
            head[cur] = nxt[u]
            if nxt[u] >= 0:
                prv[nxt[u]] = -1
            bk[u] = -2
            queued -= 1
            if record:
                order[b, cnt] = u
            cnt += 1
            du = dist[u]
            # Settled neighbours need no test: their time is below du + any edge cost.
            for k in range(indptr[u], indptr[u + 1]):
                if k < fast_ptr[u]:
                    nd = du + np.sqrt(coef[k, 0] * w0 + coef[k, 1] * w1 + coef[k, 2] * w2)
                elif k < sparse_ptr[u]:
                    nd = du + coef[k, 0] * wd
                else:
                    nd = du + coef[k, 0] * ws
                x = nbr[k]
                if nd < dist[x]:
                    if bk[x] >= 0:
                        _unlink(x, bk, nxt, prv, head)
                    else:
                        queued += 1
                    dist[x] = nd
                    par[x] = k
                    _link(x, int((nd - t0f) * inv) % n_buckets, bk, nxt, prv, head)
        for i in range(n):
            out[b, perm[i]] = dist[i]
        if record:
            for i in range(n):
                parent[b, i] = par[i]


@njit(cache=True, parallel=True)
def backward_batch(row, coef, kind, perm, w, v, grad_out, parent, order, grad_v, grad_t):
    """Accumulate d(sum grad_out * LAT) / d speeds into ``grad_v`` (B, 5) and / d root times into ``grad_t`` (B, R).

    LAT_j = t_root + sum of edge costs on j's tree path, so each tree edge (u -> j) carries the
    subtree sum S_j of ``grad_out``; nodes are visited in reverse settle order so children come
    first. d cost / d v_a = -c_a / (cost v_a^3) for myocardial edges, -length / v^2 for fast ones.
    """
    n_batch, n = grad_out.shape
    for b in prange(n_batch):
        s_acc = np.empty(n, np.float64)
        for i in range(n):
            s_acc[i] = grad_out[b, perm[i]]
        w0 = np.float64(w[b, 0])
        w1 = np.float64(w[b, 1])
        w2 = np.float64(w[b, 2])
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        gd = 0.0
        gs = 0.0
        for idx in range(n - 1, -1, -1):
            j = order[b, idx]
            p = parent[b, j]
            s = s_acc[j]
            if p >= 0:
                s_acc[row[p]] += s
                if s != 0.0:
                    kd = kind[p]
                    if kd == 0:
                        c0 = np.float64(coef[p, 0])
                        c1 = np.float64(coef[p, 1])
                        c2 = np.float64(coef[p, 2])
                        cost = np.sqrt(c0 * w0 + c1 * w1 + c2 * w2)
                        f = -s / cost
                        g0 += f * c0 * w0 / v[b, 0]
                        g1 += f * c1 * w1 / v[b, 1]
                        g2 += f * c2 * w2 / v[b, 2]
                    elif kd == 1:
                        gd -= s * coef[p, 0] / (v[b, 3] * v[b, 3])
                    else:
                        gs -= s * coef[p, 0] / (v[b, 4] * v[b, 4])
            else:
                grad_t[b, -p - 1] += s
        grad_v[b, 0] = g0
        grad_v[b, 1] = g1
        grad_v[b, 2] = g2
        grad_v[b, 3] = gd
        grad_v[b, 4] = gs
