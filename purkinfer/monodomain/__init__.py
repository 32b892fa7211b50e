"""Monodomain: voxel grids, sparse diffusion operators, ionic models, stimuli, time stepping,
the Purkinje cable domain and its PMJ coupling to the tissue, and conductivity / PMJ calibration
(hexahedral finite volumes on a regular lattice and a 1D graph, as MonoAlg3D)."""

from .cells import BuenoOrovio, CellModel, MitchellSchaeffer, TenTusscher2006, get_cell_model
from .coupled import CoupledResult, CoupledSolver, PMJLinks, link_pmjs, transitional_patches
from .grid import VoxelGrid
from .operators import CHI, CM, Conductivity, DiffusionOperator, build_operator
from .purkinje import PurkinjeDomain
from .solver import MonodomainResult, MonodomainSolver, simulate
from .stimuli import Stimulus, box, his_stimulus, pmj_stimuli, sphere, spheres
from .transmural import TransmuralCellModel, transmural_labels, transmural_model

__all__ = [
    "CHI",
    "CM",
    "BuenoOrovio",
    "CellModel",
    "Conductivity",
    "CoupledResult",
    "CoupledSolver",
    "DiffusionOperator",
    "MitchellSchaeffer",
    "MonodomainResult",
    "MonodomainSolver",
    "PMJLinks",
    "PurkinjeDomain",
    "Stimulus",
    "TenTusscher2006",
    "TransmuralCellModel",
    "VoxelGrid",
    "box",
    "build_operator",
    "get_cell_model",
    "his_stimulus",
    "link_pmjs",
    "pmj_stimuli",
    "simulate",
    "sphere",
    "spheres",
    "transitional_patches",
    "transmural_labels",
    "transmural_model",
]
