"""Configuration of the full-network growth (Berg et al. 2023 extra branching, paper Appendix 8.5).

TOML layout (``models/conduction/full-network.toml``; the ``[full_network]`` table may also sit
in a larger file, whose other tables are then ignored)::

    [full_network]
    name = "paper"
    dense_spacing_mm = 5.0          # PMJ candidate spacing in the dense region (paper: 0.5 cm)
    sparse_spacing_mm = 10.0        # ... in the sparse region (paper: 1 cm)
    intermediate_spacing_mm = 4.0   # spacing of the intermediate (space-filling) terminals
    branch_length_mm = 8.0          # l_d: longest new branch, geodesic along the endocardium
    # active_branch_length_mm = 24.0  # longest PMJ (active) branch; absent: l_d
    n_intermediate = 20             # N_i: attachment points the intermediate cost scans
    n_active = 200                  # N_a: attachment points the active (LAT) cost scans
    connection_rate = 25            # L_rate: a PMJ sweep every L_rate intermediate branches
    lat_error_ms = 2.0              # L_error: a PMJ is accepted if |Purkinje - target| < L_error
    max_ab = 0.8                    # Purkinje ceiling: no PMJ and no new branch above this ab
    min_bifurcation_angle_deg = 0.0 # 0: off; else the least angle between a new branch and the
                                    # cables already at its attachment node
    intermediate_cost = "length"    # CF_i: "length" (paper: least added length) or "lat"
                                    # (least |time - target| at the terminal among the N_i)
    prune = true                    # drop intermediate branches that lead to no PMJ
    seed = 0                        # visiting-order jitter of the intermediate terminals
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from ..config import check_keys, finite, read_toml
from ..errors import ConfigError

COSTS = ("length", "lat")

#: (field, kind, lower bound, upper bound, lower inclusive)
_CHECKS = (
    ("dense_spacing_mm", float, 0.0, math.inf, False),
    ("sparse_spacing_mm", float, 0.0, math.inf, False),
    ("intermediate_spacing_mm", float, 0.0, math.inf, False),
    ("branch_length_mm", float, 0.0, math.inf, False),
    ("n_intermediate", int, 1, 1_000_000, True),
    ("n_active", int, 1, 1_000_000, True),
    ("connection_rate", int, 1, 1_000_000, True),
    ("lat_error_ms", float, 0.0, math.inf, False),
    ("max_ab", float, 0.0, 1.0, False),
    ("min_bifurcation_angle_deg", float, 0.0, 180.0, True),
    ("seed", int, 0, 2**63 - 1, True),
)


@dataclass(frozen=True)
class FullNetworkConfig:
    """Parameters of the full-network growth (defaults: the paper's; lengths mm, times ms).

    Attributes:
        dense_spacing_mm, sparse_spacing_mm: PMJ candidate spacing per region (5, 10).
        intermediate_spacing_mm: spacing of the intermediate (inactive) terminal cloud (4).
        branch_length_mm: l_d, the longest new branch (8); every branch is a geodesic on the
            endocardial surface graph no longer than this.
        active_branch_length_mm: longest active (PMJ) branch; None (default): l_d. Shocker caps
            only the intermediate terminals' distance, not the active branches; a longer reach
            (e.g. 3 l_d) lets a PMJ reach a later or earlier part of the tree.
        n_intermediate, n_active: N_i (20) and N_a (200), attachment points scanned per branch.
        connection_rate: L_rate (25). lat_error_ms: L_error (2 ms).
        max_ab: Purkinje ceiling (0.8). min_bifurcation_angle_deg: 0 disables the check.
        intermediate_cost: CF_i, ``"length"`` (the paper's least added length) or ``"lat"`` (among
            the N_i nearest feasible attachments, the one whose time at the new terminal is closest
            to the target LAT there; a LAT-guided scaffold).
        prune: drop intermediate branches that end in no PMJ (True).
        seed: visiting-order jitter of the intermediate terminals; same seed, same network.
    """

    name: str = "paper"
    dense_spacing_mm: float = 5.0
    sparse_spacing_mm: float = 10.0
    intermediate_spacing_mm: float = 4.0
    branch_length_mm: float = 8.0
    active_branch_length_mm: float | None = None
    n_intermediate: int = 20
    n_active: int = 200
    connection_rate: int = 25
    lat_error_ms: float = 2.0
    max_ab: float = 0.8
    min_bifurcation_angle_deg: float = 0.0
    intermediate_cost: str = "length"
    prune: bool = True
    seed: int = 0
    source: str = "<in memory>"

    def __post_init__(self):
        src = self.source
        for key, kind, lo, hi, lo_incl in _CHECKS:
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{src}: field '{key}': expected a number, got {value!r}")
            if not finite(value):
                raise ConfigError(f"{src}: field '{key}': expected a finite number, got {value!r}")
            if kind is int and (not float(value).is_integer()):
                raise ConfigError(f"{src}: field '{key}': expected an integer, got {value!r}")
            value = kind(value)
            ok = math.isfinite(value) and (value >= lo if lo_incl else value > lo) and value <= hi
            if not ok:
                lb = "[" if lo_incl else "("
                raise ConfigError(f"{src}: field '{key}': expected a value in {lb}{lo}, {hi}], got {value!r}")
            object.__setattr__(self, key, value)
        reach = self.active_branch_length_mm
        if reach is not None:
            if isinstance(reach, bool) or not isinstance(reach, (int, float)):
                raise ConfigError(f"{src}: field 'active_branch_length_mm': expected a number, got {reach!r}")
            if not (finite(reach) and reach > 0):
                raise ConfigError(
                    f"{src}: field 'active_branch_length_mm': expected a positive finite length (mm), got {reach!r}"
                )
            object.__setattr__(self, "active_branch_length_mm", float(reach))
        if not isinstance(self.prune, bool):
            raise ConfigError(f"{src}: field 'prune': expected true or false, got {self.prune!r}")
        if self.intermediate_cost not in COSTS:
            raise ConfigError(f"{src}: field 'intermediate_cost': expected one of {COSTS}, got {self.intermediate_cost!r}")
        if not isinstance(self.name, str):
            raise ConfigError(f"{src}: field 'name': expected a string, got {self.name!r}")

    @classmethod
    def from_dict(cls, table: dict, source: str = "<in memory>") -> FullNetworkConfig:
        """Configuration from a ``[full_network]`` table; unknown keys raise ConfigError."""
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: field 'full_network': expected a table, got {type(table).__name__}")
        check_keys(table, {f.name for f in fields(cls)} - {"source"}, source)
        return cls(**table, source=source)

    @classmethod
    def from_toml(cls, path: str | Path) -> FullNetworkConfig:
        """Read the ``[full_network]`` table of a TOML file (layout: module docstring)."""
        path = Path(path)
        data = read_toml(path, "full_network")
        if "full_network" not in data:
            raise ConfigError(f"{path}: field 'full_network': expected a [full_network] table")
        return cls.from_dict(data["full_network"], source=str(path))

    @property
    def active_reach_mm(self) -> float:
        """The active-branch length limit in force (mm)."""
        if self.active_branch_length_mm is None:
            return self.branch_length_mm
        return self.active_branch_length_mm

    def as_dict(self) -> dict:
        """The parameters as a plain dict (for summaries)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "source"}
