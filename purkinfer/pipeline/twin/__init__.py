"""The digital twin (paper §2.8, Fig. 1): an inferred activation becomes a calibrated monodomain
model whose QRS is checked again against the clinical one.

Translation, for one particle (root nodes, their times and the five Eikonal speeds):

1. **Conductivities** (paper appendix 8.3; :mod:`.calibration`): the tissue conductivities that
   give the particle's fibre / sheet / normal speeds on the calibration slab, the fast-endocardial
   factor that gives its dense endocardial speed, and the Purkinje cable conductivity that gives
   the configuration's Purkinje speed, all for the chosen cell models, ``dx`` and ``dt``
   (:func:`purkinfer.monodomain.calibration.calibrate`). Cached by those inputs in a user cache
   folder (:func:`cache_folder`), so a repeated twin does not recalibrate.
2. **Conduction system**, one of :data:`CONFIGURATIONS`: ``roots`` — 2 mm spheres at the inferred
   roots at their times (paper §2.6); ``minimal`` — the minimal Purkinje network through the
   inferred roots (His, bundles, routing rules), stimulated at the His; ``full`` — the network
   grown from it towards the particle's Eikonal LAT (:func:`purkinfer.conduction.grow_full_network`).
   Networks are coupled to the tissue through PMJs (R_PMJ, N_PMJ; :mod:`.assembly`).
3. **Fast-endocardial scaling** (paper §2.8; :mod:`.search`): the factor of the endocardial
   layer's conductivity is searched (bracketing, then regula falsi on log k) until the monodomain
   QRS duration matches the clinical one within ``qrs_tolerance_ms``; every run is one whole-heart
   monodomain simulation. Beside it the RV layer's factor relative to the LV's is set so that both
   ventricles' endocardium lag the Eikonal's alike (``balance_ventricles``).
4. **Comparison** (:mod:`.metrics`): the monodomain pseudo-ECG (same lead field as the Eikonal,
   cropped at the first tissue activation, normalised with the target's lead polarity exactly as
   in the inference) — PCC per lead and lead-averaged against the clinical QRS and against the
   Eikonal QRS of the same particle; QRS durations; endocardial LAT agreement with the Eikonal
   (mean |ΔLAT|, Pearson).

QRS duration is measured as in the Eikonal (:func:`purkinfer.forward.qrs.qrs_duration`): last
minus first activation of the tissue (ms); the clinical one is the length of the prepared target.

Modules: :mod:`.options` (:class:`TwinOptions` and the fixed rules), :mod:`.calibration`,
:mod:`.grid`, :mod:`.assembly` (solvers), :mod:`.search`, :mod:`.metrics`, :mod:`.result`
(:class:`ConfigurationResult`), :mod:`.runs` (files), :mod:`.figures`, :mod:`.core`
(:class:`Twin`), :mod:`.factory` (:func:`build`) and :mod:`.job` (:func:`run_twin`, the
``purkinfer twin`` command). The voxel regions (fast layer, RV layer, largest component,
transmural axis) live in :mod:`purkinfer.monodomain.regions`.
"""

from ...monodomain.regions import eikonal_fast_layer, largest_component, rv_layer_cells, transmural_axis
from .calibration import cache_folder
from .core import Twin
from .factory import build
from .job import run_twin
from .options import CONFIGURATIONS, TwinOptions, calibration_cell_model
from .result import ConfigurationResult
from .search import balanced_factor_search, endo_factor_search

__all__ = [
    "CONFIGURATIONS",
    "ConfigurationResult",
    "Twin",
    "TwinOptions",
    "balanced_factor_search",
    "build",
    "cache_folder",
    "calibration_cell_model",
    "eikonal_fast_layer",
    "endo_factor_search",
    "largest_component",
    "run_twin",
    "rv_layer_cells",
    "transmural_axis",
]
