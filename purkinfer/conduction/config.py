"""Conduction-system configuration: how fast the Purkinje tree conducts, how roots are sampled.

TOML layout (``models/conduction/pk200.toml``)::

    [conduction]
    name = "pk200"
    mode = "purkinje"            # "purkinje": t = path length / speed; "simultaneous": t = 0
    purkinje_speed = 2.0         # mm/ms (= m/s); required for mode = "purkinje"
    lv_spacing_mm = 15.0         # candidate root spacing on the LV endocardium
    rv_spacing_mm = 25.0         # ... on the RV endocardium
    rules = "default"            # "default" or a rule-table TOML, relative to this file
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..config import check_keys, number, read_toml
from ..errors import ConfigError
from .rules import DEFAULT_RULES, RuleTable, load_rules

MODES = ("purkinje", "simultaneous")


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
    """

    name: str = "pk200"
    mode: str = "purkinje"
    purkinje_speed: float = 2.0
    lv_spacing_mm: float = 15.0
    rv_spacing_mm: float = 25.0
    rules: RuleTable = DEFAULT_RULES
    source: str = "<in memory>"

    def __post_init__(self):
        src = self.source
        if self.mode not in MODES:
            raise ConfigError(f"{src}: field 'mode': expected one of {MODES}, got {self.mode!r}")
        for key, unit in (("purkinje_speed", "mm/ms"), ("lv_spacing_mm", "mm"),
                          ("rv_spacing_mm", "mm")):
            object.__setattr__(self, key, number(getattr(self, key), src, key, positive=True,
                                                 unit=unit))
        if not isinstance(self.rules, RuleTable):
            raise ConfigError(f"{src}: field 'rules': expected a RuleTable, got {type(self.rules).__name__}")

    @property
    def simultaneous(self) -> bool:
        return self.mode == "simultaneous"

    @classmethod
    def from_toml(cls, path: str | Path) -> ConductionConfig:
        """Read a configuration (layout: module docstring); unknown keys are errors."""
        path = Path(path)
        data = read_toml(path, "conduction")
        section = data.get("conduction")
        if not isinstance(section, dict) or set(data) != {"conduction"}:
            raise ConfigError(f"{path}: field 'conduction': expected exactly one [conduction] table")
        check_keys(section, ("name", "mode", "purkinje_speed", "lv_spacing_mm", "rv_spacing_mm",
                             "rules"), str(path))
        mode = section.get("mode", "purkinje")
        if mode == "purkinje" and "purkinje_speed" not in section:
            raise ConfigError(f"{path}: field 'purkinje_speed': required when mode = 'purkinje' (mm/ms)")
        rules_spec = section.get("rules", "default")
        if rules_spec == "default":
            rules = DEFAULT_RULES
        elif isinstance(rules_spec, str):
            rules = load_rules(path.parent / rules_spec)
        else:
            raise ConfigError(f"{path}: field 'rules': expected 'default' or a TOML path, got {rules_spec!r}")
        kwargs = {k: section[k] for k in ("purkinje_speed", "lv_spacing_mm", "rv_spacing_mm") if k in section}
        return cls(name=str(section.get("name", path.stem)), mode=str(mode), rules=rules, source=str(path), **kwargs)
