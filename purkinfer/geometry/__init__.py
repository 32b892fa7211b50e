"""Geometry: the :class:`Heart`, loaders, the synthetic biventricle, coordinates and fibres."""

from .heart import Heart
from .meshing import mesh_quality

__all__ = ["Heart", "mesh_quality"]
