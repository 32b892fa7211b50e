"""Candidate root nodes: a deterministic, maximal Poisson-disk sample of one endocardium.

Farthest-point sampling with geodesic (endocardial graph) or Euclidean distances, started at the
eligible node with the smallest ``ab`` (the apex; ties: lowest index), stopped when every eligible
node is closer than ``spacing_mm`` to a sample. Hence any two candidates are at least
``spacing_mm`` apart and every eligible node lies within ``spacing_mm`` of one (paper: 15 mm LV,
25 mm RV). Only *eligible* nodes (with a Purkinje path, ``ab <= max_ab``) are sampled; the
distances may run through the rest of the endocardium.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csgraph

from ..errors import ConfigError
from .surface_graph import VentricleGraph

METRICS = ("geodesic", "euclidean")


def sample_candidates(graph: VentricleGraph, eligible: np.ndarray, spacing_mm: float, metric: str = "geodesic") -> np.ndarray:
    """(k,) local indices of the candidates, in sampling order.

    Args:
        graph: the ventricle's surface graph.
        eligible: (n,) bool nodes that may be chosen.
        spacing_mm: minimum distance between candidates (mm).
        metric: ``"geodesic"`` (along the endocardial graph) or ``"euclidean"``.
    """
    if metric not in METRICS:
        raise ConfigError(f"<candidates>: field 'metric': expected one of {METRICS}, got {metric!r}")
    if not (np.isfinite(spacing_mm) and spacing_mm > 0):
        raise ConfigError(f"<candidates>: field 'spacing_mm': expected a positive number, got {spacing_mm!r}")
    pool = np.flatnonzero(eligible)
    if pool.size == 0:
        return pool
    start = int(pool[np.lexsort((pool, graph.ab[pool]))[0]])
    nearest = np.full(graph.n, np.inf)
    chosen = []
    nxt = start
    while True:
        chosen.append(nxt)
        if metric == "geodesic":
            limit = float(np.max(nearest[pool])) if len(chosen) > 1 else np.inf
            d = csgraph.dijkstra(graph.csr, directed=False, indices=nxt, limit=limit)
        else:
            d = np.linalg.norm(graph.xyz - graph.xyz[nxt], axis=1)
        np.minimum(nearest, d, out=nearest)
        far = pool[np.argmax(nearest[pool])]
        if not nearest[far] >= spacing_mm:
            break
        nxt = int(far)
    return np.asarray(chosen, dtype=np.int64)
