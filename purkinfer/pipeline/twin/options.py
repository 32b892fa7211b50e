"""The twin's options (:class:`TwinOptions`), its conduction-system configurations and the fixed
rules of its monodomain runs and searches."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ...errors import ConfigError, where

#: The conduction systems a twin simulates (see :mod:`purkinfer.pipeline.twin`).
CONFIGURATIONS = ("roots", "minimal", "full")
#: The cube edge (mm) at which the paper's N_PMJ = 60 tissue cells per junction are counted.
PMJ_REFERENCE_DX_MM = 0.5
#: Grids of at least this many cells compile their cell-model step: a compile costs a fixed time
#: and saves a part of every step, which a small grid never recovers.
COMPILE_MIN_CELLS = 100_000
#: R_PMJ is at most this fraction of the block threshold found on the calibration slab.
PMJ_BLOCK_MARGIN = 0.8
#: ms: how close the calibrated PMJ delay must come to ``pmj_delay_ms``.
PMJ_DELAY_TOL_MS = 0.5
#: A run ends once no tissue cell has activated for this long (ms): a whole heart may hold cubes
#: no front reaches (thin walls at a coarse dx), which must not keep it running to the window's end.
QUIET_MS = 8.0
#: Below this activated fraction of the tissue a run's QRS counts as too long (inf).
MIN_ACTIVATED = 0.98
#: ms: the ventricle balance stops once the RV's endocardium lags the Eikonal within this of the LV's ...
BALANCE_TOL_MS = 1.0
#: ... or after this many updates of the RV factor's ratio, which stays within these bounds ...
BALANCE_STEPS = 3
RV_RATIO_BOUNDS = (0.25, 4.0)
#: ... or at the first update that does not cut the lag difference by this fraction (it is not kept).
BALANCE_MIN_GAIN = 0.3


@dataclass(frozen=True)
class TwinOptions:
    """How the monodomain twin is built (lengths mm, times ms).

    ``cell_model``: the tissue's ionic model (:func:`purkinfer.monodomain.get_cell_model` names).
    A family with cell types (bueno_orovio, tentusscher2006, tor_ord) named without one runs as
    its endocardial cell throughout, or, with ``transmural``, as endo / mid / epi cells from
    ``tm`` (:func:`~purkinfer.monodomain.transmural_model`); a named cell type (``"tt06:epi"``)
    runs as named. The default Bueno-Orovio is a human ventricular model of four state variables,
    cheap enough to run a whole heart on a laptop; ``tor_ord`` is the paper's, at many times the
    cost per cell.
    ``transmural``: endo / mid / epi cells. Off by default: the activation being translated was
    inferred with one upstroke shape everywhere, and the cell types' different early plateaus
    (the epicardial spike-and-dome notch) add a signal inside the QRS that the clinical QRS was
    not fitted with.
    ``purkinje_model``: the Purkinje cells' ionic model (Trovato 2020, the paper's).
    ``dx``: the tissue cube edge. The paper uses 0.4–0.5 mm; the default 1 mm keeps a whole-heart
    run within minutes on a few cores, and the conductivities are calibrated at this ``dx``, so
    the inferred speeds hold at it.
    ``dt``: the time step; 0.05 ms is where Bueno-Orovio and Trovato run stably and are
    calibrated (ToR-ORd and TT06 need 0.01–0.02 ms, as in the paper).
    ``purkinje_dx``: the element length the Purkinje network is resampled at.
    ``n_pmj``: tissue cubes coupled per PMJ, counted in cubes of :data:`PMJ_REFERENCE_DX_MM` (the
    paper's 60) and scaled to keep their volume at ``dx``.
    ``pmj_delay_ms``: the anterograde PMJ delay R_PMJ is calibrated to; 3 ms is the short end of
    the physiological 3–25 ms, because the Eikonal fires its roots without a junction delay.
    ``pmj_transitional``: each junction's linked cubes are normal myocardium, taken out of the
    fast layer (:func:`~purkinfer.monodomain.transitional_patches`): the transitional cells between
    the Purkinje fibre and the layer, so a terminal drives the myocardium's electrotonic sink rather
    than the layer's. Applies to two-way coupling (``dx`` ≤ :data:`PMJ_REFERENCE_DX_MM`), on the
    calibration slab and in the heart alike. Off by default: a patch of the paper's 60 cubes gives
    3 ms only beyond :data:`PMJ_BLOCK_MARGIN` × its block threshold; the delay at the margin grows
    with the patch, and with ``n_pmj=120`` 3 ms lies inside it even under a fast layer twice as
    thick (the PMJ validation page).
    ``qrs_tolerance_ms`` / ``max_runs``: the endocardial-factor search stops once the monodomain
    QRS duration is within ``qrs_tolerance_ms`` of the clinical one, or after ``max_runs``
    whole-heart runs per configuration; ``endo_factor_bounds`` is the range of factors it tries.
    ``stimulus_radius_mm``: radius of the spheres that stimulate the tissue at the roots (and at
    the PMJs of a one-way coupled network).
    ``endo_layer_cubes``: thickness of the fast endocardial layer in cubes. Default 2: on a curved
    surface at mm resolution a one-cube layer is joined through cube edges rather than faces and
    does not conduct as a layer; the paper's one element is for 0.4 mm.
    ``transmural_calibration``: scale the transmural conductivity so that the myocardium beneath
    the fast layer activates at the Eikonal's head-wave slope
    (:func:`~purkinfer.monodomain.layer_calibration.calibrate_transmural`). On by default: the
    layer's electrotonic current depolarises the myocardium beneath it ahead of the Eikonal's
    head wave, so without it the monodomain's endocardium activates late and its epicardium
    early against the Eikonal it translates.
    ``balance_ventricles``: the RV's fast layer gets its own factor, ``rv_ratio`` × the LV's, set
    so that the RV's endocardium lags the Eikonal's as much as the LV's does
    (:func:`~purkinfer.pipeline.twin.search.balanced_factor_search`). On by default: the QRS
    duration fixes one factor, not how the two ventricles' layers keep the Eikonal's relative
    timing.
    ``frame_ms``: interval of the Vm frames the pseudo-ECG is computed from (at least ``dt``).
    ``threads``: torch intra-op threads for the calibration and monodomain runs. Default 1: these
    runs are memory-bound, and on a shared machine more threads thrash; None leaves the process
    setting.
    ``checkpoint_every_s``: wall time (s) between the checkpoints a monodomain run of a twin with
    an output folder writes (``<configuration>/search/k<factor>.ckpt``), which ``--resume``
    continues bit-identically after a kill; a SIGTERM writes one at once. It changes no result,
    so it is not recorded in ``summary.json``.
    """

    cell_model: str = "bueno_orovio"
    transmural: bool = False
    purkinje_model: str = "trovato2020"
    dx: float = 1.0
    dt: float = 0.05
    purkinje_dx: float = 0.1
    n_pmj: int = 60
    pmj_delay_ms: float = 3.0
    pmj_transitional: bool = False
    qrs_tolerance_ms: float = 2.0
    max_runs: int = 8
    endo_factor_bounds: tuple[float, float] = (1.0, 60.0)
    stimulus_radius_mm: float = 2.0
    endo_layer_cubes: int = 2
    transmural_calibration: bool = True
    balance_ventricles: bool = True
    frame_ms: float = 1.0
    threads: int | None = 1
    checkpoint_every_s: float = 60.0

    def __post_init__(self):
        src = "twin options"
        for name in ("dx", "dt", "purkinje_dx", "pmj_delay_ms", "qrs_tolerance_ms", "stimulus_radius_mm", "frame_ms"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{where(src, name)}: expected a positive number, got {v!r}")
        v = self.checkpoint_every_s
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{where(src, 'checkpoint_every_s')}: expected a finite number of seconds > 0, got {v!r}")
        for name in ("n_pmj", "max_runs", "endo_layer_cubes"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{where(src, name)}: expected an integer >= 1, got {v!r}")
        lo, hi = self.endo_factor_bounds
        if not (0 < lo < hi):
            raise ConfigError(f"{where(src, 'endo_factor_bounds')}: expected 0 < low < high, got {self.endo_factor_bounds}")
        if self.frame_ms < self.dt:
            raise ConfigError(f"{where(src, 'frame_ms')}: expected >= dt ({self.dt} ms), got {self.frame_ms}")
        from ...monodomain import get_cell_model

        get_cell_model(self.cell_model)
        get_cell_model(self.purkinje_model)


def calibration_cell_model(options: TwinOptions) -> str:
    """The model the conductivities are calibrated with: a family named without a cell type is its
    endocardial cell (the homogeneous wall's, and a transmural wall's largest share and fast layer),
    else the model as named."""
    from ...monodomain.cells import cell_family

    name, _, celltype = options.cell_model.lower().partition(":")
    family = cell_family(name)
    if family is None:
        return options.cell_model
    return f"{family}:{celltype or 'endo'}"


def tissue_model_spec(options: TwinOptions) -> str:
    """The tissue model as :func:`~purkinfer.monodomain.get_cell_model` (or, transmural, the
    family alone) names it: a transmural family named without a cell type as given, else
    :func:`calibration_cell_model` — the model the tissue runs."""
    o = options
    return o.cell_model if o.transmural and ":" not in o.cell_model else calibration_cell_model(o)
