"""The recipe's root-set prior, ``[prior.roots]``: one count over all candidate roots, or a count
per ventricle (``[prior.roots.lv]``, ``[prior.roots.rv]``) whose minimum may be 0, as a bundle-
branch block needs. The engine sees only group labels (the candidates' ventricle, 0 = LV, 1 = RV).

One count::

    [prior.roots]
    count_min = 3          # roots in the whole heart, >= 1
    count_max = 9
    count_mean = 6.0       # discretised normal on [min, max]
    count_std = 1.0

Per ventricle (count_mean / count_std per ventricle, both or neither: neither is uniform on
[min, max]; the top level may only bound the total, default at least 1 root). The ranges count the
roots among the candidates a conduction configuration leaves: a ventricle whose bundle is
completely blocked (the LV under ``lbbb``) has none, and so 0 roots, whatever its minimum::

    [prior.roots]
    count_min = 1          # optional: total roots
    count_max = 8
    [prior.roots.lv]
    count_min = 0          # an LV with no roots of its own (LBBB)
    count_max = 4
    [prior.roots.rv]
    count_min = 1
    count_max = 4
    count_mean = 2.0
    count_std = 1.0
"""

from __future__ import annotations

import numpy as np

from ..config import check_keys, number
from ..errors import ConfigError, where
from ..infer import RootSetPrior

#: The paper's count prior over all candidate roots.
DEFAULT_ROOTS = {"count_min": 3, "count_max": 9, "count_mean": 6.0, "count_std": 1.0}
#: Per-ventricle table names, in the order of the candidates' ventricle labels (0 = LV, 1 = RV).
VENTRICLES = ("lv", "rv")
COUNT_KEYS = ("count_min", "count_max", "count_mean", "count_std")


def parse_root_prior(table: dict, source: str) -> dict:
    """Validate a ``[prior.roots]`` table; returns the dict the recipe keeps as ``roots``: the
    four count keys (defaults filled in) for one count, or ``{"count_min": total min,
    "count_max": total max or None, "lv": {...}, "rv": {...}}`` per ventricle."""
    table = dict(table)
    check_keys(table, (*COUNT_KEYS, *VENTRICLES), source, prefix="prior.roots.")
    if not any(v in table for v in VENTRICLES):
        roots = {**DEFAULT_ROOTS, **table}
        for key in ("count_min", "count_max"):
            number(roots[key], source, "prior.roots." + key, integer=True, low=1)
        if roots["count_min"] > roots["count_max"]:
            raise ConfigError(f"{where(source, 'prior.roots')}: count_min > count_max")
        number(roots["count_std"], source, "prior.roots.count_std", positive=True)
        number(roots["count_mean"], source, "prior.roots.count_mean")
        return roots
    for v in VENTRICLES:
        if v not in table:
            other = next(w for w in VENTRICLES if w in table)
            raise ConfigError(
                f"{where(source, 'prior.roots.' + v)}: missing; with [prior.roots.{other}] "
                f"every ventricle needs its count table ({', '.join(VENTRICLES)})"
            )
    for key in ("count_mean", "count_std"):
        if key in table:
            raise ConfigError(
                f"{where(source, 'prior.roots.' + key)}: with per-ventricle counts the count "
                f"distribution is set per ventricle; move {key} into [prior.roots.lv] and "
                "[prior.roots.rv] (the top level may only bound the total: count_min, count_max)"
            )
    roots = {
        "count_min": number(table.get("count_min", 1), source, "prior.roots.count_min", integer=True, low=1),
        "count_max": number(table.get("count_max"), source, "prior.roots.count_max", integer=True, low=1, allow_none=True),
    }
    if roots["count_max"] is not None and roots["count_min"] > roots["count_max"]:
        raise ConfigError(f"{where(source, 'prior.roots')}: count_min > count_max")
    for v in VENTRICLES:
        roots[v] = _group(table[v], source, f"prior.roots.{v}.")
    lows = sum(roots[v]["count_min"] for v in VENTRICLES)
    highs = sum(roots[v]["count_max"] for v in VENTRICLES)
    if roots["count_max"] is not None and lows > roots["count_max"]:
        raise ConfigError(
            f"{where(source, 'prior.roots.count_max')}: {roots['count_max']} is below the "
            f"ventricles' minimum counts, which sum to {lows}"
        )
    if highs < roots["count_min"]:
        raise ConfigError(
            f"{where(source, 'prior.roots.count_min')}: {roots['count_min']} is above the "
            f"ventricles' maximum counts, which sum to {highs}"
        )
    return roots


def _group(table, source: str, prefix: str) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(
            f"{where(source, prefix[:-1])}: expected a table with count_min, count_max "
            f"(and optionally count_mean, count_std), got {table!r}"
        )
    check_keys(table, COUNT_KEYS, source, prefix=prefix, required=("count_min", "count_max"))
    out = {k: number(table[k], source, prefix + k, integer=True, low=0) for k in ("count_min", "count_max")}
    if out["count_min"] > out["count_max"]:
        raise ConfigError(f"{where(source, prefix[:-1])}: count_min {out['count_min']} > count_max {out['count_max']}")
    if ("count_mean" in table) != ("count_std" in table):
        missing = "count_std" if "count_mean" in table else "count_mean"
        raise ConfigError(
            f"{where(source, prefix + missing)}: give count_mean and count_std together "
            "(or neither, for a uniform count on [count_min, count_max])"
        )
    if "count_mean" in table:
        out["count_mean"] = number(table["count_mean"], source, prefix + "count_mean")
        out["count_std"] = number(table["count_std"], source, prefix + "count_std", positive=True)
    return out


def root_set_prior(roots: dict, ventricle, source: str, heart_name: str = "the heart") -> RootSetPrior:
    """The :class:`~purkinfer.infer.RootSetPrior` of a parsed ``roots`` table over candidates whose
    ventricles are ``ventricle`` (K,) (0 = LV, 1 = RV).

    Per ventricle, the range holds for the candidates the conduction configuration leaves, so one
    recipe serves every configuration: a ventricle's maximum is capped at its candidate count, and
    a ventricle left with no candidates (its bundle completely blocked: the LV under ``lbbb``) has
    0 roots whatever its minimum; a minimum above a non-zero candidate count is an error naming the
    field."""
    ventricle = np.asarray(ventricle, dtype=np.int64).reshape(-1)
    k = len(ventricle)
    if not any(v in roots for v in VENTRICLES):
        if roots["count_max"] > k:
            raise ConfigError(
                f"{where(source, 'prior.roots.count_max')}: {roots['count_max']} roots but "
                f"{heart_name} has only {k} candidate roots under this conduction configuration"
            )
        return RootSetPrior(k, **{key: roots[key] for key in COUNT_KEYS})
    counts = []
    for label, v in enumerate(VENTRICLES):
        spec = dict(roots[v])
        have = int((ventricle == label).sum())
        if have == 0:  # the configuration blocks this ventricle's bundle: no roots of its own
            spec = {"count_min": 0, "count_max": 0}
        if spec["count_min"] > have:
            raise ConfigError(
                f"{where(source, f'prior.roots.{v}.count_min')}: {spec['count_min']} roots but "
                f"{heart_name} has only {have} {v.upper()} candidate roots under this conduction "
                "configuration"
            )
        spec["count_max"] = min(spec["count_max"], have)
        counts.append(spec)
    total_max = k if roots["count_max"] is None else min(roots["count_max"], k)
    try:
        return RootSetPrior.per_group(ventricle, counts, roots["count_min"], total_max)
    except ConfigError as exc:
        raise ConfigError(f"{where(source, 'prior.roots')}: {exc}") from None
