"""Conduction-system configuration: how fast the Purkinje tree conducts, how roots are sampled.

TOML layout (``models/conduction/pk200.toml``)::

    [conduction]
    name = "pk200"
    mode = "purkinje"            # "purkinje": t = path length / speed; "simultaneous": t = 0
    purkinje_speed = 2.0         # mm/ms (= m/s); required for mode = "purkinje"
    lv_spacing_mm = 15.0         # candidate root spacing on the LV endocardium
    rv_spacing_mm = 25.0         # ... on the RV endocardium
    rules = "default"            # "default" or a rule-table TOML, relative to this file
    block = "none"               # conduction block: none, lbbb, rbbb, lafb, lpfb (see BLOCKS)
    block_delay_ms = 20.0        # optional: a partial block (the bundle conducts, this much later)

Blocks (bundle-branch and fascicular): ``lbbb`` (the left bundle conducts nothing: no LV root is
reached through it, the LV is activated through the septum and working myocardium), ``rbbb`` (the
same for the right bundle), ``lafb`` / ``lpfb`` (left anterior / posterior fascicle: the LV rule
regions it serves get no roots). With ``block_delay_ms`` the block is partial: the affected roots
fire that much later instead of never. A recipe can infer that delay instead (``[prior]
bundle_delay_ms = [low, high]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import check_keys, is_file, number, read_toml
from ..errors import ConfigError, where
from .rules import DEFAULT_RULES, RuleTable, load_rules

MODES = ("purkinje", "simultaneous")
#: Block name -> (ventricle, rule names affected; empty: every rule of that ventricle).
BLOCKS = {
    "none": (None, ()),
    "lbbb": ("lv", ()),
    "rbbb": ("rv", ()),
    "lafb": ("lv", ("lv_paraseptal_anterior", "lv_freewall")),
    "lpfb": ("lv", ("lv_paraseptal_posterior",)),
}


@dataclass(frozen=True)
class ConductionConfig:
    """One conduction-system configuration (defaults: the paper's 2 m/s Purkinje).

    Attributes:
        name: label.
        mode: ``"purkinje"`` (root time = His->root path length / ``purkinje_speed``) or
            ``"simultaneous"`` (every root fires at 0 ms, Camps et al. 2021).
        purkinje_speed: mm/ms (= m/s); ignored for ``"simultaneous"``.
        lv_spacing_mm, rv_spacing_mm: candidate root spacing (paper: 15 mm LV, 25 mm RV).
        rules: the routing-rule table.
        block: a conduction block (:data:`BLOCKS`); ``block_delay_ms``: None for a complete
            block, else the extra delay (ms) of the affected roots (a partial block).
    """

    name: str = "pk200"
    mode: str = "purkinje"
    purkinje_speed: float = 2.0
    lv_spacing_mm: float = 15.0
    rv_spacing_mm: float = 25.0
    rules: RuleTable = DEFAULT_RULES
    block: str = "none"
    block_delay_ms: float | None = None
    source: str = "<in memory>"

    def __post_init__(self):
        src = self.source
        if self.mode not in MODES:
            raise ConfigError(f"{src}: field 'mode': expected one of {MODES}, got {self.mode!r}")
        for key, unit in (("purkinje_speed", "mm/ms"), ("lv_spacing_mm", "mm"), ("rv_spacing_mm", "mm")):
            object.__setattr__(self, key, number(getattr(self, key), src, key, positive=True, unit=unit))
        if self.block not in BLOCKS:
            raise ConfigError(f"{src}: field 'block': expected one of {list(BLOCKS)}, got {self.block!r}")
        if self.block_delay_ms is not None:
            if self.block == "none":
                raise ConfigError(f"{src}: field 'block_delay_ms': needs a block (lbbb, rbbb, lafb, lpfb)")
            object.__setattr__(self, "block_delay_ms", number(self.block_delay_ms, src, "block_delay_ms", low=0.0, unit="ms"))
        if not isinstance(self.rules, RuleTable):
            raise ConfigError(f"{src}: field 'rules': expected a RuleTable, got {type(self.rules).__name__}")

    @property
    def simultaneous(self) -> bool:
        """True when every root fires at 0 ms (``mode = "simultaneous"``), whatever its path length."""
        return self.mode == "simultaneous"

    def blocked_candidates(self, ventricle, ab, rt) -> np.ndarray:
        """(K,) bool: the candidate roots the block affects, from their ventricle codes (0 LV,
        1 RV) and (ab, rt) coordinates (the rule regions the blocked fascicle serves)."""
        side, rules = BLOCKS[self.block]
        ventricle = np.asarray(ventricle)
        if side is None:
            return np.zeros(ventricle.shape, dtype=bool)
        code = 0 if side == "lv" else 1
        hit = ventricle == code
        if rules:
            unknown = sorted(set(rules) - set(self.rules.names))
            if unknown:
                raise ConfigError(
                    f"{self.source}: field 'block': {self.block} needs the rule regions "
                    f"{unknown}, which the rule table {self.rules.source} lacks"
                )
            assigned = self.rules.assign(side, np.asarray(ab, float), np.asarray(rt, float))
            wanted = [self.rules.names.index(r) for r in rules]
            hit &= np.isin(assigned, wanted)
        return hit

    @classmethod
    def from_toml(cls, path: str | Path) -> ConductionConfig:
        """Read a configuration (layout: module docstring); unknown keys are errors."""
        path = Path(path)
        data = read_toml(path, "conduction")
        section = data.get("conduction")
        if not isinstance(section, dict) or set(data) != {"conduction"}:
            raise ConfigError(f"{path}: field 'conduction': expected exactly one [conduction] table")
        check_keys(
            section,
            ("name", "mode", "purkinje_speed", "lv_spacing_mm", "rv_spacing_mm", "rules", "block", "block_delay_ms"),
            str(path),
        )
        mode = section.get("mode", "purkinje")
        if mode == "purkinje" and "purkinje_speed" not in section:
            raise ConfigError(f"{path}: field 'purkinje_speed': required when mode = 'purkinje' (mm/ms)")
        rules_spec = section.get("rules", "default")
        if rules_spec == "default":
            rules = DEFAULT_RULES
        elif isinstance(rules_spec, str):
            rules_path = path.parent / rules_spec
            if not is_file(rules_path):  # the message names this file: the rule table's is the missing one
                raise ConfigError(
                    f"{where(str(path), 'rules')}: rule table {str(rules_path)!r} not found (a path relative to this file)"
                )
            try:
                rules = load_rules(rules_path)
            except ConfigError as exc:  # the rule table's own error, prefixed with this file and field
                raise ConfigError(f"{where(str(path), 'rules')}: in the rule table: {exc}") from None
        else:
            raise ConfigError(f"{path}: field 'rules': expected 'default' or a TOML path, got {rules_spec!r}")
        kwargs = {k: section[k] for k in ("purkinje_speed", "lv_spacing_mm", "rv_spacing_mm") if k in section}
        name = section.get("name", path.stem)
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where(str(path), 'name')}: expected a name (a non-empty string), got {name!r}")
        return cls(
            name=name,
            mode=str(mode),
            rules=rules,
            source=str(path),
            block=str(section.get("block", "none")),
            block_delay_ms=section.get("block_delay_ms"),
            **kwargs,
        )
