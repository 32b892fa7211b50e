"""Routing rules of the human-based Purkinje tree as a declarative table.

A rule says which endocardial nodes it serves (a *region*: a union of boxes in the Cobiveco
coordinates ``ab`` (apex 0 -> base 1) and ``rt`` (periodic in [0, 1)), in one ventricle), which
part of that ventricle's His bundle the branches leave from (``bundle_ab``), how the bundle node
is chosen (``attach``), and through which waypoints (``via``, (ab, rt) pairs) the branches are
routed before they fan out to the region. Rules are applied in table order and the first rule
whose region contains a node serves it; any overlap between two rules must be declared by the
later rule in ``yields_to`` so overlaps are never accidental.

The default table, :data:`DEFAULT_RULES`, reproduces the paper's rules (Camps, Arantes Berg et al.
2024, section 2.3) in the order of the authors' refactored code:

1. ``rv_ribcage``: RV apical (ab < 0.2) and free-wall (0.2 <= rt < 0.5) nodes connect to the
   non-basal bundle node (ab <= 0.8) with the most similar ``ab`` ("rib cage").
2. ``lv_apical_septal``: LV apical (ab < 0.4) and septal (rt >= 0.7) nodes connect to their
   geodesically nearest apical bundle node (ab <= 0.4).
3. ``rv_septal_paraseptal``: RV septal and paraseptal nodes (rt >= 0.5 or rt < 0.2) connect to
   their nearest apical RV bundle node (ab <= 0.2); yields the RV apex to rule 1.
4. ``lv_paraseptal_anterior`` / 5. ``lv_paraseptal_posterior``: non-apical LV paraseptal nodes
   route through the mid-paraseptal-apical point (0.4, 0.6) / (0.4, 0.1), which itself connects to
   the nearest apical bundle node.
6. ``lv_freewall``: non-apical LV free-wall nodes route through (0.4, 0.35).

Intervals are half-open ``[lo, hi)`` (an upper bound of 1 is inclusive); an ``rt`` interval with
``lo > hi`` wraps through 0. Tables load from TOML with :func:`load_rules` (see
``models/conduction/rules/camps2024.toml``, identical to the default).

A table is written for an idealised ventricle, and a real geometry may leave part of a rule empty
(an endocardium cut above the apex has no apical bundle, a coarse one no node near a waypoint).
The rule then adapts in the one way that keeps its intent, and records an :class:`Adaptation`
(rule, field, requested, used) that the conduction system reports:

- ``bundle_ab``: no node of the ventricle's bundle has ``ab`` in the interval -> the branches leave
  from the bundle nodes whose ``ab`` is closest to it (the nearest end of that bundle);
- ``via``: no endocardial node lies within one edge (in (ab, rt)) of the waypoint -> the leg runs
  to the node nearest to it, as it always does; the record says how far that node is;
- ``region``: no eligible node lies in the region -> the rule serves no node (its nodes do not
  exist on this geometry; the coverage check guarantees every eligible node has a rule).

Where nothing is empty the rules apply exactly as written and nothing is recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import check_keys, number, read_toml
from ..errors import ConfigError, where

VENTRICLES = ("lv", "rv")
ATTACH_MODES = ("nearest", "same_ab")


def _interval(value, source: str, name: str, periodic: bool) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: field '{name}': expected [lo, hi], got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or not (0.0 <= lo <= 1.0 and 0.0 <= hi <= 1.0):
        raise ConfigError(f"{source}: field '{name}': bounds must lie in [0, 1], got [{lo}, {hi}]")
    if not periodic and lo > hi:
        raise ConfigError(f"{source}: field '{name}': expected lo <= hi, got [{lo}, {hi}]")
    return lo, hi


def _in_interval(x: np.ndarray, lo: float, hi: float, periodic: bool) -> np.ndarray:
    """Half-open membership ``lo <= x < hi`` (``hi == 1`` inclusive); wraps when periodic and lo > hi."""
    upper = x <= hi if hi >= 1.0 else x < hi
    if periodic and lo > hi:
        return (x >= lo) | upper
    return (x >= lo) & upper


@dataclass(frozen=True)
class Box:
    """A box in (ab, rt): ``ab`` in [lo, hi), ``rt`` in [lo, hi) (wrapping through 0 if lo > hi)."""

    ab: tuple[float, float] = (0.0, 1.0)
    rt: tuple[float, float] = (0.0, 1.0)

    def contains(self, ab: np.ndarray, rt: np.ndarray) -> np.ndarray:
        """(n,) bool for coordinate arrays of shape (n,)."""
        return _in_interval(ab, *self.ab, periodic=False) & _in_interval(rt % 1.0, *self.rt, periodic=True)


@dataclass(frozen=True)
class Rule:
    """One routing rule (see the module docstring for the meaning of each field)."""

    name: str
    ventricle: str
    region: tuple[Box, ...]
    bundle_ab: tuple[float, float] = (0.0, 1.0)
    attach: str = "nearest"
    via: tuple[tuple[float, float], ...] = ()
    yields_to: tuple[str, ...] = ()

    def contains(self, ab: np.ndarray, rt: np.ndarray) -> np.ndarray:
        """(n,) bool: nodes inside the rule's region (union of its boxes)."""
        out = np.zeros(np.shape(ab), dtype=bool)
        for box in self.region:
            out |= box.contains(ab, rt)
        return out


@dataclass(frozen=True)
class RuleTable:
    """An ordered rule table plus the landmarks it relies on.

    Attributes:
        rules: applied in order, first match wins.
        his: (ab, rt) of the His (atrioventricular) point in each ventricle.
        apex: (ab, rt) of the bundle's apical end in each ventricle.
        max_ab: Purkinje grows (and roots lie) only where ``ab <= max_ab``.
        source: where the table came from (for error messages).
    """

    rules: tuple[Rule, ...]
    his: tuple[float, float] = (1.0, 0.85)
    apex: tuple[float, float] = (0.0, 0.85)
    max_ab: float = 0.8
    source: str = "<in memory>"
    _names: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        names = tuple(rule.name for rule in self.rules)
        object.__setattr__(self, "_names", names)
        src = self.source
        if not self.rules:
            raise ConfigError(f"{src}: field 'rules': the table is empty")
        if len(set(names)) != len(names):
            raise ConfigError(f"{src}: field 'rules': duplicate rule names in {list(names)}")
        if not 0.0 < float(self.max_ab) <= 1.0:
            raise ConfigError(f"{src}: field 'max_ab': expected a value in (0, 1], got {self.max_ab}")
        for key in ("his", "apex"):
            _interval(getattr(self, key), src, key, periodic=True)
        if tuple(self.his) == tuple(self.apex):
            raise ConfigError(
                f"{src}: field 'landmarks': the His point and the apex point coincide at {tuple(self.his)}, "
                "so no ventricle has a bundle between them"
            )
        for i, rule in enumerate(self.rules):
            where_ = f"rules[{i}] ({rule.name})"
            if rule.ventricle not in VENTRICLES:
                raise ConfigError(f"{src}: field '{where_}.ventricle': expected 'lv' or 'rv', got {rule.ventricle!r}")
            if rule.attach not in ATTACH_MODES:
                raise ConfigError(f"{src}: field '{where_}.attach': expected one of {ATTACH_MODES}, got {rule.attach!r}")
            if not rule.region:
                raise ConfigError(f"{src}: field '{where_}.region': needs at least one box")
            for y in rule.yields_to:
                if y not in names[:i]:
                    raise ConfigError(
                        f"{src}: field '{where_}.yields_to': {y!r} is not an earlier rule (earlier: {list(names[:i])})"
                    )

    @property
    def names(self) -> tuple[str, ...]:
        """Rule names, in table order."""
        return self._names

    def for_ventricle(self, ventricle: str) -> list[tuple[int, Rule]]:
        """(table index, rule) pairs of one ventricle, in table order."""
        return [(i, r) for i, r in enumerate(self.rules) if r.ventricle == ventricle]

    def membership(self, ventricle: str, ab: np.ndarray, rt: np.ndarray) -> np.ndarray:
        """(R, n) bool: node j lies in the region of the r-th rule of the table (other ventricle's rules: False)."""
        out = np.zeros((len(self.rules), len(ab)), dtype=bool)
        for i, rule in self.for_ventricle(ventricle):
            out[i] = rule.contains(ab, rt)
        return out

    def assign(self, ventricle: str, ab: np.ndarray, rt: np.ndarray) -> np.ndarray:
        """(n,) int: index of the first rule serving each node (``-1``: none, or above ``max_ab``)."""
        member = self.membership(ventricle, ab, rt)
        first = np.where(member.any(axis=0), member.argmax(axis=0), -1)
        first[ab > self.max_ab] = -1
        return first

    def check_coverage(self, ventricle: str, ab: np.ndarray, rt: np.ndarray, source: str | None = None) -> None:
        """Raise :class:`ConfigError` if a node with ``ab <= max_ab`` has no rule, or two undeclared rules."""
        src = source or self.source
        eligible = ab <= self.max_ab
        member = self.membership(ventricle, ab, rt)[:, eligible]
        e_ab, e_rt = ab[eligible], rt[eligible]
        gap = ~member.any(axis=0)
        if gap.any():
            j = int(np.flatnonzero(gap)[0])
            raise ConfigError(
                f"{src}: field 'rules': {int(gap.sum())} {ventricle.upper()} endocardial nodes below ab "
                f"{self.max_ab} are served by no rule (e.g. ab {e_ab[j]:.3f}, rt {e_rt[j]:.3f})"
            )
        for later, rule in enumerate(self.rules):
            for earlier in range(later):
                both = member[earlier] & member[later]
                if both.any() and self.rules[earlier].name not in rule.yields_to:
                    j = int(np.flatnonzero(both)[0])
                    raise ConfigError(
                        f"{src}: field 'rules': {rule.name!r} overlaps {self.rules[earlier].name!r} on "
                        f"{int(both.sum())} nodes (e.g. ab {e_ab[j]:.3f}, rt {e_rt[j]:.3f}) without declaring "
                        f"it in yields_to"
                    )


def coordinate_distance(ab: np.ndarray, rt: np.ndarray, point: tuple[float, float]) -> np.ndarray:
    """Distance in (ab, rt) from ``point`` = (ab, rt) to nodes (ab (n,), rt (n,)), rt periodic in [0, 1)."""
    drt = np.abs(np.asarray(rt) - point[1]) % 1.0
    drt = np.minimum(drt, 1.0 - drt)
    return np.hypot(np.asarray(ab) - point[0], drt)


@dataclass(frozen=True)
class Adaptation:
    """How one rule met a geometry on which part of it is empty (see the module docstring).

    Attributes:
        rule: the rule's name; ``ventricle``: ``"lv"`` or ``"rv"``.
        field: the rule field that adapted: ``"bundle_ab"``, ``"via[k]"`` or ``"region"``.
        requested: what the table asks for: the ``(lo, hi)`` ab interval (``bundle_ab``), the
            ``(ab, rt)`` waypoint (``via``), the region's boxes as ``((ab lo, hi), (rt lo, hi))``
            pairs (``region``).
        used: what the rule uses instead: the ``(lo, hi)`` ab span of the bundle nodes its
            branches leave from, the ``(ab, rt)`` of the node the waypoint snaps to, or None (the
            rule serves no node).
        reason: why, with the numbers of the geometry (e.g. the bundle's ab span).
    """

    rule: str
    ventricle: str
    field: str
    requested: tuple
    used: tuple | None
    reason: str

    def as_dict(self) -> dict:
        """JSON-ready form (tuples as lists)."""

        def plain(x):
            return [plain(v) for v in x] if isinstance(x, tuple) else x

        return {
            "rule": self.rule,
            "ventricle": self.ventricle,
            "field": self.field,
            "requested": plain(self.requested),
            "used": plain(self.used),
            "reason": self.reason,
        }

    def __str__(self) -> str:
        used = "nothing" if self.used is None else _fmt(self.used)
        return (
            f"rule {self.rule!r} ({self.ventricle.upper()}): field {self.field!r}: requested "
            f"{_fmt(self.requested)}, used {used}: {self.reason}"
        )


def _fmt(x) -> str:
    if isinstance(x, tuple):
        return "[" + ", ".join(_fmt(v) for v in x) + "]"
    return f"{x:.3f}" if isinstance(x, float) else str(x)


def bundle_part(rule: Rule, bundle_ab: np.ndarray) -> tuple[np.ndarray, Adaptation | None]:
    """Which bundle nodes a rule's branches leave from.

    Args:
        rule: the rule (its ``bundle_ab`` interval, inclusive at both ends).
        bundle_ab: (b,) ab of the nodes of the rule's ventricle's bundle, b >= 1.

    Returns:
        (b,) bool mask, and None when the interval holds a bundle node; else the mask of the
        bundle nodes whose ab is closest to the interval and the :class:`Adaptation` saying so.
    """
    lo, hi = rule.bundle_ab
    bab = np.asarray(bundle_ab, dtype=np.float64)
    inside = (bab >= lo) & (bab <= hi)
    if inside.any():
        return inside, None
    gap = np.maximum(lo - bab, bab - hi)
    nearest = gap == gap.min()
    used = (float(bab[nearest].min()), float(bab[nearest].max()))
    reason = (
        f"no {rule.ventricle.upper()} bundle node has ab in [{lo}, {hi}] (the bundle spans ab "
        f"[{bab.min():.3f}, {bab.max():.3f}]); the branches leave from the bundle node(s) nearest to it"
    )
    return nearest, Adaptation(rule.name, rule.ventricle, "bundle_ab", (float(lo), float(hi)), used, reason)


def _box(spec, src: str, name: str) -> Box:
    if not isinstance(spec, dict) or not set(spec) <= {"ab", "rt"}:
        raise ConfigError(f"{src}: field '{name}': expected a table with keys 'ab' and/or 'rt', got {spec!r}")
    return Box(
        ab=_interval(spec.get("ab", (0.0, 1.0)), src, f"{name}.ab", periodic=False),
        rt=_interval(spec.get("rt", (0.0, 1.0)), src, f"{name}.rt", periodic=True),
    )


def rules_from_dict(data: dict, source: str = "<in memory>") -> RuleTable:
    """Build a :class:`RuleTable` from the TOML layout (``max_ab``, ``[landmarks]``, ``[[rules]]``)."""
    check_keys(data, ("max_ab", "landmarks", "rules"), source)
    marks = data.get("landmarks", {})
    if not isinstance(marks, dict) or not set(marks) <= {"his", "apex"}:
        raise ConfigError(f"{source}: field 'landmarks': expected keys 'his' and/or 'apex', got {marks!r}")
    rules = []
    raw = data.get("rules")
    if not isinstance(raw, list):
        raise ConfigError(f"{source}: field 'rules': expected an array of tables [[rules]]")
    rule_keys = {"name", "ventricle", "region", "bundle_ab", "attach", "via", "yields_to"}
    for i, spec in enumerate(raw):
        name = f"rules[{i}]"
        if not isinstance(spec, dict) or "name" not in spec or "ventricle" not in spec or "region" not in spec:
            raise ConfigError(f"{source}: field '{name}': needs 'name', 'ventricle' and 'region'")
        check_keys(spec, rule_keys, source, prefix=f"{name}.")
        region = spec["region"]
        if isinstance(region, dict):
            region = [region]
        if not isinstance(region, list):
            raise ConfigError(f"{source}: field '{name}.region': expected a table or an array of tables")
        for key in ("via", "yields_to"):
            if not isinstance(spec.get(key, []), list):
                raise ConfigError(f"{where(source, name + '.' + key)}: expected an array, got {spec[key]!r}")
        for key in ("name", "ventricle", "attach"):
            if key in spec and not isinstance(spec[key], str):
                raise ConfigError(f"{where(source, name + '.' + key)}: expected a string, got {spec[key]!r}")
        if not all(isinstance(y, str) for y in spec.get("yields_to", [])):
            raise ConfigError(f"{where(source, name + '.yields_to')}: expected rule names, got {spec['yields_to']!r}")
        via = []
        for k, point in enumerate(spec.get("via", [])):
            via.append(_interval(point, source, f"{name}.via[{k}]", periodic=True))
        rules.append(
            Rule(
                name=str(spec["name"]),
                ventricle=str(spec["ventricle"]).lower(),
                region=tuple(_box(b, source, f"{name}.region[{k}]") for k, b in enumerate(region)),
                bundle_ab=_interval(spec.get("bundle_ab", (0.0, 1.0)), source, f"{name}.bundle_ab", periodic=False),
                attach=str(spec.get("attach", "nearest")),
                via=tuple(via),
                yields_to=tuple(str(y) for y in spec.get("yields_to", ())),
            )
        )
    kwargs = {}
    if "his" in marks:
        kwargs["his"] = _interval(marks["his"], source, "landmarks.his", periodic=True)
    if "apex" in marks:
        kwargs["apex"] = _interval(marks["apex"], source, "landmarks.apex", periodic=True)
    if "max_ab" in data:
        kwargs["max_ab"] = number(data["max_ab"], source, "max_ab")
    return RuleTable(rules=tuple(rules), source=source, **kwargs)


def load_rules(path: str | Path) -> RuleTable:
    """Read a rule table from a TOML file (layout: see ``models/conduction/rules/camps2024.toml``)."""
    return rules_from_dict(read_toml(path, "rules"), source=str(path))


#: The paper's rules (Camps, Arantes Berg et al. 2024, section 2.3), in the authors' order.
DEFAULT_RULES = RuleTable(
    rules=(
        Rule("rv_ribcage", "rv", (Box(ab=(0.0, 0.2)), Box(rt=(0.2, 0.5))), bundle_ab=(0.0, 0.8), attach="same_ab"),
        Rule("lv_apical_septal", "lv", (Box(ab=(0.0, 0.4)), Box(rt=(0.7, 1.0))), bundle_ab=(0.0, 0.4), attach="nearest"),
        Rule(
            "rv_septal_paraseptal", "rv", (Box(rt=(0.5, 0.2)),), bundle_ab=(0.0, 0.2), attach="nearest", yields_to=("rv_ribcage",)
        ),
        Rule(
            "lv_paraseptal_anterior",
            "lv",
            (Box(ab=(0.4, 1.0), rt=(0.5, 0.7)),),
            bundle_ab=(0.0, 0.4),
            attach="nearest",
            via=((0.4, 0.6),),
        ),
        Rule(
            "lv_paraseptal_posterior",
            "lv",
            (Box(ab=(0.4, 1.0), rt=(0.0, 0.2)),),
            bundle_ab=(0.0, 0.4),
            attach="nearest",
            via=((0.4, 0.1),),
        ),
        Rule(
            "lv_freewall", "lv", (Box(ab=(0.4, 1.0), rt=(0.2, 0.5)),), bundle_ab=(0.0, 0.4), attach="nearest", via=((0.4, 0.35),)
        ),
    ),
    source="purkinfer.conduction.rules.DEFAULT_RULES",
)
