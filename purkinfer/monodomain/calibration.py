"""Conductivity ↔ conduction-velocity calibration at the working dx (paper appendix 8.3, §2.8).

* Tissue: the paper's 20 × 7 × 7 mm slab (fibre x, transmural/sheet y, normal z), a 1.5 mm corner
  cube stimulated for 2 ms; the speed along each axis is the mean of the first time derivatives of
  the wavefront position (finite differences of position over activation time) on the cube row
  through the stimulated corner, between ``probe_start`` mm and 1 mm before the far face.
* Purkinje (or any 1D fibre): a cable, stimulus on its first 2.5 mm, CV from the activation times
  at the ends of the 5 mm segment in the middle.
* PMJ delay (MonoAlg3D's ``tunePMJ`` set-up): a straight Purkinje cable ending just above the
  middle of a tissue slab's top face, coupled there through one PMJ (R_PMJ kΩ, N_PMJ cells); the
  anterograde delay is the mean activation time of the linked tissue cells minus the Purkinje
  arrival at the junction (:meth:`CoupledResult.pmj_delays`); R_PMJ for a target delay by
  bisection on log R (delay grows with R until the junction blocks).
* Fast endocardial layer: the factor k that scales all tissue conductivities so that the fibre
  speed becomes the endocardial target (paper: "binary search"; we bracket and bisect on k, with
  CV ∝ √k for the first guess).

Each conductivity is updated with CV ∝ √σ first (σ ← σ·(target/CV)², MonoAlg3D's tuneCV rule),
then by the secant method on √σ once two iterates exist; a direction that does not propagate
doubles its σ. Conductivities in S/m, speeds in m/s (= mm/ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError, SimulationError, where
from .calibration_files import AXES, TISSUE_CALIBRATION, load_calibration
from .cells import CellModel, get_cell_model
from .grid import VoxelGrid
from .operators import Conductivity
from .solver import MonodomainSolver
from .stimuli import box


def _axis_speed(positions: np.ndarray, times: np.ndarray) -> float:
    """Mean of Δx/Δt over consecutive samples (mm/ms); nan when the front did not reach them."""
    if not np.all(np.isfinite(times)):
        return math.nan
    dt = np.diff(times)
    if np.any(dt <= 0):
        # Simultaneous activation of neighbours (fast conduction, coarse grid): fall back to the
        # chord speed, which is the same average without the division by zero.
        span = times[-1] - times[0]
        return float((positions[-1] - positions[0]) / span) if span > 0 else math.nan
    return float(np.mean(np.diff(positions) / dt))


def slab_speeds(
    cell_model: CellModel,
    sigma: Conductivity,
    dx: float,
    dt: float = 0.01,
    size=(20.0, 7.0, 7.0),
    stim_size: float = 1.5,
    stim_amplitude: float = 50.0,
    threshold: float = -50.0,
    probe_start: float = 3.0,
    t_end: float = 200.0,
    compile: bool = False,
    device=None,
) -> dict[str, float]:
    """Speeds (m/s) along fibre (x), sheet (y) and normal (z) on the calibration slab."""
    grid = VoxelGrid.box(size, dx, name=f"calibration slab@{dx}")
    stim = box(grid, (0, 0, 0), (stim_size,) * 3, start=0.0, duration=2.0, amplitude=stim_amplitude)
    solver = MonodomainSolver(grid, cell_model, sigma, [stim], dt=dt, threshold=threshold, compile=compile, device=device)
    res = solver.run(t_end, stop_when_activated=True)
    at = res.activation_times
    out = {}
    for a, name in enumerate(AXES):
        length = grid.shape[a] * dx
        pos = (np.arange(grid.shape[a]) + 0.5) * dx
        keep = (pos >= probe_start) & (pos <= length - 1.0)
        if keep.sum() < 2:
            raise ConfigError(
                f"{where('slab_speeds', 'size')}: axis {name} of {length} mm leaves fewer than "
                f"two probe cubes between {probe_start} mm and 1 mm from the far face"
            )
        ijk = np.zeros((keep.sum(), 3), dtype=np.int64)
        ijk[:, a] = np.flatnonzero(keep)
        cells = grid.lattice_index[tuple(ijk.T)]
        out[name] = _axis_speed(pos[keep], at[cells])
    return out


def cable_speed(
    cell_model: CellModel,
    sigma: float,
    dx: float,
    dt: float = 0.01,
    length: float = 20.0,
    stim_length: float = 2.5,
    stim_amplitude: float = 50.0,
    segment: float = 5.0,
    threshold: float = -50.0,
    t_end: float = 200.0,
    compile: bool = False,
    device=None,
    diffusion: str = "implicit",
) -> float:
    """CV (m/s) of a plane wave in a cable of ``length`` mm at conductivity ``sigma`` (S/m),
    measured across the ``segment`` mm in the middle."""
    grid = VoxelGrid.cable(length, dx, name=f"cable@{dx}")
    stim = box(grid, (0, -1, -1), (stim_length, 1e3, 1e3), start=0.0, duration=2.0, amplitude=stim_amplitude)
    solver = MonodomainSolver(
        grid,
        cell_model,
        Conductivity.isotropic(sigma),
        [stim],
        dt=dt,
        threshold=threshold,
        compile=compile,
        device=device,
        diffusion=diffusion,
    )
    res = solver.run(t_end, stop_when_activated=True)
    x = grid.centres[:, 0]
    a = grid.nearest_cell([[length / 2 - segment / 2, dx / 2, dx / 2]])[0]
    b = grid.nearest_cell([[length / 2 + segment / 2, dx / 2, dx / 2]])[0]
    ta, tb = res.activation_times[a], res.activation_times[b]
    if not (np.isfinite(ta) and np.isfinite(tb)) or tb <= ta:
        return math.nan
    return float((x[b] - x[a]) / (tb - ta))


def _update(history: list[tuple[float, float]], target: float) -> float:
    """Next σ from (σ, CV) pairs: √-rule from the last, secant on √σ with the last two."""
    sig, cv = history[-1]
    if not np.isfinite(cv) or cv <= 0:
        return sig * 2.0
    guess = sig * (target / cv) ** 2
    good = [(s, c) for s, c in history if np.isfinite(c) and c > 0]
    if len(good) >= 2:
        (s0, c0), (s1, c1) = good[-2], good[-1]
        r0, r1 = math.sqrt(s0), math.sqrt(s1)
        if abs(c1 - c0) > 1e-9:
            r = r1 + (target - c1) * (r1 - r0) / (c1 - c0)
            if r > 0 and 0.25 * sig < r * r < 4.0 * sig:
                guess = r * r
    return float(min(max(guess, sig / 8.0), sig * 8.0))


@dataclass
class CalibrationResult:
    """Calibrated conductivities (S/m), the speeds they produce (m/s) and the iteration log."""

    cell_model: str
    dx: float
    dt: float
    target: dict
    conductivity: dict
    measured: dict
    iterations: int
    history: list = field(default_factory=list)
    purkinje_dx: float | None = None
    purkinje_model: str | None = None

    def to_toml(self) -> str:
        """The text of the result's TOML calibration file: sections ``[calibration]`` (model, dx mm, dt ms,
        iterations), ``[target]`` and ``[measured]`` (m/s) and ``[conductivity]`` (S/m).
        """
        lines = [
            "# Monodomain conductivities calibrated by `purkinfer calibrate` (finite volumes on cubes).",
            "# Conductivities in S/m (= mS/mm; MonoAlg3D's mS/um x 1000), speeds in m/s.",
            "[calibration]",
            f'cell_model = "{self.cell_model}"',
            f"dx_mm = {self.dx}",
            f"dt_ms = {self.dt}",
            f"iterations = {self.iterations}",
        ]
        if self.purkinje_dx is not None:
            lines += [f"purkinje_dx_mm = {self.purkinje_dx}", f'purkinje_cell_model = "{self.purkinje_model}"']
        lines += ["", "[target]"]
        lines += [f"{k} = {v:.6g}" for k, v in self.target.items()]
        lines += ["", "[conductivity]"]
        lines += [f"{k} = {v:.8g}" for k, v in self.conductivity.items()]
        lines += ["", "[measured]"]
        lines += [f"{k} = {v:.6g}" for k, v in self.measured.items()]
        return "\n".join(lines) + "\n"

    def write(self, path) -> Path:
        """Write :meth:`to_toml` to ``path`` (creating its folder); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_toml())
        return path


def _coarse(dx: float) -> float:
    return max(1.0, dx / 0.5) ** 1.5


def calibrate_slab(
    cell_model: CellModel,
    targets: dict[str, float],
    dx: float,
    dt: float = 0.01,
    tol: float = 0.01,
    max_iter: int = 12,
    initial: dict | None = None,
    log=None,
    **kwargs,
) -> tuple[Conductivity, dict, list]:
    """Tissue conductivities giving ``targets`` (m/s, keys fibre/sheet/normal) on the slab, to
    within ``tol`` m/s (default 1 cm/s). Returns (Conductivity, measured speeds, history)."""
    for k in AXES:
        if k not in targets or not (targets[k] > 0):
            raise ConfigError(
                f"{where('calibrate_slab', 'targets')}: expected a positive speed (m/s) for {k!r}, got {targets.get(k)}"
            )
    # First guess from CV ∝ √σ with TT06-like tissue: ~0.6 m/s at 0.13 S/m on fine grids; coarser
    # cubes slow the front (and block it below some σ, a run that costs the whole window), so the
    # guess grows with dx (~dx^1.5 fits dx 0.5-2 mm), erring high: a run that propagates stops early.
    sig = dict(initial) if initial else {k: 0.13 * (targets[k] / 0.6) ** 2 * _coarse(dx) for k in AXES}
    hist = {k: [] for k in AXES}
    log_rows = []
    # A front that has not crossed the slab in 4x the time the target speeds need never will (a
    # failed run otherwise simulates the whole default window).
    size = kwargs.get("size", (20.0, 7.0, 7.0))
    kwargs.setdefault("t_end", min(200.0, 40.0 + 4.0 * max(size[a] / targets[k] for a, k in enumerate(AXES))))
    for it in range(1, max_iter + 1):
        cond = Conductivity(sig["fibre"], sig["sheet"], sig["normal"])
        speeds = slab_speeds(cell_model, cond, dx, dt, **kwargs)
        log_rows.append({"iteration": it, **{f"sigma_{k}": sig[k] for k in AXES}, **{f"cv_{k}": speeds[k] for k in AXES}})
        if log:
            log(log_rows[-1])
        for k in AXES:
            hist[k].append((sig[k], speeds[k]))
        if all(np.isfinite(speeds[k]) and abs(speeds[k] - targets[k]) <= tol for k in AXES):
            return cond, speeds, log_rows
        sig = {k: (sig[k] if abs(speeds[k] - targets[k]) <= tol else _update(hist[k], targets[k])) for k in AXES}
    raise SimulationError(
        f"{where('calibrate_slab', 'targets')}: no convergence to within {tol} m/s in "
        f"{max_iter} slab simulations; last speeds {speeds}, conductivities {sig}"
    )


def calibrate_cable(
    cell_model: CellModel,
    target: float,
    dx: float,
    dt: float = 0.01,
    tol: float = 0.001,
    max_iter: int = 20,
    sigma0: float | None = None,
    log=None,
    **kwargs,
) -> tuple[float, float, list]:
    """Cable conductivity (S/m) giving ``target`` m/s to within ``tol`` (default 0.1 cm/s)."""
    if not (target > 0):
        raise ConfigError(f"{where('calibrate_cable', 'target')}: expected a positive speed (m/s), got {target}")
    sig = sigma0 or 0.13 * (target / 0.6) ** 2 * _coarse(dx)
    hist, rows = [], []
    kwargs.setdefault("t_end", min(200.0, 40.0 + 4.0 * kwargs.get("length", 20.0) / target))
    for it in range(1, max_iter + 1):
        cv = cable_speed(cell_model, sig, dx, dt, **kwargs)
        rows.append({"iteration": it, "sigma": sig, "cv": cv})
        if log:
            log(rows[-1])
        hist.append((sig, cv))
        if np.isfinite(cv) and abs(cv - target) <= tol:
            return sig, cv, rows
        sig = _update(hist, target)
    raise SimulationError(
        f"{where('calibrate_cable', 'target')}: no convergence to {target} ± {tol} m/s in "
        f"{max_iter} cable simulations (last σ={sig:.4g} S/m, CV={cv:.4g} m/s)"
    )


def calibrate_endo_factor(
    cell_model: CellModel,
    sigma_fibre: float,
    target: float,
    dx: float,
    dt: float = 0.01,
    tol: float = 0.01,
    max_iter: int = 20,
    log=None,
    **kwargs,
) -> tuple[float, float, list]:
    """Scaling factor k ≥ 1 of the tissue conductivities such that the fibre-direction speed of
    σ_f·k equals ``target`` m/s (to ``tol``), by bracketing and bisection on k (cable runs)."""
    if not (target > 0):
        raise ConfigError(f"{where('calibrate_endo_factor', 'target')}: expected a positive speed, got {target}")
    rows = []

    def cv_of(k):
        cv = cable_speed(cell_model, sigma_fibre * k, dx, dt, **kwargs)
        rows.append({"factor": k, "cv": cv})
        if log:
            log(rows[-1])
        return cv

    cv1 = cv_of(1.0)
    if np.isfinite(cv1) and abs(cv1 - target) <= tol:
        return 1.0, cv1, rows
    guess = (target / cv1) ** 2 if np.isfinite(cv1) and cv1 > 0 else 4.0
    lo, hi = (1.0, None) if not np.isfinite(cv1) or cv1 < target else (None, 1.0)
    k = guess
    for _ in range(max_iter):
        cv = cv_of(k)
        if np.isfinite(cv) and abs(cv - target) <= tol:
            return k, cv, rows
        if np.isfinite(cv) and cv < target:
            lo = k
        else:
            hi = k
        if lo is None:
            k = hi / 2.0
        elif hi is None:
            k = lo * max(2.0, (target / cv) ** 2 if np.isfinite(cv) and cv > 0 else 2.0)
        else:
            k = 0.5 * (lo + hi)
    raise SimulationError(f"{where('calibrate_endo_factor', 'target')}: no factor reached {target} ± {tol} m/s")


def calibrate(
    cell_model: str,
    speeds: dict[str, float],
    dx: float,
    dt: float = 0.01,
    purkinje_dx: float = 0.1,
    purkinje_model: str | None = None,
    compile: bool = False,
    log=None,
) -> CalibrationResult:
    """Full calibration: tissue (fibre/sheet/normal on the slab), optional ``endocardial`` factor,
    optional ``purkinje`` cable. ``speeds`` in m/s with keys among fibre, sheet, normal,
    endocardial, purkinje."""
    unknown = set(speeds) - {*AXES, "endocardial", "purkinje"}
    if unknown:
        raise ConfigError(
            f"{where('calibrate', 'speeds')}: unknown keys {sorted(unknown)}; expected "
            f"fibre, sheet, normal, endocardial, purkinje"
        )
    given = [k for k in AXES if k in speeds]
    if given and len(given) != 3 or ("endocardial" in speeds and not given):
        raise ConfigError(
            f"{where('calibrate', 'speeds')}: tissue calibration needs all of fibre, sheet and "
            f"normal (the endocardial factor scales them); got {sorted(speeds)}"
        )
    model = get_cell_model(cell_model)
    conductivity, measured, history = {}, {}, []
    iterations = 0
    if any(k in speeds for k in AXES):
        cond, meas, rows = calibrate_slab(model, {k: speeds[k] for k in AXES}, dx, dt, log=log, compile=compile)
        conductivity.update({k: getattr(cond, k) for k in AXES})
        measured.update(meas)
        history += [{"stage": "slab", **r} for r in rows]
        iterations += len(rows)
        if "endocardial" in speeds:
            k, cv, rows = calibrate_endo_factor(model, cond.fibre, speeds["endocardial"], dx, dt, log=log, compile=compile)
            conductivity["endo_factor"] = k
            measured["endocardial"] = cv
            history += [{"stage": "endocardial", **r} for r in rows]
            iterations += len(rows)
    if "purkinje" in speeds:
        pk_model = get_cell_model(purkinje_model) if purkinje_model else model
        sig, cv, rows = calibrate_cable(pk_model, speeds["purkinje"], purkinje_dx, dt, length=20.0, log=log, compile=compile)
        conductivity["purkinje"] = sig
        measured["purkinje"] = cv
        history += [{"stage": "purkinje", **r} for r in rows]
        iterations += len(rows)
    pk = "purkinje" in speeds
    return CalibrationResult(
        cell_model,
        dx,
        dt,
        dict(speeds),
        conductivity,
        measured,
        iterations,
        history,
        purkinje_dx=purkinje_dx if pk else None,
        purkinje_model=(purkinje_model or cell_model) if pk else None,
    )


#: The paper's Control-1 conductivities (Table A1; MonoAlg3D's mS/µm × 1000 = S/m), calibrated
#: with ToR-ORd at 0.5 mm to 0.65 / 0.53 / 0.48 m/s along fibre / sheet / normal.
PAPER_CONTROL1 = Conductivity(0.310, 0.245, 0.205)


@dataclass
class PMJDelayResult:
    """One cable-into-slab run.

    Attributes:
        delay_ms: anterograde (mean linked tissue − Purkinje arrival) or retrograde (terminal −
            first linked tissue cell) delay, ms; None when ``blocked`` or when the front never
            reached the junction.
        blocked: the Purkinje side fired and the linked tissue did not (anterograde block), or
            the tissue fired and the terminal did not (retrograde block).
        direction: 'anterograde' or 'retrograde' (what was stimulated).
        purkinje_lat, upstream_lat, tissue_lat: ms (nan where not activated).
        r_pmj, n_pmj, wall_s: the junction's resistance (kΩ) and linked tissue cells; the run's wall time (s).
    """

    delay_ms: float | None
    blocked: bool
    direction: str
    purkinje_lat: float
    upstream_lat: float
    tissue_lat: float
    r_pmj: float
    n_pmj: int
    wall_s: float = 0.0


def pmj_delay(
    r_pmj: float = 500.0,
    n_pmj: int = 60,
    direction: str = "anterograde",
    tissue_model: str | CellModel = "tor_ord:endo",
    purkinje_model: str | CellModel = "trovato",
    conductivity: Conductivity | None = None,
    purkinje_sigma: float | None = None,
    dx: float = 0.5,
    purkinje_dx: float = 0.1,
    purkinje_area: float | None = None,
    slab=(6.0, 6.0, 3.0),
    cable_length: float = 10.0,
    endo_layer: int = 0,
    transitional: bool = False,
    pmj_current: str = "monoalg3d",
    coupling: str = "explicit",
    dt: float = 0.01,
    threshold: float = -40.0,
    t_end: float = 40.0,
    compile: bool = False,
    device=None,
) -> PMJDelayResult:
    """PMJ delay of one junction (ms) on the cable + slab set-up.

    Anterograde: the cable's first 25 elements get the paper's His pulse (40 µA/µF, 4 ms).
    Retrograde: the slab's bottom layer gets 50 µA/µF for 2 ms. The defaults are the paper's
    set-up: ToR-ORd endo tissue with the paper's Control-1 conductivities (:data:`PAPER_CONTROL1`,
    S/m) at 0.5 mm, a Trovato cable at its shipped 2 m/s calibration (``purkinje_sigma`` S/m);
    ``purkinje_area`` (mm², default ``purkinje_dx²``) is the cable's cross-section. The delay is a
    steep function of the tissue load: at these R_PMJ, N_PMJ it shortens with smaller cubes (the
    60 cells hold less charge) and grows to block as the tissue around the junction conducts more.
    Lengths mm; the cable runs along −z and ends 0.1 mm above the top face's centre.
    ``endo_layer``: the slab's top ``endo_layer`` cube layers are its fast endocardial layer, where
    ``conductivity.endo_factor`` applies (as beneath the junctions of a heart; 0 = none).
    ``transitional``: the junction's linked cells are normal myocardium (taken out of the fast
    layer; :func:`~purkinfer.monodomain.coupled.transitional_patches`), the transitional cells
    between a Purkinje fibre and the fast layer it feeds.
    ``blocked``: anterograde — the stimulated cable fired and the linked tissue never did (whether
    the front died in the loaded end of the cable or at the junction); retrograde — the slab fired
    and the terminal never did.
    """
    from .coupled import CoupledSolver, link_pmjs, transitional_patches
    from .purkinje import PurkinjeDomain
    from .stimuli import Stimulus

    if direction not in ("anterograde", "retrograde"):
        raise ConfigError(f"{where('pmj_delay', 'direction')}: expected 'anterograde' or 'retrograde', got {direction!r}")
    if not (cable_length > 2.5 + purkinje_dx):
        raise ConfigError(f"{where('pmj_delay', 'cable_length')}: expected > 2.6 mm (2.5 mm are stimulated)")
    tm = get_cell_model(tissue_model) if isinstance(tissue_model, str) else tissue_model
    pm = get_cell_model(purkinje_model) if isinstance(purkinje_model, str) else purkinje_model
    sigma = conductivity or PAPER_CONTROL1
    grid = VoxelGrid.box(slab, dx, name=f"PMJ slab@{dx}")
    if not (isinstance(endo_layer, int) and 0 <= endo_layer <= grid.shape[2]):
        raise ConfigError(f"{where('pmj_delay', 'endo_layer')}: expected 0…{grid.shape[2]} cube layers, got {endo_layer!r}")
    top = grid.shape[2] * dx
    cx, cy = grid.shape[0] * dx / 2, grid.shape[1] * dx / 2
    cable = PurkinjeDomain.cable(
        (cx, cy, top + cable_length), (cx, cy, top + 0.1), dx=purkinje_dx, sigma=purkinje_sigma, area=purkinje_area
    )
    links = link_pmjs(cable, grid, r_pmj, n_pmj)
    if endo_layer:
        grid = replace(grid, endocardium=grid.ijk[:, 2] >= grid.shape[2] - endo_layer)
        if transitional:
            grid = transitional_patches(grid, links)
    if direction == "anterograde":
        pk_stim = [Stimulus(np.arange(min(25, cable.n_elements - 2)), 0.0, 4.0, 40.0, "his")]
        t_stim = []
    else:
        pk_stim = []
        t_stim = [box(grid, (-1, -1, -1), (1e3, 1e3, 0.99 * dx), 0.0, 2.0, 50.0, name="slab bottom")]
    solver = CoupledSolver(
        grid,
        tm,
        sigma,
        cable,
        pm,
        links=links,
        stimuli=t_stim,
        purkinje_stimuli=pk_stim,
        dt=dt,
        threshold=threshold,
        pmj_current=pmj_current,
        coupling=coupling,
        compile=compile,
        device=device,
    )
    res = solver.run(t_end, stop_when_activated=True)
    d = res.pmj_delays()
    pk, up, tis = float(d["purkinje_lat"][0]), float(d["upstream_lat"][0]), float(d["tissue_lat"][0])
    if direction == "anterograde":
        fired = bool(np.isfinite(res.purkinje_activation[pk_stim[0].cells]).all())
        blocked = bool(fired and not np.isfinite(tis))
        ok = bool(d["direction"][0] == "anterograde" and np.isfinite(tis))
    else:
        blocked = bool(np.isfinite(tis) and not np.isfinite(pk))
        ok = bool(d["direction"][0] == "retrograde" and np.isfinite(pk) and np.isfinite(tis))
    delay = float(d["delay"][0]) if ok else None
    return PMJDelayResult(delay, blocked, direction, pk, up, tis, float(r_pmj), int(n_pmj), res.wall_s)


def calibrate_pmj_resistance(
    target_ms: float,
    n_pmj: int = 60,
    r_low: float = 100.0,
    r_high: float = 10000.0,
    tol_ms: float = 0.25,
    max_iter: int = 12,
    log=None,
    block_margin: float | None = None,
    **kwargs,
) -> tuple[float, PMJDelayResult, list]:
    """R_PMJ (kΩ) whose anterograde :func:`pmj_delay` is ``target_ms`` ± ``tol_ms``, by bisection
    on log R in [``r_low``, ``r_high``]. A junction whose terminal fired and whose tissue did not
    counts as "R too high"; one so tightly coupled that the tissue's load stops the front in the
    cable (sink block), or that its tissue fires with the loaded terminal before the branch's
    front arrives (no anterograde delay), as "R too low". An ``r_low`` at which the coupling is
    unstable at this ``dt`` is doubled until it is stable.

    ``block_margin`` (0–1): also locate the block threshold (the largest R that crosses, to 5 %)
    and return at most ``block_margin`` × it — near block the delay is steep in R and a junction
    whose surroundings load it a little more than the slab's blocks — or that R when the target
    lies beyond block. Without it, a target outside what the bracket gives raises SimulationError.
    Returns (R, result at R, [(R, delay or None, blocked)...])."""
    from .coupled import UnstableCouplingError

    if not (target_ms > 0):
        raise ConfigError(f"{where('calibrate_pmj_resistance', 'target_ms')}: expected a positive delay (ms)")
    if block_margin is not None and not (0 < block_margin <= 1):
        raise ConfigError(f"{where('calibrate_pmj_resistance', 'block_margin')}: expected 0 < margin <= 1")
    results = {}  # R -> PMJDelayResult, in the order run

    def rows():
        return [(r, x.delay_ms, x.blocked) for r, x in results.items()]

    def run(r):
        res = pmj_delay(r, n_pmj, **kwargs)
        results[r] = res
        if log:
            log({"r_pmj": r, "delay_ms": res.delay_ms, "blocked": res.blocked})
        return res

    def too_high(res):
        if res.delay_ms is not None:
            return res.delay_ms > target_ms
        if not np.isfinite(res.purkinje_lat):  # the front died in the cable's loaded end: sink block
            return False
        return res.blocked or not np.isfinite(res.tissue_lat)  # else: all linked cells fired at once

    def hit(res):
        return res.delay_ms is not None and abs(res.delay_ms - target_ms) <= tol_ms

    lo, hi = float(r_low), float(r_high)
    while True:  # an R whose explicit PMJ current is unstable at this dt cannot be run: raise r_low past it
        try:
            res = run(lo)
            break
        except UnstableCouplingError:
            if 2 * lo >= hi:
                raise
            if log:
                log({"r_pmj": lo, "unstable": True})
            lo *= 2
    if not hit(res) and too_high(res):
        raise SimulationError(
            f"{where('calibrate_pmj_resistance', 'r_low')}: R={lo:g} kΩ already gives "
            f"{'block' if res.delay_ms is None else f'{res.delay_ms:.3g} ms'}, "
            f"above the target {target_ms} ms; "
            + (
                "lower r_low"
                if lo == float(r_low)
                else f"R below it is unstable at this dt ({kwargs.get('dt', 0.01)} ms): use a smaller dt"
            )
        )
    found = lo if hit(res) else None
    for _ in range(max_iter):
        if found is not None:
            break
        mid = math.sqrt(lo * hi)
        res = run(mid)
        if hit(res):
            found = mid
        elif too_high(res):
            hi = mid
        else:
            lo = mid
    if block_margin is None:
        if found is not None:
            return found, results[found], rows()
    elif any(x.delay_ms is not None for x in results.values()):
        cap = block_margin * _block_threshold(results, float(r_high), run, too_high)
        if found is not None and found <= cap:
            return found, results[found], rows()
        if math.isfinite(cap) and run(cap).delay_ms is not None:
            return cap, results[cap], rows()
    longest = max((x.delay_ms for x in results.values() if x.delay_ms is not None), default=None)
    raise SimulationError(
        f"{where('calibrate_pmj_resistance', 'target_ms')}: no R in [{r_low:g}, {r_high:g}] kΩ "
        f"gives {target_ms} ± {tol_ms} ms (longest delay before block "
        f"{longest if longest is None else round(longest, 3)} ms, between {lo:.4g} and "
        f"{hi:.4g} kΩ); N_PMJ={n_pmj}"
    )


def _block_threshold(results: dict, r_high: float, run, too_high) -> float:
    """The largest R (kΩ, to 5 %) that still crosses, from the runs so far (``results``: R ->
    PMJDelayResult, at least one crossing) and more ``run`` calls; inf when ``r_high`` crosses."""
    a = max(r for r, x in results.items() if x.delay_ms is not None)
    b = min((r for r, x in results.items() if r > a and x.delay_ms is None and too_high(x)), default=None)
    if b is None:
        if a >= r_high:
            return math.inf
        x = run(r_high)
        if x.delay_ms is not None or not too_high(x):
            return math.inf
        b = r_high
    while b / a > 1.05:
        mid = math.sqrt(a * b)
        if run(mid).delay_ms is not None:
            a = mid
        else:
            b = mid
    return a


__all__ = [
    "PAPER_CONTROL1",
    "TISSUE_CALIBRATION",
    "CalibrationResult",
    "PMJDelayResult",
    "cable_speed",
    "calibrate",
    "calibrate_cable",
    "calibrate_endo_factor",
    "calibrate_pmj_resistance",
    "calibrate_slab",
    "load_calibration",
    "pmj_delay",
    "slab_speeds",
]
