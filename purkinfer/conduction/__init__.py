"""Conduction system: candidate roots, His bundle, routing rules, root times, minimal and full
networks, PMJs, export.

Main entry point: :class:`PurkinjeSystem` (built once per heart). See ``system.py``.
"""

from .bullseye import BULLSEYE_SEGMENTS, bullseye_segments
from .config import ConductionConfig
from .full_config import FullNetworkConfig
from .full_network import FullNetwork, PMJCandidates, grow_full_network
from .network import PurkinjeNetwork, length_from_his, times_from_distance
from .pmj import endocardial_areas, sample_pmj_candidates
from .rules import DEFAULT_RULES, Adaptation, Box, Rule, RuleTable, load_rules, rules_from_dict
from .system import PurkinjeSystem

__all__ = [
    "BULLSEYE_SEGMENTS",
    "DEFAULT_RULES",
    "Adaptation",
    "Box",
    "ConductionConfig",
    "FullNetwork",
    "FullNetworkConfig",
    "PMJCandidates",
    "PurkinjeNetwork",
    "PurkinjeSystem",
    "Rule",
    "RuleTable",
    "bullseye_segments",
    "endocardial_areas",
    "grow_full_network",
    "length_from_his",
    "load_rules",
    "rules_from_dict",
    "sample_pmj_candidates",
    "times_from_distance",
]
