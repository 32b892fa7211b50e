"""His bundle of one ventricle: the endocardial geodesic from the His point to the apex point.

The His (atrioventricular) point is the endocardial node nearest to (ab, rt) = (1, 0.85) and the
apex point the one nearest to (0, 0.85) (paper section 2.3; the landmarks come from the rule
table). The bundle is the Dijkstra shortest path between them on the endocardial graph, so it is a
graph geodesic with no length cap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError
from .surface_graph import VentricleGraph, shortest_paths, walk_back


@dataclass(frozen=True, eq=False)
class Bundle:
    """One ventricle's bundle branch.

    Attributes:
        path: (b,) local node indices from the His point (``path[0]``) to the apex point.
        distance_mm: (b,) path length from the His point to each bundle node.
    """

    path: np.ndarray
    distance_mm: np.ndarray

    @property
    def his(self) -> int:
        """Local node index of the His point (``path[0]``)."""
        return int(self.path[0])

    @property
    def apex(self) -> int:
        """Local node index of the apex point (``path[-1]``)."""
        return int(self.path[-1])

    @property
    def length_mm(self) -> float:
        """Bundle length from the His point to the apex point, mm."""
        return float(self.distance_mm[-1])


def his_bundle(graph: VentricleGraph, his=(1.0, 0.85), apex=(0.0, 0.85), source: str | None = None) -> Bundle:
    """Geodesic from the His landmark to the apex landmark on ``graph``."""
    start, end = graph.nearest(*his), graph.nearest(*apex)
    if start == end:
        raise GeometryError(
            f"{source or '<in memory>'}: field '{graph.ventricle}_endocardium': the His point {his} and the apex "
            f"point {apex} snap to the same node; the ventricular coordinates do not span the ventricle"
        )
    dist, pred = shortest_paths(graph.csr, [start], min_only=False)
    path = walk_back(pred[0], end)
    return Bundle(path=path, distance_mm=dist[0][path])
