"""Ionic models with one interface (:class:`CellModel`): state (S, n_cells), ``initial_state``,
``step(state, i_stim, dt)`` (Rush–Larsen), ``v_index``; mV, ms, µA/µF."""

from __future__ import annotations

from ...errors import ConfigError, where
from .base import CellModel, rush_larsen
from .bueno_orovio import BuenoOrovio
from .mitchell_schaeffer import MitchellSchaeffer
from .tentusscher2006 import TenTusscher2006
from .tor_ord import ToRORd
from .trovato2020 import Trovato2020

#: name -> (class, takes a celltype)
MODELS = {
    "mitchell_schaeffer": (MitchellSchaeffer, False),
    "bueno_orovio": (BuenoOrovio, True),
    "tentusscher2006": (TenTusscher2006, True),
    "tor_ord": (ToRORd, True),
    "trovato2020": (Trovato2020, False),
}
ALIASES = {
    "ms": "mitchell_schaeffer",
    "bo": "bueno_orovio",
    "minimal": "bueno_orovio",
    "tt06": "tentusscher2006",
    "tentusscher": "tentusscher2006",
    "torord": "tor_ord",
    "tor-ord": "tor_ord",
    "tomek2019": "tor_ord",
    "trovato": "trovato2020",
    "purkinje": "trovato2020",
}


def get_cell_model(spec: str, **kwargs) -> CellModel:
    """Model from a name like ``"tt06"``, ``"tt06:endo"``, ``"bueno_orovio:m"``, ``"ms"``."""
    name, _, celltype = str(spec).lower().partition(":")
    name = ALIASES.get(name, name)
    if name not in MODELS:
        raise ConfigError(
            f"{where('cell model', 'name')}: unknown {spec!r}; expected one of "
            f"{sorted(MODELS) + sorted(ALIASES)} (optionally ':epi', ':endo', ':m')"
        )
    cls, typed = MODELS[name]
    if celltype:
        if not typed:
            raise ConfigError(f"{where('cell model', 'name')}: {name} has no cell types, got {spec!r}")
        kwargs["celltype"] = celltype
    return cls(**kwargs)


def cell_family(spec: str) -> str | None:
    """The family of a model name whose model has cell types (endo / mid / epi), as
    :data:`MODELS` names it: ``"tt06"`` and ``"tt06:epi"`` -> ``"tentusscher2006"``, ``"bo"`` ->
    ``"bueno_orovio"``, ``"torord"`` -> ``"tor_ord"``; None for a model without cell types
    (``"ms"``, ``"trovato2020"``). A cell type after ``:`` is ignored.

    Raises ConfigError for an unknown model name."""
    name = str(spec).lower().partition(":")[0]
    name = ALIASES.get(name, name)
    if name not in MODELS:
        raise ConfigError(f"{where('cell model', 'name')}: unknown {spec!r}; expected one of {sorted(MODELS) + sorted(ALIASES)}")
    return name if MODELS[name][1] else None


__all__ = [
    "MODELS",
    "BuenoOrovio",
    "CellModel",
    "MitchellSchaeffer",
    "TenTusscher2006",
    "ToRORd",
    "Trovato2020",
    "cell_family",
    "get_cell_model",
    "rush_larsen",
]
