"""Transmural conduction beneath the fast endocardial layer: Eikonal vs monodomain, and its calibration.

Where a fast endocardial layer (speed v) runs ahead of the myocardium beneath it, the Eikonal's
front in the myocardium is a *head wave*: a plane front whose slowness along the layer is 1/v
(phase matching) and which satisfies the anisotropic Eikonal equation, so the activation time grows
with depth y below the layer at the slope

    dt/dy = sqrt(1 − (c_f / v)²) / c_t     (ms/mm; c_f along the fibre, i.e. the layer's direction
                                              of travel, c_t transmural, both plane-wave speeds)

(for v → ∞ this is 1 / c_t, the whole layer firing at once). The monodomain does not follow this:
the layer's electrotonic current depolarises the myocardium ahead of the Eikonal's front, and the
tissue beneath activates almost with the layer. On a 60 × 12 × 4 mm slab at 1 mm with
Bueno-Orovio cells, a two-cube layer at 1.11 mm/ms over tissue calibrated to 0.65 / 0.30 mm/ms
gives 1.46 ms/mm against the Eikonal's 2.72 ms/mm. A whole heart then activates its endocardium
later and its epicardium earlier than the Eikonal whose activation it translates, which costs
most of the QRS shape in V1–V3.

:func:`calibrate_transmural` therefore finds the factor s on the transmural conductivity for
which the monodomain's slope beneath the layer equals the Eikonal head-wave slope for the target
speeds. Plane transmural waves away from any layer become slower than c_t by about √s; the
calibration trades that for the regime that activates most of a heart.

Slab: fibre x, the transmural axis y, the remaining axis z; the layer is the cubes with
y < ``layer_mm`` (conducting as :class:`Conductivity` says: ``endo_factor``, ``endo_isotropic``);
the stimulus is the layer's first 2 mm along x; the slope is fitted to the activation times at
depths between ``layer_mm + dx`` and 1 mm before the far face, on columns at ``probes_mm`` along x
(where the head wave is steady). Units: S/m, m/s (= mm/ms), ms, mm.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..errors import ConfigError, SimulationError, where
from .cells import CellModel
from .grid import VoxelGrid
from .operators import Conductivity
from .solver import MonodomainSolver
from .stimuli import box

SLAB_MM = (60.0, 12.0, 4.0)
PROBES_MM = (40.0, 50.0)


def eikonal_head_wave_slope(layer_speed: float, fibre_speed: float, transmural_speed: float) -> float:
    """ms/mm: the Eikonal's activation-time slope with depth beneath a layer at ``layer_speed``
    (module docstring); nan when the layer is not faster than the fibre speed (no head wave)."""
    if not (layer_speed > fibre_speed > 0 and transmural_speed > 0):
        return math.nan
    return math.sqrt(1.0 - (fibre_speed / layer_speed) ** 2) / transmural_speed


def _slab(dx: float, layer_mm: float, axis: str, size) -> VoxelGrid:
    # y is the transmural axis: the sheet (fibre x, sheet y) or the normal (sheet z, normal = x × z = -y)
    sheet = (0.0, 1.0, 0.0) if axis == "sheet" else (0.0, 0.0, 1.0)
    grid = VoxelGrid.box(size, dx, fibre=(1.0, 0.0, 0.0), sheet=sheet, name=f"layered slab@{dx}")
    return replace(grid, endocardium=grid.centres[:, 1] < layer_mm)


def head_wave(
    cell_model: CellModel,
    sigma: Conductivity,
    dx: float,
    dt: float,
    layer_mm: float,
    axis: str = "sheet",
    size=SLAB_MM,
    probes_mm=PROBES_MM,
    threshold: float = -50.0,
    stim_amplitude: float = 50.0,
) -> dict:
    """The layered slab (module docstring) at conductivities ``sigma``; returns ``layer_speed``
    (m/s, along the layer between 10 mm and 10 mm before the far end) and ``slope`` (ms/mm,
    activation time against depth beneath the layer; nan where the tissue did not activate)."""
    if axis not in ("sheet", "normal"):
        raise ConfigError(f"{where('head_wave', 'axis')}: expected 'sheet' or 'normal', got {axis!r}")
    size = tuple(float(v) for v in size)
    if not (dx > 0 and 0 < layer_mm <= size[1] - 3 * dx and max(probes_mm) < size[0] - dx):
        raise ConfigError(
            f"{where('head_wave', 'layer_mm')}: a {layer_mm} mm layer with probes at {probes_mm} mm "
            f"does not fit a {size} mm slab at dx={dx} mm"
        )
    grid = _slab(dx, layer_mm, axis, size)
    stim = box(grid, (0.0, 0.0, -1.0), (2.0, layer_mm, 1e3), start=0.0, duration=2.0, amplitude=stim_amplitude)
    # the far corner of the tissue is reached by 2x the time a 0.2 m/s front needs, or never
    t_end = 40.0 + 2.0 * (size[0] + size[1]) / 0.2
    res = MonodomainSolver(grid, cell_model, sigma, [stim], dt=dt, threshold=threshold).run(t_end, stop_when_activated=True)
    at, c = res.activation_times, grid.centres
    mid_z = np.abs(c[:, 2] - (grid.shape[2] // 2 + 0.5) * dx) < 0.5 * dx
    along = grid.endocardium & mid_z & (c[:, 0] > 10.0) & (c[:, 0] < size[0] - 10.0)
    layer_speed = math.nan
    if along.sum() >= 2 and np.isfinite(at[along]).all():
        layer_speed = 1.0 / float(np.polyfit(c[along, 0], at[along], 1)[0])
    slopes = []
    for x in probes_mm:
        col = mid_z & (np.abs(c[:, 0] - x) < 0.5 * dx + 1e-9) & (c[:, 1] > layer_mm + dx) & (c[:, 1] < size[1] - 1.0)
        if col.sum() < 2 or not np.isfinite(at[col]).all():
            return {"layer_speed": layer_speed, "slope": math.nan}
        slopes.append(float(np.polyfit(c[col, 1], at[col], 1)[0]))
    return {"layer_speed": layer_speed, "slope": float(np.mean(slopes))}


def _scaled(sigma: Conductivity, axis: str, s: float) -> Conductivity:
    return sigma.with_(**{axis: getattr(sigma, axis) * s})


def calibrate_transmural(
    cell_model: CellModel,
    sigma: Conductivity,
    fibre_speed: float,
    transmural_speed: float,
    dx: float,
    dt: float,
    layer_mm: float,
    axis: str = "sheet",
    tol: float = 0.05,
    max_iter: int = 10,
    bounds=(0.1, 4.0),
    log=None,
    **kwargs,
) -> tuple[float, dict, list]:
    """Factor s on ``sigma``'s ``axis`` conductivity (the transmural one) such that the monodomain
    slope beneath the layer equals :func:`eikonal_head_wave_slope` of the target ``fibre_speed``
    and ``transmural_speed`` (m/s) at the layer speed the slab measures, within relative ``tol``.
    The slope falls as s grows; the search brackets with power-law steps and then takes secant
    steps in log–log, bisecting (geometrically) when a step leaves the bracket; a slab whose tissue
    does not activate counts as too slow. Returns (s, {"slope", "target_slope", "layer_speed"}, rows)."""
    rows: list[dict] = []

    def measure(s):
        out = head_wave(cell_model, _scaled(sigma, axis, s), dx, dt, layer_mm, axis=axis, **kwargs)
        target = eikonal_head_wave_slope(out["layer_speed"], fibre_speed, transmural_speed)
        rows.append({"scale": s, **out, "target_slope": target})
        if log:
            log(rows[-1])
        return out, target

    lo = hi = None  # s with a slope too steep (tissue too slow) / too shallow (too fast)
    s = 1.0
    for _ in range(max_iter):
        out, target = measure(s)
        if not math.isfinite(target):
            raise SimulationError(
                f"{where('calibrate_transmural', 'layer')}: the layer runs at "
                f"{out['layer_speed']:.3g} m/s, not faster than the fibre speed {fibre_speed:.3g} "
                "m/s: there is no head wave to calibrate"
            )
        slope = out["slope"]
        if math.isfinite(slope) and abs(slope / target - 1.0) <= tol:
            return s, {"slope": slope, "target_slope": target, "layer_speed": out["layer_speed"]}, rows
        if not math.isfinite(slope) or slope > target:
            lo = s
        else:
            hi = s
        good = [r for r in rows if math.isfinite(r["slope"])]
        if lo is not None and hi is not None and len(good) >= 2:
            a, b = good[-2], good[-1]
            la, lb = math.log(a["slope"] / a["target_slope"]), math.log(b["slope"] / b["target_slope"])
            nxt = (
                math.exp(math.log(b["scale"]) - lb * (math.log(b["scale"]) - math.log(a["scale"])) / (lb - la))
                if lb != la
                else math.nan
            )
            s = nxt if lo < nxt < hi else math.sqrt(lo * hi)
        elif math.isfinite(slope):
            s = s * (slope / target) ** 0.75  # about the slope's power law near the calibrated range
            s = min(max(s, 0.25 * (hi or s)), 4.0 * (lo or s))
        else:
            s = math.sqrt(lo * hi) if hi is not None else 2.0 * lo
        if not bounds[0] <= s <= bounds[1]:
            raise SimulationError(
                f"{where('calibrate_transmural', 'scale')}: the factor left {bounds} "
                f"(next {s:.3g}); last slope {slope:.3g} against {target:.3g} ms/mm"
            )
    raise SimulationError(
        f"{where('calibrate_transmural', 'scale')}: no factor within {tol:.0%} of the Eikonal "
        f"head-wave slope in {max_iter} slab runs (last s={rows[-1]['scale']:.3g}, slope "
        f"{rows[-1]['slope']:.3g} against {rows[-1]['target_slope']:.3g} ms/mm)"
    )
