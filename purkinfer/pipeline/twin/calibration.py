"""The twin's calibrations, cached by their inputs: the tissue and Purkinje conductivities for
the particle's speeds (paper appendix 8.3), the transmural factor beneath the fast layer, and the
PMJ resistance per endocardial factor.

The cache folder is ``$PURKINFER_CACHE/calibrations``, else ``$XDG_CACHE_HOME/purkinfer`` or
``~/.cache/purkinfer`` (+ ``/calibrations``), or a given folder (:func:`cache_folder`). The
conductivities are one TOML per (cell models, ``dx``, ``dt``, ``purkinje_dx``, speeds); the
transmural factor and each PMJ calibration are JSON files beside it, named after that TOML.
Units: conductivities S/m, speeds mm/ms (= m/s), R_PMJ kΩ, times ms, lengths mm.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from ...threads import thread_limits
from ..outputs import write_json, write_text
from .options import PMJ_BLOCK_MARGIN, PMJ_DELAY_TOL_MS, TwinOptions, calibration_cell_model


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


def conductivity_calibration(options: TwinOptions, speeds: dict, cache: Path) -> dict:
    """The conductivities (S/m; ``endo_factor``; ``purkinje``) that give ``speeds`` (mm/ms:
    ``fibre``, ``sheet``, ``normal``, ``endocardial`` and, for a network, ``purkinje``) on the
    calibration slab (:func:`purkinfer.monodomain.calibration.calibrate`), read from ``cache``
    when it holds this calibration, else computed and written there. Returns ``{"conductivity",
    "measured", "target", "cached", "path", "iterations", "wall_time_s"}``."""
    from ...monodomain.calibration import calibrate, load_calibration

    o = options
    model = calibration_cell_model(o)
    key = {"cell_model": model, "purkinje_model": o.purkinje_model, "dx": o.dx, "dt": o.dt,
           "purkinje_dx": o.purkinje_dx, "speeds": {k: round(float(v), 5) for k, v in sorted(speeds.items())}}
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache) / f"{model.replace(':', '-')}_dx{o.dx}_dt{o.dt}_{digest}.toml"
    cached = path.is_file()
    if not cached:
        t0 = time.perf_counter()
        with thread_limits(o.threads):
            res = calibrate(model, speeds, o.dx, o.dt, purkinje_dx=o.purkinje_dx, purkinje_model=o.purkinje_model)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, res.to_toml())
        calibration_s = time.perf_counter() - t0
    data = load_calibration(path)
    return {"conductivity": dict(data["conductivity_table"]), "measured": dict(data.get("measured", {})),
            "target": dict(data.get("target", {})), "cached": cached, "path": str(path),
            "iterations": int(data["calibration"].get("iterations", 0)),
            "wall_time_s": 0.0 if cached else calibration_s}


def transmural_calibration(options: TwinOptions, speeds: dict, axis: str, conductivity: dict, path: Path) -> dict:
    """The factor on the transmural conductivity (``axis``: ``"sheet"`` or ``"normal"``) beneath
    the fast layer (``TwinOptions.transmural_calibration``;
    :func:`~purkinfer.monodomain.layer_calibration.calibrate_transmural`) for the particle's
    ``speeds`` (mm/ms, by axis name) over the calibrated ``conductivity`` (S/m), cached beside the
    conductivities' TOML ``path``: ``{"axis", "scale", "slope", "target_slope", "layer_speed",
    "runs", "calibrated", "wall_time_s", "cached"}`` (slopes ms/mm, speed m/s); scale 1 (and
    ``calibrated`` False) when switched off."""
    from ...monodomain import Conductivity, get_cell_model
    from ...monodomain.layer_calibration import calibrate_transmural

    o = options
    if not o.transmural_calibration:
        return {"axis": axis, "scale": 1.0, "calibrated": False}
    layer = o.endo_layer_cubes
    side = Path(path).with_suffix(f".transmural_{axis}_{layer}cubes.json")
    if side.is_file():
        return {**json.loads(side.read_text()), "cached": True}
    c = conductivity
    sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], c.get("endo_factor", 1.0), endo_isotropic=True)
    t0 = time.perf_counter()
    with thread_limits(o.threads):
        scale, measured, rows = calibrate_transmural(get_cell_model(calibration_cell_model(o)), sigma, speeds["fibre"],
                                                     speeds[axis], o.dx, o.dt, layer * o.dx, axis=axis)
    out = {"axis": axis, "scale": scale, **measured, "runs": len(rows), "calibrated": True,
           "wall_time_s": time.perf_counter() - t0}
    write_json(side, out, indent=None)
    return {**out, "cached": False}


def with_transmural_factor(calibration: dict) -> dict:
    """S/m: the calibrated fibre / sheet / normal conductivities (and the rest of the table) with
    the transmural factor of ``calibration["transmural"]`` applied to its axis."""
    c, tm = dict(calibration["conductivity"]), calibration["transmural"]
    c[tm["axis"]] = c[tm["axis"]] * tm["scale"]
    return c


def pmj_calibration(options: TwinOptions, factor: float, n_pmj: int, conductivity: dict, path: Path) -> dict:
    """R_PMJ (kΩ) for junctions of ``n_pmj`` tissue cubes into a fast layer at endocardial factor
    ``factor``, calibrated (cable into slab,
    :func:`~purkinfer.monodomain.calibration.calibrate_pmj_resistance`) so that the anterograde
    delay is ``pmj_delay_ms``. The slab has the twin's fast layer under the junction: the layer's
    load moves both the delay and the block threshold, so each factor gets its own R. R stays at
    most :data:`PMJ_BLOCK_MARGIN` × the block threshold — on a heart the surroundings of a junction
    load it more or less than the slab's, and near the threshold the delay is steep and the
    junction fragile — so ``target_met`` is False where block comes before the target delay.
    ``conductivity``: the tissue's (S/m, transmural factor applied) with ``purkinje``. Cached
    beside the conductivities' TOML ``path``. Returns ``{"r_pmj", "n_pmj", "delay_ms",
    "endo_factor", "target_met", "cached"}``."""
    from ...monodomain import Conductivity
    from ...monodomain.calibration import calibrate_pmj_resistance

    o = options
    layer = o.endo_layer_cubes
    slab = (max(6.0, 4 * o.dx),) * 2 + (max(3.0, (layer + 3) * o.dx),)
    side = Path(path).with_suffix(f".pmj{n_pmj}_{o.pmj_delay_ms:g}ms_{o.cell_model.replace(':', '-')}"
                                  f"_layer{layer}_k{factor:.6g}.json")
    if side.is_file():
        return {**json.loads(side.read_text()), "cached": True}
    c = conductivity
    sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], factor, endo_isotropic=True)
    with thread_limits(o.threads):
        r, res, _ = calibrate_pmj_resistance(o.pmj_delay_ms, n_pmj, r_low=1.0, r_high=5000.0, tol_ms=PMJ_DELAY_TOL_MS,
                                             tissue_model=calibration_cell_model(o), purkinje_model=o.purkinje_model,
                                             conductivity=sigma, purkinje_sigma=c["purkinje"], dx=o.dx,
                                             purkinje_dx=o.purkinje_dx, slab=slab, endo_layer=layer,
                                             coupling="semi-implicit", dt=o.dt, t_end=60.0, block_margin=PMJ_BLOCK_MARGIN)
    out = {"r_pmj": float(r), "n_pmj": int(n_pmj), "delay_ms": float(res.delay_ms), "endo_factor": factor,
           "target_met": abs(res.delay_ms - o.pmj_delay_ms) <= PMJ_DELAY_TOL_MS}
    write_json(side, out, indent=None)
    return {**out, "cached": False}


__all__ = [
    "cache_folder",
    "conductivity_calibration",
    "pmj_calibration",
    "transmural_calibration",
    "with_transmural_factor",
]
