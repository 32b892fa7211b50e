"""The worker's cache: each process (a Dask worker) builds a subject's heart and its Purkinje
systems once and keeps those of its last :data:`CACHE_SUBJECTS` subjects between jobs."""

from __future__ import annotations

import threading
from collections import OrderedDict

__all__ = ["CACHE_SUBJECTS", "cached_subject", "cached_system"]

#: Per-process cache of subjects and Purkinje systems. Keys: ("subject", spec) and
#: ("system", spec, rules, spacings).
_CACHE: OrderedDict = OrderedDict()
_CACHE_LOCK = threading.Lock()
#: How many subjects a process keeps (each with its Purkinje systems); the oldest goes first.
CACHE_SUBJECTS = 2


def _cached(key, build):
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    value = build()
    with _CACHE_LOCK:
        _CACHE[key] = value
        subjects = [k for k in _CACHE if k[0] == "subject"]
        for old in subjects[:-CACHE_SUBJECTS]:
            for k in [k for k in _CACHE if k[1] == old[1]]:
                del _CACHE[k]
    return value


def cached_subject(spec: str):
    """The :class:`~purkinfer.subjects.Subject` of ``spec``, loaded once per process."""
    from ...subjects import load_subject

    return _cached(("subject", spec), lambda: load_subject(spec))


def cached_system(spec: str, heart, config):
    """The PurkinjeSystem of ``spec``'s heart under ``config``, built once per process (shared by
    configurations with the same rules and candidate spacings, e.g. pk200 and pk400)."""
    from ..heart_problem import conduction_system

    key = ("system", spec, repr(config.rules), float(config.lv_spacing_mm), float(config.rv_spacing_mm))
    return _cached(key, lambda: conduction_system(heart, config))
