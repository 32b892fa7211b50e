"""Virtual patients (``purkinfer synthesize``): a chosen activation run through a biophysical
model, written as a recording (``ecg.csv``) beside the truth an inference is scored against.

The monodomain model is the twin's (:mod:`purkinfer.pipeline.twin`): conductivities calibrated to
the activation's speeds, the minimal or full Purkinje network grown to its roots (or spheres at the
roots), two-way PMJ coupling where ``dx`` allows it, the chosen cell model with or without
transmural cells, and the endocardial factor searched so that the monodomain QRS lasts as long as
the Eikonal's of the same activation. ``model="eikonal"`` is the degenerate virtual patient: the
Eikonal's own LAT and pseudo-ECG in the same files.

Definitions (the :doc:`virtual-patients guide </guides/virtual-patients>` repeats them):

* **ECG**: the raw pseudo-ECG (the Eikonal's Gima–Rudy lead field on the Vm frames sampled at the
  mesh nodes), from the first tissue activation for the QRS plus ``st_ms`` of the ST segment, at
  1 kHz. Its unit is the lead field's: the Gima–Rudy integral ∫ ∇Vm · ∇(1/r) dV in mV with
  lengths in mm, its dimensionless conductivity constant dropped; ``baseline_wander_mv`` is in
  that unit.
* **Degradation**, in this order: electrodes displaced (the lead field recomputed at the moved
  electrodes), resampling to ``sampling_hz``, baseline wander, noise. Electrode shift: each
  electrode moves by exactly ``electrode_shift_mm`` in a seeded random direction tangent to the
  sphere about the heart's centroid through it (the torso surface is not known; the radial
  direction from the heart is its normal's best estimate). Baseline wander: per lead
  ``A sin(2π f t + φ)`` with ``f`` = :data:`WANDER_HZ` and a seeded phase ``φ``. Noise: white
  Gaussian, drawn with the seed and scaled per lead so that its power (mean square over the
  window) is exactly the lead's signal power (mean square of the clean, resampled lead over the
  window) divided by 10^(SNR/10).
* **Truth LAT** on the mesh nodes: each node takes the activation time of its nearest voxel
  centre, from the first tissue activation.
* **Breakthrough sites**: the endocardial nodes whose LAT is the smallest of all the mesh's
  nodes within :data:`BREAKTHROUGH_RADIUS_MM` (Euclidean; ties go to the lowest node index),
  sorted by time: where activation emerges on the endocardium (a root, a PMJ's wave), not where
  a front arrives through the wall from elsewhere.
* **Measured conduction velocities**: on the voxel grid, the LAT gradient g of each cell by least
  squares over its 26 neighbours (a neighbour outside the tissue is its mirror image across the
  no-flux boundary: the cube reached without the steps that leave); cells of the fast endocardial
  layer and their neighbours, cells within ``2 × stimulus_radius_mm`` of a stimulus or PMJ, and
  cells whose fit leaves a residual above :data:`GRADIENT_RESIDUAL` of a cube's delay (colliding
  fronts) are left out. A direction's speed (fibre, sheet, normal) is the median of 1/|g| over the
  cells whose front normal g/|g| lies within :data:`ALIGNED_DEG` of it — the front speed along that
  axis, measured as the calibration slab measures it (:func:`tissue_velocities`).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, where
from ..forward.activation import Activation
from ..signals import ECG

#: The virtual-patient models: the monodomain (the twin's) and the degenerate Eikonal one.
MODELS = ("monodomain", "eikonal")
#: Hz: the frequency of the baseline wander (respiration band).
WANDER_HZ = 0.3
#: mm: the neighbourhood within which a breakthrough site is the earliest node.
BREAKTHROUGH_RADIUS_MM = 10.0
#: ms: the Eikonal virtual patient's first simulation window (longer only when QRS and ST need it).
EIKONAL_WINDOW_MS = 300.0
#: degrees: a cell measures a direction's speed where its front normal is this close to the direction ...
ALIGNED_DEG = 20.0
#: ... and a direction needs this many such cells (else its speed is nan).
MIN_ALIGNED = 5
#: The fit residual (RMS, in units of |g|·dx: a cube's delay) above which a cell is left out.
GRADIENT_RESIDUAL = 0.25


@dataclass(frozen=True)
class VirtualPatientOptions:
    """How a virtual patient is made (lengths mm, times ms); every field is checked on construction.

    ``model``: one of :data:`MODELS`. ``conduction_system``: ``roots``, ``minimal`` or ``full``
    (the monodomain's conduction system, :data:`~purkinfer.pipeline.twin.CONFIGURATIONS`).
    ``twin``: the monodomain's :class:`~purkinfer.pipeline.twin.TwinOptions` (cell model,
    ``transmural``, ``dx``, ...). ``st_ms``: how much of the ST segment follows the QRS in
    ``ecg.csv``. ``snr_db``: white noise at that SNR (None: none). ``baseline_wander_mv``:
    amplitude of the wander (0: none). ``sampling_hz``: the rate of ``ecg.csv``.
    ``electrode_shift_mm``: how far each electrode moves (0: where the mesh says). ``seed``: every
    random choice (noise, wander phases, shift directions).
    """

    model: str = "monodomain"
    conduction_system: str = "full"
    twin: object = None
    st_ms: float = 40.0
    snr_db: float | None = None
    baseline_wander_mv: float = 0.0
    sampling_hz: float = 1000.0
    electrode_shift_mm: float = 0.0
    seed: int = 0
    calibration_cache: str | None = field(default=None, compare=False)

    def __post_init__(self):
        from .twin import CONFIGURATIONS, TwinOptions

        src = "synthesize"
        if self.model not in MODELS:
            raise ConfigError(f"{where(src, '--model')}: expected one of {list(MODELS)}, got {self.model!r}")
        if self.conduction_system not in CONFIGURATIONS:
            raise ConfigError(
                f"{where(src, '--conduction-system')}: expected one of {list(CONFIGURATIONS)}, got {self.conduction_system!r}"
            )
        if self.twin is None:
            object.__setattr__(self, "twin", TwinOptions())
        elif not isinstance(self.twin, TwinOptions):
            raise ConfigError(f"{where(src, 'twin')}: expected TwinOptions, got {type(self.twin).__name__}")
        checks = (
            ("st_ms", "--st-ms", self.st_ms, 0.0, False),
            ("baseline_wander_mv", "--baseline-wander-mv", self.baseline_wander_mv, 0.0, False),
            ("electrode_shift_mm", "--electrode-shift-mm", self.electrode_shift_mm, 0.0, False),
            ("sampling_hz", "--sampling-hz", self.sampling_hz, 0.0, True),
        )
        for _, flag, v, low, strict in checks:
            ok = (
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (v > low if strict else v >= low)
            )
            if not ok:
                raise ConfigError(f"{where(src, flag)}: expected a {'positive' if strict else 'non-negative'} number, got {v!r}")
        if self.sampling_hz < 250.0:
            raise ConfigError(f"{where(src, '--sampling-hz')}: expected at least 250 Hz (a QRS needs it), got {self.sampling_hz}")
        if self.snr_db is not None and not (
            isinstance(self.snr_db, (int, float)) and not isinstance(self.snr_db, bool) and math.isfinite(self.snr_db)
        ):
            raise ConfigError(f"{where(src, '--snr-db')}: expected a finite number of dB, got {self.snr_db!r}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0):
            raise ConfigError(f"{where(src, '--seed')}: expected an integer >= 0, got {self.seed!r}")

    def to_dict(self) -> dict:
        """JSON-ready settings (the twin's options as a nested dict)."""
        d = asdict(self)
        d["twin"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.twin).items()}
        return d


# ---------------------------------------------------------------------- the activation
def blocked_activation(heart, activation: Activation, conduction) -> Activation:
    """``activation`` under ``conduction``'s block: the roots the block affects
    (:meth:`~purkinfer.conduction.ConductionConfig.blocked_candidates`) are dropped (complete
    block) or fire ``block_delay_ms`` later (partial block); unchanged without a block."""
    if conduction.block == "none":
        return activation
    nodes = np.asarray(activation.root_nodes)
    ventricle = np.where(np.asarray(heart.rv_endocardium)[nodes], 1, 0)
    hit = conduction.blocked_candidates(ventricle, np.asarray(heart.ab)[nodes], np.asarray(heart.rt)[nodes])
    times = np.asarray(activation.root_times, float)
    if conduction.block_delay_ms is not None:
        return Activation(activation.speeds, nodes, times + conduction.block_delay_ms * hit, activation.electrodes)
    if hit.all():
        raise ConfigError(
            f"{where(conduction.source or conduction.name, 'block')}: {conduction.block} blocks every root of the activation"
        )
    return Activation(activation.speeds, nodes[~hit], times[~hit], activation.electrodes)


# ---------------------------------------------------------------------- degradations
def shifted_electrodes(heart, distance_mm: float, rng: np.random.Generator) -> dict:
    """The heart's electrodes each moved by exactly ``distance_mm`` in a random direction tangent
    to the sphere about the heart's node centroid through the electrode (mm)."""
    centre = np.asarray(heart.nodes).mean(0)
    out = {}
    for name, pos in heart.electrodes.items():
        p = np.asarray(pos, float)
        radial = p - centre
        radial /= np.linalg.norm(radial)
        d = rng.standard_normal(3)
        d -= (d @ radial) * radial
        out[name] = p + distance_mm * d / np.linalg.norm(d)
    return out


def degrade(ecg: ECG, options: VirtualPatientOptions, rng: np.random.Generator) -> tuple[ECG, dict]:
    """``ecg`` (1, L, T) resampled to ``sampling_hz``, with baseline wander and noise (module
    docstring). Returns (ECG, report: per-lead signal and noise power, the SNR reached)."""
    from ..signals.resample import resample_ecg

    out = ecg if abs(ecg.sampling_hz - options.sampling_hz) < 1e-9 else resample_ecg(ecg, options.sampling_hz)
    clean = np.asarray(out.data, np.float64)[0]
    data = clean.copy()
    t_s = np.arange(clean.shape[1]) / out.sampling_hz
    report = {"sampling_hz": float(out.sampling_hz)}
    if options.baseline_wander_mv > 0:
        phase = rng.uniform(0.0, 2 * np.pi, size=len(out.leads))
        data += options.baseline_wander_mv * np.sin(2 * np.pi * WANDER_HZ * t_s[None, :] + phase[:, None])
        report["baseline_wander_phase"] = dict(zip(out.leads, phase.tolist()))
    if options.snr_db is not None:
        power = (clean**2).mean(1)
        noise = rng.standard_normal(clean.shape)
        noise *= np.sqrt(power / 10 ** (options.snr_db / 10) / (noise**2).mean(1))[:, None]
        data += noise
        report["signal_power"] = dict(zip(out.leads, power.tolist()))
        report["snr_db"] = dict(zip(out.leads, (10 * np.log10(power / (noise**2).mean(1))).tolist()))
    return ECG(data[None], out.leads, out.sampling_hz, "virtual patient"), report


# ---------------------------------------------------------------------- truth measures
def breakthrough_sites(heart, lat: np.ndarray, radius_mm: float = BREAKTHROUGH_RADIUS_MM) -> list[dict]:
    """The endocardial breakthrough sites of ``lat`` (N,) ms (module docstring): per site its
    ``node``, ``ventricle`` (``lv``/``rv``), ``position_mm`` (3,) and ``lat_ms``, earliest first."""
    from scipy.spatial import cKDTree

    nodes = np.asarray(heart.nodes)
    finite = np.isfinite(lat)
    ids = np.flatnonzero(finite)
    tree = cKDTree(nodes[ids])
    t = lat[ids]
    sites = []
    for name, mask in (("lv", heart.lv_endocardium), ("rv", heart.rv_endocardium)):
        for i in np.flatnonzero(np.asarray(mask) & finite):
            near = np.asarray(tree.query_ball_point(nodes[i], radius_mm))
            m = t[near].min()
            if lat[i] == m and i == ids[near[t[near] == m]].min():
                sites.append({"node": int(i), "ventricle": name, "position_mm": nodes[i].tolist(), "lat_ms": float(lat[i])})
    return sorted(sites, key=lambda s: (s["lat_ms"], s["node"]))


#: The 26 neighbour offsets of a cube and, per offset, the offsets that stand in for it where it
#: leaves the tissue (its steps across the boundary dropped: the no-flux mirror image).
_OFFSETS = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)]
_MIRRORS = {
    o: [
        tuple(0 if m else c for c, m in zip(o, mask))
        for mask in np.ndindex(2, 2, 2)
        if any(mask) and any(o[i] for i in range(3) if mask[i])
    ]
    for o in _OFFSETS
}


def tissue_velocities(grid, lat: np.ndarray, exclude=None) -> dict:
    """The conduction velocities (mm/ms) a monodomain run shows on ``grid`` (module docstring).

    Args:
        grid: the :class:`~purkinfer.monodomain.VoxelGrid` (fibre / sheet / normal per cell).
        lat: (n_cells,) ms activation times (inf or nan: not activated).
        exclude: (n_cells,) bool cells to leave out (sources, fast layer), or None.

    Returns:
        ``{"fibre", "sheet", "normal"}`` mm/ms (nan with fewer than :data:`MIN_ALIGNED` aligned
        cells), ``"<axis>_cells"`` (the aligned cells of each) and ``"cells"`` (all cells kept).
    """
    lat = np.asarray(lat, np.float64)
    n = grid.n_cells
    ok = np.isfinite(lat) & (np.ones(n, bool) if exclude is None else ~np.asarray(exclude, bool))
    a = np.zeros((n, 3, 3))
    b = np.zeros((n, 3))
    count = np.zeros(n, int)
    terms = []
    for off in _OFFSETS:
        nb = grid.neighbour(off)
        # a neighbour outside the tissue is its mirror image across the no-flux boundary: the
        # cube reached with the offending steps left out (its time, at the mirrored position)
        for drop in _MIRRORS[off]:
            miss = nb < 0
            if not miss.any():
                break
            nb = np.where(miss, grid.neighbour(drop), nb)
        valid = nb >= 0
        tn = lat[np.where(valid, nb, 0)]
        valid &= np.isfinite(tn)
        d = np.asarray(off, float) * grid.dx
        dt = np.where(valid, tn - lat, 0.0)
        a += valid[:, None, None] * np.outer(d, d)[None]
        b += dt[:, None] * d[None, :]
        count += valid
        terms.append((d, dt, valid))
    use = ok & (count == len(_OFFSETS))
    g = np.zeros((n, 3))
    g[use] = np.linalg.solve(a[use], b[use][..., None])[..., 0]
    res = np.zeros(n)
    for d, dt, valid in terms:
        res += valid * (dt - g @ d) ** 2
    res = np.sqrt(res / len(_OFFSETS))
    gnorm = np.linalg.norm(g, axis=1)
    use &= gnorm > 0
    use &= res <= GRADIENT_RESIDUAL * gnorm * grid.dx
    out = {"cells": int(use.sum())}
    direction = g[use] / gnorm[use, None]
    for ax in ("fibre", "sheet", "normal"):
        aligned = np.abs(np.einsum("ij,ij->i", direction, np.asarray(getattr(grid, ax))[use])) >= math.cos(
            math.radians(ALIGNED_DEG)
        )
        out[f"{ax}_cells"] = int(aligned.sum())
        out[ax] = float(np.median(1.0 / gnorm[use][aligned])) if aligned.sum() >= MIN_ALIGNED else math.nan
    return out


def source_cells(grid, points, radius_mm: float) -> np.ndarray:
    """(n_cells,) bool: the cells within ``radius_mm`` of any of ``points`` (P, 3) mm."""
    out = np.zeros(grid.n_cells, bool)
    for p in np.atleast_2d(np.asarray(points, float)):
        out[grid.cells_within(p, radius_mm)] = True
    return out


def layer_and_neighbours(grid) -> np.ndarray:
    """(n_cells,) bool: the fast endocardial layer and the cells face- or edge-adjacent to it."""
    layer = np.asarray(grid.endocardium, bool)
    out = layer.copy()
    for off in [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)]:
        nb = grid.neighbour(off)
        out |= (nb >= 0) & layer[np.where(nb >= 0, nb, 0)]
    return out


# ---------------------------------------------------------------------- the two models
def _eikonal_patient(heart, ecg_heart, activation: Activation, options: VirtualPatientOptions) -> dict:
    """The degenerate virtual patient: the Eikonal's LAT and raw pseudo-ECG (QRS + ``st_ms``)."""
    from ..forward import Simulator
    from ..forward.activation import batch
    from ..forward.simulator import available_leads

    sim = Simulator(ecg_heart, available_leads(ecg_heart), normalise=False, duration_ms=EIKONAL_WINDOW_MS)
    run = sim.simulate(*batch([activation]))
    qrs = float(run.qrs_duration_ms[0])
    lat = run.lat[0].double().numpy()
    t0 = float(np.nanmin(lat))
    if t0 + qrs + options.st_ms + 2.0 > sim.duration_ms:  # a window that holds QRS and ST segment
        sim = Simulator(ecg_heart, sim.leads, normalise=False, duration_ms=float(np.ceil(t0 + qrs + options.st_ms)) + 5.0)
        run = sim.simulate(*batch([activation]))
    i0 = round(t0)
    n = round(qrs + options.st_ms) + 1
    data = run.ecg.data.detach().numpy().astype(np.float64)[:, :, i0 : i0 + n]
    return {
        "ecg": ECG(data, run.ecg.leads, 1000.0, "virtual patient (eikonal)"),
        "lat": lat - t0,
        "qrs_duration_ms": qrs,
        "network": None,
        "measured_velocities": {k: float(activation.speeds[k]) for k in ("fibre", "sheet", "normal")},
        "velocity_method": "the Eikonal's own speeds (its LAT obeys them exactly)",
        "monodomain": None,
    }


def _monodomain_patient(subject, heart, ecg_heart, activation, conduction, options, progress) -> dict:
    """The monodomain virtual patient: the twin of ``activation`` whose QRS lasts as long as its
    Eikonal's, run ``st_ms`` past its last activation."""
    from ..monodomain.outputs import pseudo_ecg
    from ..signals.resample import resample_ecg
    from .simulate import simulated_qrs
    from .twin import Twin
    from .twin.metrics import run_lat

    eik_qrs = simulated_qrs(heart, activation)
    twin = Twin(
        heart,
        activation,
        eik_qrs,
        conduction,
        options.twin,
        cache=options.calibration_cache,
        name=subject.name,
        progress=progress,
    )
    twin.quiet_ms = max(twin.quiet_ms, float(options.st_ms))
    result = twin.run(options.conduction_system)
    best = next(r for r in result.runs if r["factor"] == result.endo_factor and r["rv_ratio"] == result.rv_layer_ratio)
    qrs = float(best["qrs_duration_ms"])
    times, frames = np.asarray(best["frame_times"]), np.asarray(best["frames"])
    i0 = int(np.searchsorted(times, best["onset_ms"], side="right")) - 1
    n = round((qrs + options.st_ms) / options.twin.frame_ms) + 1
    stop = min(len(times), i0 + n)
    from ..forward import Simulator
    from ..forward.simulator import available_leads

    operator = Simulator(ecg_heart, available_leads(ecg_heart), normalise=False).ecg_operator
    raw = pseudo_ecg(operator, twin.grid, heart, frames[i0:stop], times[i0:stop] - times[i0])
    if abs(raw.sampling_hz - 1000.0) > 1e-6:
        raw = resample_ecg(raw, 1000.0)
    ecg = ECG(np.asarray(raw.data, np.float64), raw.leads, 1000.0, "virtual patient (monodomain)")
    lat = run_lat(best, twin.grid, heart)
    grid_lat = np.asarray(best["tissue_lat"], float) - best["onset_ms"]
    o = options.twin
    if options.conduction_system == "roots":
        sources = np.asarray(heart.nodes)[activation.root_nodes]
    else:
        sources = best["domain"].points[best["domain"].pmj_elements]
    exclude = layer_and_neighbours(twin.grid) | source_cells(twin.grid, sources, 2 * o.stimulus_radius_mm)
    measured = tissue_velocities(twin.grid, grid_lat, exclude)
    network = None
    if best["domain"] is not None:
        plat = np.asarray(best["purkinje_lat"], float) - best["onset_ms"]
        term = best["domain"].pmj_elements
        network = {
            "domain": best["domain"],
            "lat": plat,
            "pmj_times_ms": [None if not np.isfinite(v) else float(v) for v in plat[term]],
            "pmj_positions_mm": best["domain"].points[term].tolist(),
            "pmj_coupling": twin.pmj_coupling,
        }
    cal = twin.calibration()
    return {
        "ecg": ecg,
        "lat": lat,
        "qrs_duration_ms": qrs,
        "network": network,
        "measured_velocities": measured,
        "velocity_method": "median front speed of the voxels whose LAT gradient is aligned with each axis (module docstring)",
        "monodomain": {
            "eikonal_qrs_duration_ms": float(twin.eikonal["qrs_duration_ms"]),
            "calibration_target": cal["target"],
            "calibration_measured": cal["measured"],
            "conductivities": result.conductivities,
            "transmural": cal.get("transmural"),
            "endo_factor": result.endo_factor,
            "rv_layer_ratio": result.rv_layer_ratio,
            "qrs_matched": result.qrs_matched,
            "monodomain_runs": result.monodomain_runs,
            "grid_cells": int(twin.grid.n_cells),
            "pmjs": result.metrics.get("pmjs"),
            "tissue_activated_fraction": float(best["activated_fraction"]),
            "wall_time_s": result.wall_time_s,
        },
    }


# ---------------------------------------------------------------------- the job
def _subject_spec(subject, subj) -> str:
    """What loads the subject again (``purkinfer score``): a path made absolute, a name as given."""
    if isinstance(subject, (str, Path)):
        p = Path(subject)
        return str(p.resolve()) if p.exists() else str(subject)
    return str(subj.source or subj.name)


def synthesize(
    subject, *, params, out, options: VirtualPatientOptions | None = None, conduction=None, progress: bool = False
) -> dict:
    """Make a virtual patient of ``subject`` from the activation ``params`` into the folder ``out``.

    Args:
        subject: a subject spec (``synthetic:4``, ``dti004``, a TOML) or a
            :class:`~purkinfer.subjects.Subject`.
        params: the activation (an :class:`~purkinfer.forward.Activation` or the ``purkinfer
            simulate`` JSON: speeds mm/ms, root nodes, root times ms).
        out: the output folder (a finished one is refused).
        options: :class:`VirtualPatientOptions` (default ones when None).
        conduction: the conduction configuration (shipped name or TOML; default pk200); a block
            (``lbbb``, ``rbbb``, ...) drops or delays the roots it affects
            (:func:`blocked_activation`).
        progress: one log line per monodomain run.

    Writes ``ecg.csv`` (the layout ``purkinfer infer --target-ecg`` reads), ``ecg_clean.csv``
    (before degradation, at 1 kHz), ``truth_lat.vtu`` (the mesh with ``lat``, ms),
    ``truth.json`` (the activation used, breakthrough sites, measured velocities, network and PMJ
    times, settings, seed), ``network.vtp`` (networks only) and ``summary.json``
    (``"kind": "virtual_patient"``). Returns the summary.
    """
    from ..geometry.vtk_io import write_vtu
    from ..subjects import Subject, load_subject
    from .outputs import atomic, output_folder, run_lock, write_json
    from .recipes import load_conduction

    options = options or VirtualPatientOptions()
    activation = params if isinstance(params, Activation) else Activation.read(params)
    if np.any(activation.electrode_vector() != 0):
        raise ConfigError(f"{where(str(params), 'electrodes')}: a virtual patient's electrodes move with --electrode-shift-mm")
    conduction = load_conduction("pk200" if conduction is None else conduction)
    out = output_folder(out, finished="summary.json")
    start = time.perf_counter()
    with run_lock(out):
        subj = subject if isinstance(subject, Subject) else load_subject(subject)
        heart = subj.heart
        activation = blocked_activation(heart, activation.check_nodes(heart.n_nodes, str(params)), conduction)
        rng = np.random.default_rng(options.seed)
        ecg_heart, moved = heart, None
        if options.electrode_shift_mm > 0:
            moved = shifted_electrodes(heart, options.electrode_shift_mm, rng)
            ecg_heart = heart.replace(electrodes=moved)
        if options.model == "eikonal":
            vp = _eikonal_patient(heart, ecg_heart, activation, options)
        else:
            vp = _monodomain_patient(subj, heart, ecg_heart, activation, conduction, options, progress)
        ecg, report = degrade(vp["ecg"], options, rng)
        lat = vp["lat"]
        sites = breakthrough_sites(heart, lat)
        with atomic(out / "ecg.csv") as tmp:
            ecg.to_csv(tmp)
        with atomic(out / "ecg_clean.csv") as tmp:
            vp["ecg"].to_csv(tmp)
        with atomic(out / "truth_lat.vtu") as tmp:
            write_vtu(Path(str(tmp)), heart.nodes, heart.tetrahedra, {"lat": np.where(np.isfinite(lat), lat, -1.0)})
        network = vp["network"]
        if network is not None:
            from ..monodomain.outputs import write_purkinje_vtp

            with atomic(out / "network.vtp") as tmp:
                write_purkinje_vtp(Path(str(tmp)), network["domain"], np.where(np.isfinite(network["lat"]), network["lat"], -1.0))
        finite = np.isfinite(lat)
        truth = {
            "kind": "virtual_patient",
            "subject": subj.name,
            "subject_spec": _subject_spec(subject, subj),
            "model": options.model,
            "conduction": conduction.name,
            "conduction_system": options.conduction_system if options.model == "monodomain" else None,
            "activation": activation.to_dict(),
            "requested_velocities": {k: float(activation.speeds[k]) for k in ("fibre", "sheet", "normal")},
            "measured_velocities": vp["measured_velocities"],
            "velocity_method": vp["velocity_method"],
            "breakthrough_sites": sites,
            "breakthrough_radius_mm": BREAKTHROUGH_RADIUS_MM,
            "qrs_duration_ms": vp["qrs_duration_ms"],
            "st_ms": options.st_ms,
            "lat_ms": {"max": float(lat[finite].max()), "unactivated_nodes": int((~finite).sum())},
            "network": None
            if network is None
            else {k: network[k] for k in ("pmj_times_ms", "pmj_positions_mm", "pmj_coupling")} | {"file": "network.vtp"},
            "monodomain": vp["monodomain"],
            "electrodes_mm": {k: np.asarray(v, float).tolist() for k, v in (moved or heart.electrodes).items()},
            "electrodes_mesh_mm": {k: np.asarray(v, float).tolist() for k, v in heart.electrodes.items()},
            "degradation": report,
            "settings": options.to_dict(),
            "seed": options.seed,
        }
        write_json(out / "truth.json", truth)
        summary = {
            "kind": "virtual_patient",
            "subject": subj.name,
            "model": options.model,
            "conduction": conduction.name,
            "qrs_duration_ms": vp["qrs_duration_ms"],
            "ecg_samples": int(ecg.samples),
            "sampling_hz": float(ecg.sampling_hz),
            "leads": list(ecg.leads),
            "breakthrough_sites": len(sites),
            "requested_velocities": truth["requested_velocities"],
            "measured_velocities": vp["measured_velocities"],
            "snr_db": options.snr_db,
            "electrode_shift_mm": options.electrode_shift_mm,
            "seed": options.seed,
            "wall_time_s": time.perf_counter() - start,
            "files": ["ecg.csv", "ecg_clean.csv", "truth_lat.vtu", "truth.json"] + (["network.vtp"] if network else []),
        }
        write_json(out / "summary.json", summary)
        from .report import report_after_job

        report_after_job(out)  # the truth is written; a report error is a warning
    return summary


__all__ = [
    "BREAKTHROUGH_RADIUS_MM",
    "MODELS",
    "VirtualPatientOptions",
    "blocked_activation",
    "breakthrough_sites",
    "degrade",
    "layer_and_neighbours",
    "shifted_electrodes",
    "source_cells",
    "synthesize",
    "tissue_velocities",
]
