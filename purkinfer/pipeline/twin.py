"""The digital twin (paper §2.8, Fig. 1): an inferred activation becomes a calibrated monodomain
model whose QRS is checked again against the clinical one.

Translation, for one particle (root nodes, their times and the five Eikonal speeds):

1. **Conductivities** (paper appendix 8.3): the tissue conductivities that give the particle's
   fibre / sheet / normal speeds on the calibration slab, the fast-endocardial factor that gives its
   dense endocardial speed, and the Purkinje cable conductivity that gives the configuration's
   Purkinje speed, all for the chosen cell models, ``dx`` and ``dt``
   (:func:`purkinfer.monodomain.calibration.calibrate`). Cached by those inputs in a user cache
   folder (``$PURKINFER_CACHE``, else ``$XDG_CACHE_HOME/purkinfer`` or ``~/.cache/purkinfer``) or a
   given folder, so a repeated twin does not recalibrate.
2. **Conduction system**, one of :data:`CONFIGURATIONS`: ``roots`` — 2 mm spheres at the inferred
   roots at their times (paper §2.6); ``minimal`` — the minimal Purkinje network through the
   inferred roots (His, bundles, routing rules), stimulated at the His; ``full`` — the network
   grown from it towards the particle's Eikonal LAT (:func:`purkinfer.conduction.grow_full_network`).
   Networks are coupled to the tissue through PMJs (R_PMJ, N_PMJ; :class:`CoupledSolver`).
3. **Fast-endocardial scaling** (paper §2.8): the factor of the endocardial layer's conductivity is
   searched (bracketing, then regula falsi on log k) until the monodomain QRS duration matches the
   clinical one within ``qrs_tolerance_ms``; every run is one whole-heart monodomain simulation.
   Beside it the RV layer's factor relative to the LV's is set so that both ventricles' endocardium
   lag the Eikonal's alike (``balance_ventricles``).
4. **Comparison**: the monodomain pseudo-ECG (same lead field as the Eikonal, cropped at the first
   tissue activation, normalised with the target's lead polarity exactly as in the inference) —
   PCC per lead and lead-averaged against the clinical QRS and against the Eikonal QRS of the same
   particle; QRS durations; endocardial LAT agreement with the Eikonal (mean |ΔLAT|, Pearson).

QRS duration is measured as in the Eikonal (:func:`purkinfer.forward.qrs.qrs_duration`): last
minus first activation of the tissue (ms); the clinical one is the length of the prepared target.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError, SimulationError, where
from ..forward.activation import Activation
from ..signals import ECG

CONFIGURATIONS = ("roots", "minimal", "full")
#: The cube edge (mm) at which the paper's N_PMJ = 60 tissue cells per junction are counted.
PMJ_REFERENCE_DX_MM = 0.5
#: Grids of at least this many cells compile their cell-model step (a compile costs ~40 s and saves
#: ~0.2 s per step on a whole heart at 0.5 mm; a small grid never recovers it).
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
    """How the monodomain twin is built (lengths mm, times ms, R kΩ).

    ``cell_model``: tissue model (:func:`purkinfer.monodomain.get_cell_model` names). A family
    with cell types (bueno_orovio, tentusscher2006, tor_ord) named without one runs as its
    endocardial cell throughout, or, with ``transmural``, as endo / mid / epi cells from ``tm``
    (:func:`~purkinfer.monodomain.transmural_model`). The default Bueno-Orovio is a human
    ventricular model that runs a whole heart on a laptop; ``tor_ord`` is the paper's (about 10×
    the cost per cell). ``transmural`` is off by default: the activation being translated was
    inferred with one upstroke shape everywhere, and the cell types' different early plateaus (the
    epicardial spike-and-dome notch) add a signal inside the QRS that the clinical QRS was not
    fitted with. On DTI004 at 1 mm, Bueno-Orovio endo / mid / epi cost the roots twin 0.27 of its
    PCC against the clinical QRS (0.50 against 0.77 with endocardial cells, the same
    activation); ToR-ORd's and TT06's notches are smaller (with the Eikonal's own LAT and
    single-cell action potentials as templates: −0.02 for ToR-ORd and TT06, −0.21 for
    Bueno-Orovio).
    ``dx``: tissue cube edge (the paper: 0.4–0.5 mm; 1 mm default keeps a whole heart on 2 cores
    within minutes per run — the conductivities are calibrated at this dx, so the speeds hold).
    ``endo_layer_cubes``: thickness of the fast endocardial layer in cubes (default 2: on a curved
    surface at mm resolution a one-cube layer is joined through cube edges rather than faces and
    does not conduct as a layer — on DTI004 at 1 mm the roots twin's PCC went 0.50 → 0.62 and its
    endocardial LAT Pearson 0.935 → 0.957 with two; the paper's one element is for 0.4 mm).
    ``dt``: 0.05 ms, at which Bueno-Orovio and Trovato run stably and are calibrated (use 0.01–0.02
    for ToR-ORd or TT06, as the paper).
    ``n_pmj`` / ``pmj_delay_ms``: the paper's 60 cubes (of 0.5 mm) per PMJ, scaled to keep their
    volume at ``dx``, and the anterograde PMJ delay R_PMJ is calibrated to (3 ms, the short end of
    the physiological 3–25 ms: the Eikonal fires its roots without a junction delay).
    ``qrs_tolerance_ms`` / ``max_runs``: the endocardial-factor search.
    ``transmural_calibration``: scale the transmural conductivity so that the myocardium beneath
    the fast layer activates at the Eikonal's head-wave slope
    (:func:`~purkinfer.monodomain.layer_calibration.calibrate_transmural`; without it the
    monodomain's endocardium is late and its epicardium early against the Eikonal it translates —
    on DTI004 at 1 mm the roots twin's PCC went 0.62 → 0.78, its endocardial |ΔLAT| 4.4 → 2.2 ms).
    ``balance_ventricles``: the RV's fast layer gets its own factor, ``rv_ratio`` × the LV's, set
    so that the RV's endocardium lags the Eikonal's as much as the LV's does (:meth:`Twin._search`).
    With one factor, DTI004's RV layer lagged the Eikonal by 8.3 ms on average and the LV's by
    3.9 ms (1 mm, roots); at RV × 1.33 (one update, 3 runs instead of 2) the lags were 3.6 and 2.7 ms
    and the PCC went 0.770 → 0.800 against the clinical QRS, 0.776 → 0.856 against the Eikonal's.
    ``threads``: torch intra-op threads for the calibration and monodomain runs (default 1: these
    runs are memory-bound, and on a shared machine more threads thrash — 12x slower measured on 2
    busy cores; None leaves the process setting).
    """

    cell_model: str = "bueno_orovio"
    transmural: bool = False
    purkinje_model: str = "trovato2020"
    dx: float = 1.0
    dt: float = 0.05
    purkinje_dx: float = 0.1
    n_pmj: int = 60
    pmj_delay_ms: float = 3.0
    qrs_tolerance_ms: float = 2.0
    max_runs: int = 8
    endo_factor_bounds: tuple[float, float] = (1.0, 60.0)
    stimulus_radius_mm: float = 2.0
    endo_layer_cubes: int = 2
    transmural_calibration: bool = True
    balance_ventricles: bool = True
    frame_ms: float = 1.0
    threads: int | None = 1

    def __post_init__(self):
        src = "twin options"
        for name in ("dx", "dt", "purkinje_dx", "pmj_delay_ms", "qrs_tolerance_ms", "stimulus_radius_mm", "frame_ms"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{where(src, name)}: expected a positive number, got {v!r}")
        for name in ("n_pmj", "max_runs", "endo_layer_cubes"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(f"{where(src, name)}: expected an integer >= 1, got {v!r}")
        lo, hi = self.endo_factor_bounds
        if not (0 < lo < hi):
            raise ConfigError(f"{where(src, 'endo_factor_bounds')}: expected 0 < low < high, got {self.endo_factor_bounds}")
        if self.frame_ms < self.dt:
            raise ConfigError(f"{where(src, 'frame_ms')}: expected >= dt ({self.dt} ms), got {self.frame_ms}")
        from ..monodomain import get_cell_model

        get_cell_model(self.cell_model)
        get_cell_model(self.purkinje_model)


def cache_folder(path=None) -> Path:
    """Where calibrations are cached: ``path``, ``$PURKINFER_CACHE``, ``$XDG_CACHE_HOME/purkinfer``
    or ``~/.cache/purkinfer`` (each + ``/calibrations``)."""
    if path is not None:
        return Path(path)
    root = os.environ.get("PURKINFER_CACHE")
    if root:
        return Path(root) / "calibrations"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "purkinfer" / "calibrations"


@dataclass
class ConfigurationResult:
    """One conduction-system configuration of a twin.

    Attributes:
        name: ``roots``, ``minimal`` or ``full``.
        metrics: JSON-ready: ``pcc_clinical``, ``pcc_clinical_per_lead``, ``qrs_duration_ms``,
            ``qrs_duration_clinical_ms``, ``pcc_eikonal``, ``lat_mae_ms``, ``lat_pearson``,
            ``endo_scaling_factor``, ``monodomain_runs``, ``search``, ``wall_time_s``,
            ``conductivities`` and, for networks, ``pmj_coupling``, ``pmjs``, ``purkinje_elements``.
        ecg: the monodomain QRS, normalised as in the inference (1, L, T) at 1 kHz.
        lat: (N,) ms monodomain tissue LAT on the heart's nodes (nearest voxel), onset at 0.
        purkinje_lat: (n_elements,) ms on the Purkinje domain (None for ``roots``).
        domain: the :class:`~purkinfer.monodomain.PurkinjeDomain` (None for ``roots``).
        network: the :class:`~purkinfer.conduction.PurkinjeNetwork` (None for ``roots``).
        runs: the endocardial-factor search, one dict per monodomain run.
    """

    name: str
    metrics: dict
    ecg: ECG
    lat: np.ndarray
    purkinje_lat: np.ndarray | None = None
    domain: object | None = None
    network: object | None = None
    runs: list = field(default_factory=list)


class Twin:
    """A subject's activation ready to be translated; :meth:`run` simulates one configuration.

    Build it with :func:`build`. Attributes: ``heart``, ``activation`` (onset-free root times as
    inferred), ``target`` (prepared clinical QRS), ``conduction``, ``options``, ``out`` (None:
    nothing written), ``eikonal`` (dict: ``lat`` (N,), ``ecg`` normalised, ``qrs_duration_ms``).
    """

    def __init__(self, heart, activation: Activation, target: ECG, conduction, options: TwinOptions | None = None,
                 *, out=None, cache=None, system=None, name: str = "", progress: bool = False, resume: bool = False):
        from ..forward import Simulator
        from ..forward.activation import batch
        from .heart_problem import conduction_system
        from .targets import prepare_target

        self.heart, self.conduction = heart, conduction
        self.options = options or TwinOptions()
        self.activation = activation.check_nodes(heart.n_nodes, name or heart.name)
        if np.any(self.activation.electrode_vector() != 0):
            raise ConfigError(f"{where(name or heart.name, 'electrodes')}: this particle moves the electrodes "
                              "(inferred electrode positions); the twin's ECGs use the heart's own electrodes, "
                              "so move them in the subject's electrode file and pass the particle without them")
        self.name = name or heart.name
        self.out = None if out is None else Path(out)
        self.cache = cache_folder(cache)
        self.progress, self.resume = progress, resume
        self.target, self.target_report = prepare_target(target, 1000.0)
        self.system = system if system is not None else conduction_system(heart, conduction)
        window = max(150.0, self.target.duration_ms + 30.0)
        self.simulator = Simulator(heart, self.target.leads, self.target, duration_ms=window)
        sim = self.simulator.simulate(*batch([self.activation]))
        eik_len = int(min(round(float(sim.qrs_duration_ms[0])) + 1, sim.ecg.samples))
        self.eikonal = {"lat": sim.lat[0].double().numpy(), "ecg": sim.ecg, "length": eik_len,
                        "qrs_duration_ms": float(sim.qrs_duration_ms[0])}
        self._grid = self._calibration = self._rv_layer = None
        self._pmj = {}  # endocardial factor -> PMJ calibration
        self._purkinje_times: dict[str, np.ndarray] = {}
        self.results: dict[str, ConfigurationResult] = {}

    # ------------------------------------------------------------------ inputs
    @property
    def clinical_qrs_ms(self) -> float:
        return float(self.target_report["qrs_duration_target_ms"])

    @property
    def purkinje_speed(self) -> float | None:
        """mm/ms (= m/s): the particle's own if it carries one, else the configuration's."""
        v = self.activation.speeds.get("purkinje")
        if v is not None and math.isfinite(v):
            return float(v)
        return None if self.conduction.simultaneous else float(self.conduction.purkinje_speed)

    @property
    def grid(self):
        """The heart voxelised at ``dx`` (largest face-connected component) with the Eikonal's fast
        endocardial layer (:func:`eikonal_fast_layer`), ``endo_layer_cubes`` thick."""
        if self._grid is None:
            from ..monodomain import VoxelGrid

            o = self.options
            grid = largest_component(VoxelGrid.from_heart(self.heart, o.dx, endo_thickness=o.endo_layer_cubes * o.dx))
            sp = self.activation.speeds
            self._grid = eikonal_fast_layer(grid, self.heart, sp["endo_dense"], sp["endo_sparse"])
        return self._grid

    @property
    def rv_layer(self) -> np.ndarray:
        """(n_cells,) bool: the RV's cubes of the :attr:`grid`'s fast layer (:func:`rv_layer_cells`)."""
        if self._rv_layer is None:
            self._rv_layer = rv_layer_cells(self.grid, self.heart)
        return self._rv_layer

    def layer_grid(self, rv_ratio: float = 1.0):
        """:attr:`grid` with its RV layer's conductivity factor × ``rv_ratio``."""
        if rv_ratio == 1.0:
            return self.grid
        scale = np.ones(self.grid.n_cells) if self.grid.endo_scale is None else self.grid.endo_scale
        return replace(self.grid, endo_scale=np.where(self.rv_layer, rv_ratio, 1.0) * scale)

    def layer_lags(self, run: dict) -> dict:
        """ms: how far a run's endocardium lags the Eikonal's, per ventricle — the mean of
        monodomain minus Eikonal LAT (both from their first activation) over each ventricle's
        fast-layer nodes (``lv``, ``rv``; nan where none activated), and ``rv_lat``, the run's mean
        LAT there."""
        from ..forward.stencil import fast_layer
        from ..monodomain.outputs import heart_to_grid_map

        lat = run["tissue_lat"][heart_to_grid_map(self.grid, self.heart)] - run["onset_ms"]
        eik = self.eikonal["lat"] - self.eikonal["lat"].min()
        lv, rv, _ = fast_layer(self.heart)
        lv, rv = lv & np.isfinite(lat), rv & np.isfinite(lat)

        def mean(x, m):
            return float(np.mean(x[m])) if m.any() else math.nan

        return {"lv": mean(lat - eik, lv), "rv": mean(lat - eik, rv), "rv_lat": mean(lat, rv)}

    def calibration(self) -> dict:
        """The calibrated conductivities (S/m; ``endo_factor``; ``purkinje``), from the cache when
        it holds this calibration. Returns ``{"conductivity": {...}, "measured": {...},
        "cached": bool, "path": str, "iterations": int}``."""
        if self._calibration is not None:
            return self._calibration
        from ..monodomain.calibration import calibrate, load_calibration

        o, sp = self.options, self.activation.speeds
        speeds = {"fibre": sp["fibre"], "sheet": sp["sheet"], "normal": sp["normal"], "endocardial": sp["endo_dense"]}
        if self.purkinje_speed is not None:
            speeds["purkinje"] = self.purkinje_speed
        model = calibration_cell_model(o)
        key = {"cell_model": model, "purkinje_model": o.purkinje_model, "dx": o.dx, "dt": o.dt,
               "purkinje_dx": o.purkinje_dx, "speeds": {k: round(float(v), 5) for k, v in sorted(speeds.items())}}
        digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        path = self.cache / f"{model.replace(':', '-')}_dx{o.dx}_dt{o.dt}_{digest}.toml"
        cached = path.is_file()
        if not cached:
            t0 = time.perf_counter()
            with torch_threads(o.threads):
                res = calibrate(model, speeds, o.dx, o.dt, purkinje_dx=o.purkinje_dx, purkinje_model=o.purkinje_model)
            _write_atomic(path, res.to_toml())
            calibration_s = time.perf_counter() - t0
        data = load_calibration(path)
        self._calibration = {"conductivity": dict(data["conductivity_table"]), "measured": dict(data.get("measured", {})),
                             "target": dict(data.get("target", {})), "cached": cached, "path": str(path),
                             "iterations": int(data["calibration"].get("iterations", 0)),
                             "wall_time_s": 0.0 if cached else calibration_s}
        self._calibration["transmural"] = self._transmural(path)
        return self._calibration

    def _transmural(self, path: Path) -> dict:
        """The transmural conductivity factor beneath the fast layer (``TwinOptions.transmural_calibration``),
        cached beside the conductivities: ``{"axis", "scale", "slope", "target_slope", "layer_speed",
        "runs", "cached"}`` (slopes ms/mm, speed m/s); scale 1 when switched off."""
        from ..monodomain import Conductivity, get_cell_model
        from ..monodomain.layer_calibration import calibrate_transmural

        o, sp = self.options, self.activation.speeds
        axis = transmural_axis(self.heart)
        if not o.transmural_calibration:
            return {"axis": axis, "scale": 1.0, "calibrated": False}
        layer = o.endo_layer_cubes
        side = path.with_suffix(f".transmural_{axis}_{layer}cubes.json")
        if side.is_file():
            return {**json.loads(side.read_text()), "cached": True}
        c = self._calibration["conductivity"]
        sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], c.get("endo_factor", 1.0), endo_isotropic=True)
        t0 = time.perf_counter()
        with torch_threads(o.threads):
            scale, measured, rows = calibrate_transmural(get_cell_model(calibration_cell_model(o)), sigma, sp["fibre"],
                                                         sp[axis], o.dx, o.dt, layer * o.dx, axis=axis)
        out = {"axis": axis, "scale": scale, **measured, "runs": len(rows), "calibrated": True,
               "wall_time_s": time.perf_counter() - t0}
        _write_atomic(side, json.dumps(out) + "\n")
        return {**out, "cached": False}

    def tissue_conductivity(self) -> dict:
        """S/m: the calibrated fibre / sheet / normal conductivities with the transmural factor applied."""
        cal = self.calibration()
        c, tm = dict(cal["conductivity"]), cal["transmural"]
        c[tm["axis"]] = c[tm["axis"]] * tm["scale"]
        return c

    def pmj(self, factor: float | None = None) -> dict:
        """The PMJ coupling at this dx and endocardial factor (default: the calibrated one). N_PMJ
        keeps the tissue volume the paper couples (``n_pmj`` cubes of :data:`PMJ_REFERENCE_DX_MM`,
        i.e. ``n_pmj·(0.5/dx)³`` cubes, at least 1); R_PMJ is calibrated (cable into slab,
        :func:`~purkinfer.monodomain.calibration.calibrate_pmj_resistance`) so that the anterograde
        delay is ``pmj_delay_ms``. The slab has the twin's fast layer under the junction, at
        ``factor``: the layer's load moves the delay and the block threshold (on DTI004 at 0.5 mm
        an R that gives 3.6 ms into plain tissue blocks into the layer at the calibrated factor),
        so each factor of the search gets its own R. R stays at most :data:`PMJ_BLOCK_MARGIN` × the
        block threshold (on a heart the surroundings of a junction load it more or less than the
        slab's; near the threshold the delay is steep and the junction fragile), so
        ``target_met`` is False where block comes before the target delay. Cached beside the
        conductivities. Returns ``{"r_pmj", "n_pmj", "delay_ms", "endo_factor", "target_met", "cached"}``."""
        from ..monodomain import Conductivity
        from ..monodomain.calibration import calibrate_pmj_resistance

        o, cal = self.options, self.calibration()
        factor = float(cal["conductivity"]["endo_factor"] if factor is None else factor)
        if factor in self._pmj:
            return self._pmj[factor]
        n = self.n_pmj
        layer = o.endo_layer_cubes
        slab = (max(6.0, 4 * o.dx),) * 2 + (max(3.0, (layer + 3) * o.dx),)
        path = Path(cal["path"]).with_suffix(f".pmj{n}_{o.pmj_delay_ms:g}ms_{o.cell_model.replace(':', '-')}"
                                             f"_layer{layer}_k{factor:.6g}.json")
        if path.is_file():
            self._pmj[factor] = {**json.loads(path.read_text()), "cached": True}
            return self._pmj[factor]
        c = self.tissue_conductivity()
        sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], factor, endo_isotropic=True)
        with torch_threads(o.threads):
            r, res, _ = calibrate_pmj_resistance(o.pmj_delay_ms, n, r_low=1.0, r_high=5000.0, tol_ms=PMJ_DELAY_TOL_MS,
                                                 tissue_model=calibration_cell_model(o), purkinje_model=o.purkinje_model,
                                                 conductivity=sigma, purkinje_sigma=c["purkinje"], dx=o.dx,
                                                 purkinje_dx=o.purkinje_dx, slab=slab, endo_layer=layer,
                                                 coupling="semi-implicit", dt=o.dt, t_end=60.0, block_margin=PMJ_BLOCK_MARGIN)
        self._pmj[factor] = {"r_pmj": float(r), "n_pmj": int(n), "delay_ms": float(res.delay_ms), "endo_factor": factor,
                             "target_met": abs(res.delay_ms - o.pmj_delay_ms) <= PMJ_DELAY_TOL_MS}
        _write_atomic(path, json.dumps(self._pmj[factor]) + "\n")
        self._pmj[factor] = {**self._pmj[factor], "cached": False}
        return self._pmj[factor]

    def junction(self, factor: float, rv_ratio: float = 1.0) -> dict:
        """:meth:`pmj` for a run at LV factor ``factor`` and RV ratio ``rv_ratio``: one R for all
        junctions, calibrated into the faster of the two layers (the block threshold falls as the
        layer's factor grows, so no junction is driven closer to block than the margin)."""
        return self.pmj(factor * max(1.0, rv_ratio))

    def tissue_model(self):
        from ..monodomain import get_cell_model, transmural_model
        from ..monodomain.transmural import _FAMILY

        family = _FAMILY.get(self.options.cell_model.lower()) if self.options.transmural else None  # no cell type
        return transmural_model(family, self.grid) if family else get_cell_model(self.tissue_model_name)

    @property
    def tissue_model_name(self) -> str:
        """The tissue model as :func:`~purkinfer.monodomain.get_cell_model` (or, transmural, the
        family alone) names it: what :meth:`tissue_model` runs."""
        o = self.options
        return o.cell_model if o.transmural and ":" not in o.cell_model else calibration_cell_model(o)

    # ------------------------------------------------------------------ conduction systems
    def network(self, configuration: str):
        """The minimal or full :class:`~purkinfer.conduction.PurkinjeNetwork` of the particle."""
        from ..conduction import FullNetworkConfig, grow_full_network

        if self.purkinje_speed is None:
            raise ConfigError(f"{where(self.conduction.source or self.conduction.name, 'simultaneous')}: the "
                              f"{configuration} network needs a Purkinje speed; {self.conduction.name} fires its "
                              "roots simultaneously (use the roots configuration, or a pk200/pk400 inference)")
        config = replace(self.conduction, purkinje_speed=self.purkinje_speed)
        minimal = self.system.network_for_nodes(self.activation.root_nodes, config)
        if configuration == "minimal":
            return minimal
        return grow_full_network(self.system, minimal, self.eikonal["lat"], FullNetworkConfig()).network

    # ------------------------------------------------------------------ simulation
    def purkinje_domain(self, network):
        """The network resampled at ``purkinje_dx`` with the calibrated Purkinje conductivity."""
        from ..monodomain import PurkinjeDomain

        return PurkinjeDomain.from_network(network, dx=self.options.purkinje_dx,
                                           sigma=self.calibration()["conductivity"]["purkinje"])

    def root_stimuli(self):
        """Spheres of ``stimulus_radius_mm`` at the roots, at their times from the first root's."""
        from ..monodomain import spheres

        times = np.asarray(self.activation.root_times, float)
        return spheres(self.grid, self.heart.nodes[self.activation.root_nodes], times - times.min(),
                       radius=self.options.stimulus_radius_mm)

    @property
    def n_pmj(self) -> int:
        """Tissue cubes per PMJ: the paper's ``n_pmj`` cubes of :data:`PMJ_REFERENCE_DX_MM`, by volume."""
        return max(1, round(self.options.n_pmj * (PMJ_REFERENCE_DX_MM / self.options.dx) ** 3))

    def _solver(self, configuration: str, factor: float, network, rv_ratio: float = 1.0):
        from ..monodomain import Conductivity, CoupledSolver, MonodomainSolver, get_cell_model, his_stimulus, spheres

        o, cal = self.options, self.tissue_conductivity()
        sigma = Conductivity(cal["fibre"], cal["sheet"], cal["normal"], factor, endo_isotropic=True)
        grid = self.layer_grid(rv_ratio)
        compile = grid.n_cells >= COMPILE_MIN_CELLS
        if configuration == "roots":
            return MonodomainSolver(grid, self.tissue_model(), sigma, self.root_stimuli(), dt=o.dt,
                                    threads=o.threads, compile=compile), None
        domain = self.purkinje_domain(network)
        if self.pmj_coupling == "one-way":
            times = self.purkinje_times(configuration, domain)
            term = domain.pmj_elements
            fired = np.isfinite(times[term])
            if not fired.any():
                raise SimulationError(f"{where('twin ' + configuration, 'purkinje')}: the His pulse reached no PMJ "
                                      "of the network")
            stims = spheres(self.grid, domain.points[term[fired]], times[term[fired]] + o.pmj_delay_ms,
                            radius=o.stimulus_radius_mm)
            return MonodomainSolver(grid, self.tissue_model(), sigma, stims, dt=o.dt, threads=o.threads,
                                    compile=compile), domain
        pmj = self.junction(factor, rv_ratio)
        solver = CoupledSolver(grid, self.tissue_model(), sigma, domain, get_cell_model(o.purkinje_model),
                               r_pmj=pmj["r_pmj"], n_pmj=pmj["n_pmj"], purkinje_stimuli=[his_stimulus(domain)],
                               dt=o.dt, coupling="semi-implicit", compile=compile)
        return solver, domain

    @property
    def pmj_coupling(self) -> str:
        """``"two-way"`` (PMJ currents both ways, :class:`CoupledSolver`) at ``dx`` ≤ 0.5 mm, where a
        terminal can drive the cubes it feeds; ``"one-way"`` on coarser grids, where a 0.1 mm fibre
        end cannot depolarise mm-sized cubes through any R_PMJ (source–sink mismatch; the
        calibration finds block even at 1 kΩ at 1.5 mm): the network is simulated alone (His pulse,
        Trovato cells) and each PMJ then stimulates its tissue at its Purkinje activation time plus
        ``pmj_delay_ms`` — anterograde only, no retrograde re-entry into the network."""
        return "two-way" if self.options.dx <= PMJ_REFERENCE_DX_MM + 1e-9 else "one-way"

    def purkinje_times(self, configuration: str, domain) -> np.ndarray:
        """(n_elements,) ms: the network alone in the monodomain, from the His pulse (cached)."""
        cache = self._purkinje_times
        if configuration not in cache:
            from ..monodomain import CoupledSolver, get_cell_model, his_stimulus

            o = self.options
            solver = CoupledSolver(None, None, None, domain, get_cell_model(o.purkinje_model),
                                   purkinje_stimuli=[his_stimulus(domain)], dt=o.dt)
            res = solver.run(60.0 + 2.0 * self.clinical_qrs_ms, stop_when_activated=True, threads=o.threads)
            cache[configuration] = res.purkinje_activation
        return cache[configuration]

    def _run_path(self, configuration: str, factor: float, rv_ratio: float, suffix: str) -> Path | None:
        """Where the search keeps one run of ``configuration`` (None without ``out``)."""
        if self.out is None:
            return None
        rv = "" if rv_ratio == 1.0 else f"_rv{rv_ratio:.9g}"
        return self.out / configuration / "search" / f"k{factor:.9g}{rv}{suffix}"

    def _simulate(self, configuration: str, factor: float, network, rv_ratio: float = 1.0) -> dict:
        """One monodomain run at endocardial factor ``factor``: tissue LAT, QRS duration, ECG frames.
        With ``out``, the run (tissue, or two-way coupled) checkpoints to
        ``<configuration>/search/k<factor>.ckpt`` and a
        finished run is kept as ``k<factor>.npz`` (Vm frames in float32) until its configuration is
        written, so ``resume`` repeats no finished run and continues an interrupted one."""
        done = self._run_path(configuration, factor, rv_ratio, ".npz")
        if self.resume and done is not None and done.is_file():
            return self._load_run(done, network)
        out = self._simulate_now(configuration, factor, network, rv_ratio)
        if done is not None:
            from .twin_outputs import write_run

            write_run(done, out)
        return out

    def _load_run(self, path: Path, network) -> dict:
        from .twin_outputs import read_run

        out = read_run(path)
        out["domain"] = None if network is None else self.purkinje_domain(network)
        return out

    def _simulate_now(self, configuration: str, factor: float, network, rv_ratio: float = 1.0) -> dict:
        o = self.options
        solver, domain = self._solver(configuration, factor, network, rv_ratio)
        t_end = 60.0 + 2.0 * self.clinical_qrs_ms
        ckpt = self._run_path(configuration, factor, rv_ratio, ".ckpt")
        if ckpt is not None and not self.resume:
            ckpt.unlink(missing_ok=True)  # a fresh twin does not continue another's run
        if domain is None or self.pmj_coupling == "one-way":
            res = solver.run(t_end, vm_every=o.frame_ms, stop_when_quiet=QUIET_MS, progress=self.progress,
                             checkpoint=ckpt)
            tissue, frames, wall = res.activation_times, res.vm, res.wall_s
            purk = None if domain is None else self.purkinje_times(configuration, domain)
        else:
            res = solver.run(t_end, vm_every=o.frame_ms, stop_when_quiet=QUIET_MS, progress=self.progress,
                             threads=o.threads, checkpoint=ckpt)
            tissue, purk, frames, wall = res.tissue_activation, res.purkinje_activation, res.vm_tissue, res.wall_s
        finite = np.isfinite(tissue)
        fraction = float(finite.mean())
        onset = float(tissue[finite].min()) if finite.any() else math.nan
        quiet = finite.any() and res.t_end < t_end - 1e-9  # stopped because no front was left
        qrs = float(tissue[finite].max() - onset) if quiet and fraction >= MIN_ACTIVATED else math.inf
        return {"factor": float(factor), "rv_ratio": float(rv_ratio), "qrs_duration_ms": qrs,
                "activated_fraction": fraction, "onset_ms": onset,
                "wall_time_s": float(wall), "steps": int(res.steps), "tissue_lat": tissue, "purkinje_lat": purk,
                "frames": frames, "frame_times": np.asarray(res.vm_times), "domain": domain,
                "pmj": res.pmj_delays() if hasattr(res, "pmj_delays") else None}

    def run(self, configuration: str) -> ConfigurationResult:
        """Translate and simulate one configuration; writes its files when the twin has ``out``
        (and, on a rerun, returns the finished one from there)."""
        if configuration not in CONFIGURATIONS:
            raise ConfigError(f"{where('twin', 'configuration')}: expected one of {CONFIGURATIONS}, got {configuration!r}")
        done = self._load(configuration)
        if done is not None:
            self.results[configuration] = done
            return done
        t0 = time.perf_counter()
        network = None if configuration == "roots" else self.network(configuration)
        runs, best = self._search(configuration, network)
        result = self._compare(configuration, best, runs, network, time.perf_counter() - t0)
        self.results[configuration] = result
        if self.out is not None:
            from .twin_outputs import write_configuration

            write_configuration(self, result, best)
            shutil.rmtree(self.out / configuration / "search", ignore_errors=True)
        return result

    def _search(self, configuration: str, network) -> tuple[list, dict]:
        """The endocardial factor k (:func:`endo_factor_search`: the QRS duration) and, with
        ``balance_ventricles``, the RV layer's ratio r (its factor is r·k): the factor search at
        r = 1, then updates of r, each followed by a factor search from the best k, while the RV's
        endocardium lags the Eikonal's more or less than the LV's does (:meth:`layer_lags`) by more
        than :data:`BALANCE_TOL_MS`. The first update assumes the RV's LAT scales as 1/√r (the
        layer's speed grows as √factor), the next ones are secant steps on log r. An update is
        kept only when its search matches the QRS and cuts the lag difference by at least
        :data:`BALANCE_MIN_GAIN`; otherwise the layer's factor has no grip on the RV's timing (on a
        coarse grid a thin layer hardly conducts as a layer) and the last kept result stands. At
        most :data:`BALANCE_STEPS` updates and ``max_runs`` runs in all. Returns (runs, best)."""
        o = self.options
        memo: dict[tuple[float, float], dict] = {}
        runs: list[dict] = []
        log = self._log(configuration)

        def search(k, r):
            def simulate(k):
                if (k, r) not in memo:
                    run = memo[(k, r)] = self._simulate(configuration, k, network, r)
                    run["run"] = len(runs) + 1
                    runs.append(run)
                    if log:
                        log(run)
                return memo[(k, r)]

            budget = o.max_runs - len(runs) + ((k, r) in memo)
            return endo_factor_search(simulate, self.clinical_qrs_ms, k, o.endo_factor_bounds, o.qrs_tolerance_ms,
                                      budget)[1]

        best = search(float(self.calibration()["conductivity"].get("endo_factor", 1.0)), 1.0)
        if not (o.balance_ventricles and self.rv_layer.any()):
            return runs, best
        lags = best["layer_lags"] = self.layer_lags(best)
        pts = [(0.0, lags["rv"] - lags["lv"])]  # (log r, RV lag - LV lag) of the kept results
        for _ in range(BALANCE_STEPS):
            g = pts[-1][1]
            if not math.isfinite(g) or abs(g) <= BALANCE_TOL_MS or len(runs) >= o.max_runs:
                break
            if len(pts) >= 2 and pts[-1][1] != pts[-2][1]:
                (a, ga), (b, gb) = pts[-2], pts[-1]
                r = math.exp(b - gb * (b - a) / (gb - ga))
            else:
                t = lags["rv_lat"]
                r = best["rv_ratio"] * (t / max(t - g, 0.5 * t)) ** 2
            r = float(min(max(r, RV_RATIO_BOUNDS[0]), RV_RATIO_BOUNDS[1]))
            trial = search(best["factor"], r)
            trial_lags = self.layer_lags(trial)
            g_trial = trial_lags["rv"] - trial_lags["lv"]
            matched = abs(trial["qrs_duration_ms"] - self.clinical_qrs_ms) <= o.qrs_tolerance_ms
            if not (matched and abs(g_trial) <= (1.0 - BALANCE_MIN_GAIN) * abs(g)):
                break
            best, lags = trial, trial_lags
            best["layer_lags"] = lags
            pts.append((math.log(r), g_trial))
        return runs, best

    def run_all(self, configurations=CONFIGURATIONS) -> dict:
        """Run several configurations and write ``summary.json`` and the figures; returns the summary.
        The networks need a Purkinje speed: under a simultaneous configuration ``minimal`` and
        ``full`` are reported as skipped when asked for among others, an error when asked alone."""
        skipped = {}
        for name in configurations:
            if name != "roots" and self.purkinje_speed is None and len(configurations) > 1:
                skipped[name] = f"{self.conduction.name} has no Purkinje speed (simultaneous roots)"
                continue
            self.run(name)
        summary = self.summary(skipped)
        if self.out is not None:
            from .twin_outputs import write_summary

            write_summary(self, summary)
        return summary

    def export(self, configuration: str, kind: str, folder) -> dict:
        """Write a finished configuration (its conductivities and endocardial factor, network, PMJs
        and stimuli) as ``kind`` = ``"monoalg3d"`` or ``"opencarp"`` input into ``folder``
        (:mod:`purkinfer.monodomain.export`; openCARP takes the tissue and root stimuli only). The
        conductivities are the twin's (transmural factor included); the fast layer is exported as
        MonoAlg3D's, all three tissue conductivities × the endocardial factor, since its input has
        no isotropic layer — the exported layer is anisotropic where the twin's is isotropic — and
        at one factor: the sparse region's and the RV's own factors are not carried, and the
        written header says so."""
        from ..monodomain import Conductivity, his_stimulus
        from ..monodomain.export import write_monoalg3d, write_opencarp

        if configuration not in self.results:
            raise ConfigError(f"{where('twin export', 'configuration')}: {configuration!r} has not been run")
        c = self.results[configuration].metrics["conductivities"]
        sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], c["endo_factor"])
        grid = self.layer_grid(self.results[configuration].metrics.get("rv_layer_ratio", 1.0))
        o = self.options
        t_end = 60.0 + 2.0 * self.clinical_qrs_ms
        common = {"tissue_model": self.tissue_model_name, "dt": o.dt, "t_end": t_end}
        if configuration == "roots":
            stims = self.root_stimuli()
            if kind == "opencarp":
                return write_opencarp(folder, grid, sigma, stimuli=stims, **common)
            return write_monoalg3d(folder, grid, sigma, stimuli=stims, purkinje_model=o.purkinje_model, **common)
        if kind == "opencarp":
            raise ConfigError(f"{where('twin export', '--export')}: openCARP input carries no Purkinje network; "
                              f"export the roots configuration, or {configuration} to monoalg3d")
        network = self.network(configuration)
        domain = self.purkinje_domain(network)
        # two-way coupling: the calibrated junction; a coarse (one-way) twin exports the paper's
        # 500 kΩ with N_PMJ scaled to dx — run such an export at dx <= 0.5 mm
        pmj = self.junction(c["endo_factor"], self.results[configuration].metrics.get("rv_layer_ratio", 1.0)) \
            if self.pmj_coupling == "two-way" else {"r_pmj": 500.0, "n_pmj": self.n_pmj}
        n_pmj = min(pmj["n_pmj"], self.grid.n_cells // max(1, int(network.is_pmj.sum())))
        return write_monoalg3d(folder, grid, sigma, network=network, purkinje_sigma=c["purkinje"],
                               r_pmj=pmj["r_pmj"], n_pmj=n_pmj,
                               his=his_stimulus(domain), purkinje_model=o.purkinje_model,
                               purkinje_dx=o.purkinje_dx, **common)

    def summary(self, skipped: dict | None = None) -> dict:
        cal = self.calibration()
        return {
            "subject": self.name,
            "conduction": self.conduction.name,
            "activation": self.activation.to_dict(),
            "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.options).items()},
            "grid": {"cells": int(self.grid.n_cells), "endocardial_cells": int(self.grid.endocardium.sum()),
                     "dx_mm": self.grid.dx, "myocardial_volume_ml": self.grid.n_cells * self.grid.cell_volume / 1000.0,
                     "mesh_volume_ml": _mesh_volume(self.heart)},
            "calibration": {k: cal[k] for k in ("conductivity", "measured", "target", "cached", "path", "iterations",
                                                "wall_time_s", "transmural")},
            "pmj": list(self._pmj.values()),
            "eikonal_qrs_duration_ms": self.eikonal["qrs_duration_ms"],
            "qrs_duration_clinical_ms": self.clinical_qrs_ms,
            "target": self.target_report,
            "configurations": {name: r.metrics for name, r in self.results.items()},
            "skipped": skipped or {},
        }

    # ------------------------------------------------------------------ comparison
    def _compare(self, configuration, best: dict, runs: list, network, wall: float) -> ConfigurationResult:
        from ..discrepancy.correlation import pcc_per_lead
        from ..monodomain.outputs import heart_to_grid_map, pseudo_ecg

        if not math.isfinite(best["qrs_duration_ms"]):
            raise SimulationError(f"{where('twin ' + configuration, 'activation')}: only "
                                  f"{100 * best['activated_fraction']:.1f} % of the tissue activated in every run "
                                  "of the endocardial-factor search; check the conduction system and conductivities")
        qrs = best["qrs_duration_ms"]
        times, frames = best["frame_times"], best["frames"]
        i0 = int(np.searchsorted(times, best["onset_ms"], side="right")) - 1
        n = round(qrs / self.options.frame_ms) + 1
        stop = min(len(times), i0 + n + 1)
        if stop - i0 < 3:
            raise SimulationError(f"{where('twin ' + configuration, 'frames')}: fewer than 3 Vm frames in the QRS")
        raw = pseudo_ecg(self.simulator.ecg_operator, self.grid, self.heart, frames[i0:stop], times[i0:stop] - times[i0])
        if abs(raw.sampling_hz - 1000.0) > 1e-6:
            from ..signals.resample import resample_ecg

            raw = resample_ecg(raw, 1000.0)
        data = self.simulator.normaliser(raw.data)
        ecg = ECG(data, raw.leads, raw.sampling_hz, f"monodomain {configuration}")
        length = int(min(round(qrs) + 1, ecg.samples))
        target = self.simulator.target
        per_lead = pcc_per_lead(ecg.data, target.data, lengths=[length]).double().numpy()[0]
        eik = self.eikonal
        pcc_eik = pcc_per_lead(ecg.data, eik["ecg"].data[0], lengths=[length],
                               target_length=eik["length"]).double().numpy()[0]
        lat = best["tissue_lat"][heart_to_grid_map(self.grid, self.heart)] - best["onset_ms"]
        endo = np.asarray(self.heart.endocardium, bool) & np.isfinite(lat)
        d = lat[endo] - eik["lat"][endo]
        pearson = float(np.corrcoef(lat[endo], eik["lat"][endo])[0, 1]) if endo.sum() > 2 else math.nan
        cal = self.tissue_conductivity()
        lags = best.get("layer_lags") or self.layer_lags(best)
        metrics = {
            "pcc_clinical": float(per_lead.mean()),
            "pcc_clinical_per_lead": dict(zip(target.leads, per_lead.round(4).tolist())),
            "qrs_duration_ms": qrs,
            "qrs_duration_clinical_ms": self.clinical_qrs_ms,
            "qrs_duration_difference_ms": qrs - self.clinical_qrs_ms,
            "qrs_duration_eikonal_ms": eik["qrs_duration_ms"],
            "pcc_eikonal": float(pcc_eik.mean()),
            "lat_mae_ms": float(np.abs(d).mean()),
            "lat_pearson": pearson,
            "endo_scaling_factor": best["factor"],
            "rv_layer_ratio": best["rv_ratio"],
            "endo_lag_lv_ms": lags["lv"],
            "endo_lag_rv_ms": lags["rv"],
            "qrs_matched": abs(qrs - self.clinical_qrs_ms) <= self.options.qrs_tolerance_ms,
            "monodomain_runs": len(runs),
            "search": [{k: r[k] for k in ("factor", "rv_ratio", "qrs_duration_ms", "activated_fraction", "wall_time_s")}
                       for r in runs],
            "wall_time_s": wall,
            "conductivities": {"fibre": cal["fibre"], "sheet": cal["sheet"], "normal": cal["normal"],
                               "endo_factor": best["factor"], "rv_endo_factor": best["factor"] * best["rv_ratio"],
                               "purkinje": cal.get("purkinje") if network else None},
            "tissue_activated_fraction": best["activated_fraction"],
        }
        if best["domain"] is not None:
            metrics.update({"purkinje_elements": int(best["domain"].n_elements), "pmj_coupling": self.pmj_coupling,
                            "pmjs": int(best["domain"].is_pmj.sum())})
            if self.pmj_coupling == "two-way":
                metrics["pmj_calibration"] = {k: v for k, v in self.junction(best["factor"], best["rv_ratio"]).items()
                                              if k != "cached"}
        if best["pmj"] is not None:
            pmj = best["pmj"]
            delay = pmj["delay"][pmj["direction"] == "anterograde"]
            metrics.update({"pmj_anterograde": int((pmj["direction"] == "anterograde").sum()),
                            "pmj_blocked": int(pmj["blocked"].sum()),
                            "pmj_delay_median_ms": float(np.median(delay)) if delay.size else None})
        return ConfigurationResult(configuration, metrics, ecg, lat, best["purkinje_lat"], best["domain"], network, runs)

    # ------------------------------------------------------------------ resume and logging
    def _load(self, configuration: str) -> ConfigurationResult | None:
        if self.out is None or not self.resume:
            return None
        from .twin_outputs import read_configuration

        return read_configuration(self, configuration)

    def _log(self, configuration):
        if not self.progress:
            return None
        import sys

        def log(row):
            rv = f" (RV x{row['rv_ratio']:.3g})" if row.get("rv_ratio", 1.0) != 1.0 else ""
            print(f"purkinfer twin {configuration}: run {row['run']}: endocardial factor {row['factor']:.3g}{rv} -> "
                  f"QRS {row['qrs_duration_ms']:.1f} ms (clinical {self.clinical_qrs_ms:.1f} ms), "
                  f"{row['wall_time_s']:.0f} s", file=sys.stderr)
        return log


def endo_factor_search(simulate, target_ms: float, k0: float, bounds, tol: float, max_runs: int, log=None):
    """Find the endocardial factor k whose QRS duration (decreasing in k) is ``target_ms`` ± ``tol``.

    ``simulate(k)`` returns a dict with ``qrs_duration_ms`` (inf: the tissue did not all activate).
    From ``k0``: until the target is bracketed, secant extrapolation on log k through the last two
    runs (the first step by the ratio of durations squared: the endocardial speed grows as √k), each
    step ×1.2–×8; once bracketed, regula falsi on log k (Illinois variant), bisection when it stalls.
    Returns (runs, best run): the run closest to the target; stops after ``max_runs`` runs or at a
    bound that cannot be passed (the caller reports ``qrs_matched = False``)."""
    lo_k, hi_k = bounds
    runs, pts = [], []  # pts: (log k, QRS - target) of runs that activated the whole tissue
    slow = fast = None  # bracketing points: QRS too long / too short
    k, side = float(min(max(k0, lo_k), hi_k)), 0
    for i in range(max_runs):
        r = simulate(k)
        r.setdefault("run", i + 1)
        r["factor"] = k
        runs.append(r)
        if log:
            log(r)
        q = r["qrs_duration_ms"]
        err = q - target_ms
        if abs(err) <= tol:
            break
        lk = math.log(k)
        if math.isfinite(err):
            pts.append((lk, err))
        if err > 0:
            slow = (lk, err)
            if side == 1 and fast is not None:
                fast = (fast[0], fast[1] / 2)
            side = 1
        else:
            fast = (lk, err)
            if side == -1 and slow is not None and math.isfinite(slow[1]):
                slow = (slow[0], slow[1] / 2)
            side = -1
        if slow is not None and fast is not None:
            (a, fa), (b, fb) = slow, fast
            x = a + fa * (b - a) / (fa - fb) if math.isfinite(fa) else 0.5 * (a + b)
            if not (min(a, b) < x < max(a, b)) or abs(b - a) < 1e-3:
                x = 0.5 * (a + b)
            k = math.exp(x)
            continue
        if (err > 0 and k >= hi_k) or (err < 0 and k <= lo_k):
            break  # the bound cannot be passed
        if len(pts) >= 2 and pts[-1][1] != pts[-2][1]:
            (a, fa), (b, fb) = pts[-2], pts[-1]
            step = math.exp(b - fb * (b - a) / (fb - fa) - lk)
        else:
            step = (q / target_ms) ** 2 if math.isfinite(q) else 4.0
        step = min(max(step, 1.2), 8.0) if err > 0 else max(min(step, 1 / 1.2), 1 / 8.0)
        k = min(max(k * step, lo_k), hi_k)
    best = min(runs, key=lambda r: abs(r["qrs_duration_ms"] - target_ms))
    return runs, best


def calibration_cell_model(options: TwinOptions) -> str:
    """The model the conductivities are calibrated with: a family named without a cell type is its
    endocardial cell (the homogeneous wall's, and a transmural wall's largest share and fast layer),
    else the model as named."""
    from ..monodomain.transmural import _FAMILY

    name, _, celltype = options.cell_model.lower().partition(":")
    family = _FAMILY.get(name)
    if family is None:
        return options.cell_model
    return f"{family}:{celltype or 'endo'}"


def eikonal_fast_layer(grid, heart, dense_speed: float, sparse_speed: float, endo_ab_max: float = 0.9):
    """The grid's fast endocardial layer where the Eikonal has one: endocardial cubes whose nearest
    endocardial node of the heart is a fast-layer node (``ab < endo_ab_max``), with ``endo_scale``
    = (sparse / dense speed)² in the sparse region (CV ∝ √σ), so that one endocardial factor plays
    both inferred endocardial speeds (:func:`purkinfer.forward.stencil.fast_layer`). The nearest
    node, not a distance to it, decides: cubes finer than the mesh lie up to half a node spacing
    from any node (a distance cut of 1.5 cubes broke DTI004's layer at 0.5 mm into 4,931 pieces)."""
    from ..forward.stencil import fast_layer

    lv, rv, dense = fast_layer(heart, endo_ab_max)
    endo, j = _nearest_endocardial_node(grid, heart)
    layer, scale = np.zeros(grid.n_cells, bool), np.ones(grid.n_cells)
    layer[endo[(lv | rv)[j]]] = True
    scale[endo] = np.where(dense[j], 1.0, (float(sparse_speed) / float(dense_speed)) ** 2)
    return replace(grid, endocardium=layer, endo_scale=scale)


def rv_layer_cells(grid, heart, endo_ab_max: float = 0.9) -> np.ndarray:
    """(n_cells,) bool: the cubes of :func:`eikonal_fast_layer`'s layer that belong to the RV's."""
    from ..forward.stencil import fast_layer

    _, rv, _ = fast_layer(heart, endo_ab_max)
    endo, j = _nearest_endocardial_node(grid, heart)
    out = np.zeros(grid.n_cells, bool)
    out[endo[rv[j]]] = True
    return out


def _nearest_endocardial_node(grid, heart):
    """(cells, nodes): the grid's endocardial cubes and, for each, its nearest endocardial node."""
    from scipy.spatial import cKDTree

    node = np.flatnonzero(heart.endocardium)  # LV or RV endocardium
    endo = np.flatnonzero(np.asarray(grid.endocardium, bool))
    if not (node.size and endo.size):
        return endo[:0], node[:0]
    return endo, node[cKDTree(heart.nodes[node]).query(grid.centres[endo])[1]]


def transmural_axis(heart) -> str:
    """``"sheet"`` or ``"normal"``: the fibre-frame axis that runs across the wall (the one better
    aligned, on average, with the gradient of ``tm``; rule-based fibres put the sheet there)."""
    from ..geometry.meshing import nodal_gradient

    if heart.tetrahedra is None:
        raise ConfigError(f"{where(heart.source, 'tetrahedra')}: the twin needs a tetrahedral heart")
    g = nodal_gradient(np.asarray(heart.nodes, float), np.asarray(heart.tetrahedra, np.int64), np.asarray(heart.tm, float))
    g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    align = {a: float(np.abs(np.sum(np.asarray(getattr(heart, a), float) * g, 1)).mean()) for a in ("sheet", "normal")}
    return max(align, key=align.get)


def largest_component(grid):
    """The grid restricted to its largest face-connected set of cubes (a voxelised mesh can leave
    islands a cube or two across that no wave reaches; they would never activate)."""
    from scipy import ndimage

    from ..monodomain import VoxelGrid

    mask = np.zeros(grid.shape, dtype=bool)
    mask[tuple(grid.ijk.T)] = True
    labels, count = ndimage.label(mask)
    if count <= 1:
        return grid
    lab = labels[tuple(grid.ijk.T)]
    keep = lab == np.bincount(lab)[1:].argmax() + 1
    return VoxelGrid(shape=grid.shape, dx=grid.dx, origin=grid.origin, ijk=grid.ijk[keep], fibre=grid.fibre[keep],
                     sheet=grid.sheet[keep], normal=grid.normal[keep], endocardium=grid.endocardium[keep],
                     coords={k: v[keep] for k, v in grid.coords.items()}, name=grid.name,
                     endo_scale=None if grid.endo_scale is None else grid.endo_scale[keep])


@contextmanager
def torch_threads(n: int | None):
    """torch's intra-op thread count set to ``n`` inside the block (None: unchanged)."""
    import torch

    before = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _mesh_volume(heart) -> float | None:
    return float(heart.volume_ml) if heart.tetrahedra is not None else None


def _write_atomic(path: Path, text: str) -> None:
    from .outputs import write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, text)


def build(subject, posterior=None, *, particle="best", params=None, conduction=None, target=None,
          options: TwinOptions | None = None, out=None, cache=None, progress: bool = False,
          resume: bool = False) -> Twin:
    """A :class:`Twin` of ``subject`` from an inference folder ``posterior`` (particle ``"best"``
    or an index) or an activation ``params`` (an :class:`Activation` or the ``purkinfer simulate``
    JSON). ``conduction``: a ConductionConfig, shipped name or TOML (default: the inference's, from
    its ``summary.json``, else pk200). ``target``: the clinical QRS (an ECG or CSV; default: the
    inference's ``target.csv``, else the subject's ECG). ``out``: write the files there;
    ``resume``: keep the configurations already finished in ``out``."""
    from ..subjects import Subject, load_subject
    from .purkinje import posterior_activation
    from .recipes import load_conduction
    from .simulate import check_parameters

    if (posterior is None) == (params is None):
        raise ConfigError("twin: field '--posterior/--params': give exactly one activation source")
    subj = subject if isinstance(subject, Subject) else load_subject(subject)
    summary = {}
    if posterior is not None:
        folder = Path(posterior)
        activation = posterior_activation(folder, particle)
        if (folder / "summary.json").is_file():
            summary = json.loads((folder / "summary.json").read_text())
        if target is None and (folder / "target.csv").is_file():
            target = folder / "target.csv"
    else:
        activation = params if isinstance(params, Activation) else check_parameters(params)
    if conduction is None:
        conduction = summary.get("conduction", "pk200")
    try:
        conduction = load_conduction(conduction)
    except ConfigError as exc:
        raise ConfigError(f"twin: field '--conduction': the inference used {conduction!r}, which is not a "
                          f"shipped configuration; pass its TOML ({exc})") from None
    if isinstance(target, (str, Path)):
        target = ECG.from_csv(target)
    target = target if target is not None else subj.ecg
    if target is None:
        raise ConfigError(f"{where(subj.name, 'ecg')}: the subject has no clinical ECG; pass --target-ecg")
    return Twin(subj.heart, activation, target, conduction, options, out=out, cache=cache, name=subj.name,
                progress=progress, resume=resume)


__all__ = ["CONFIGURATIONS", "ConfigurationResult", "Twin", "TwinOptions", "build", "cache_folder",
           "eikonal_fast_layer", "endo_factor_search", "largest_component"]
