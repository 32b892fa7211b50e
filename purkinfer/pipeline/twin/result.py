"""One conduction-system configuration's result (:class:`ConfigurationResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ...signals import ECG


def _number(x) -> float:
    """A metric as a float; a missing or null one (a NaN written to JSON) is NaN."""
    return math.nan if x is None else float(x)


@dataclass
class ConfigurationResult:
    """One conduction-system configuration of a twin.

    Attributes:
        name: ``roots``, ``minimal`` or ``full``.
        metrics: JSON-ready, as ``C/result.json`` holds it: ``pcc_clinical``,
            ``pcc_clinical_per_lead``, ``qrs_duration_ms``, ``qrs_duration_clinical_ms``,
            ``pcc_eikonal``, ``lat_mae_ms``, ``lat_pearson``, ``endo_scaling_factor``,
            ``rv_layer_ratio``, ``monodomain_runs``, ``search``, ``wall_time_s``,
            ``conductivities`` and, for networks, ``pmj_coupling``, ``pmjs``, ``purkinje_elements``.
        ecg: the monodomain QRS, normalised as in the inference (1, L, T) at 1 kHz.
        lat: (N,) ms monodomain tissue LAT on the heart's nodes (nearest voxel), onset at 0.
        purkinje_lat: (n_elements,) ms on the Purkinje domain (None for ``roots``).
        domain: the :class:`~purkinfer.monodomain.PurkinjeDomain` (None for ``roots``).
        network: the :class:`~purkinfer.conduction.PurkinjeNetwork` (None for ``roots``).
        runs: the endocardial-factor search, one dict per monodomain run.

    The headline metrics are also typed attributes, read from ``metrics`` (NaN where a metric is
    undefined): ``pcc`` (lead-averaged PCC against the clinical QRS), ``pcc_per_lead`` (lead ->
    PCC), ``pcc_eikonal`` (against the Eikonal QRS of the same particle), ``qrs_duration_ms``,
    ``qrs_duration_clinical_ms``, ``qrs_matched`` (within the search's tolerance), ``lat_mae_ms``
    and ``lat_pearson`` (endocardial LAT against the Eikonal's), ``endo_factor`` (the LV layer's
    conductivity factor), ``rv_layer_ratio`` (the RV layer's factor / the LV's),
    ``monodomain_runs``, ``wall_time_s`` and ``conductivities`` (S/m: ``fibre``, ``sheet``,
    ``normal``, ``endo_factor``, ``rv_endo_factor``, ``purkinje``; None where not used).
    """

    name: str
    metrics: dict
    ecg: ECG
    lat: np.ndarray
    purkinje_lat: np.ndarray | None = None
    domain: object | None = None
    network: object | None = None
    runs: list = field(default_factory=list)
    pcc: float = field(init=False)
    pcc_per_lead: dict[str, float] = field(init=False)
    pcc_eikonal: float = field(init=False)
    qrs_duration_ms: float = field(init=False)
    qrs_duration_clinical_ms: float = field(init=False)
    qrs_matched: bool = field(init=False)
    lat_mae_ms: float = field(init=False)
    lat_pearson: float = field(init=False)
    endo_factor: float = field(init=False)
    rv_layer_ratio: float = field(init=False)
    monodomain_runs: int = field(init=False)
    wall_time_s: float = field(init=False)
    conductivities: dict[str, float | None] = field(init=False)

    def __post_init__(self):
        m = self.metrics
        self.pcc = _number(m.get("pcc_clinical"))
        self.pcc_per_lead = {k: _number(v) for k, v in m.get("pcc_clinical_per_lead", {}).items()}
        self.pcc_eikonal = _number(m.get("pcc_eikonal"))
        self.qrs_duration_ms = _number(m.get("qrs_duration_ms"))
        self.qrs_duration_clinical_ms = _number(m.get("qrs_duration_clinical_ms"))
        self.qrs_matched = bool(m.get("qrs_matched", False))
        self.lat_mae_ms = _number(m.get("lat_mae_ms"))
        self.lat_pearson = _number(m.get("lat_pearson"))
        self.endo_factor = _number(m.get("endo_scaling_factor"))
        self.rv_layer_ratio = _number(m.get("rv_layer_ratio", 1.0))
        self.monodomain_runs = int(m.get("monodomain_runs", len(self.runs)))
        self.wall_time_s = _number(m.get("wall_time_s"))
        self.conductivities = {k: None if v is None else float(v) for k, v in m.get("conductivities", {}).items()}


__all__ = ["ConfigurationResult"]
