"""The twin's calibrations, cached by their inputs: the tissue and Purkinje conductivities for
the particle's speeds (paper appendix 8.3), the transmural factor beneath the fast layer, and the
PMJ resistance per endocardial factor.

The cache folder is ``$PURKINFER_CACHE/calibrations``, else ``$XDG_CACHE_HOME/purkinfer`` or
``~/.cache/purkinfer`` (+ ``/calibrations``), or a given folder (:func:`cache_folder`). The
conductivities are one TOML per (cell models, ``dx``, ``dt``, ``purkinje_dx``, speeds); the
transmural factor and each PMJ calibration are JSON files beside it, named after that TOML.
Units: conductivities S/m, speeds mm/ms (= m/s), R_PMJ kΩ, times ms, lengths mm.

Every entry records the inputs it was computed for and a sha256 checksum (:func:`entry_checksum`)
over them and its result. An entry is used only when it parses, its inputs equal the ones asked
for and its checksum matches; any other entry (truncated, edited, copied from another key, or
written without inputs and checksum) is reported on stderr with the reason, recomputed and
rewritten atomically. The TOML keeps the calibration tables :func:`~purkinfer.monodomain.calibration.load_calibration`
reads, between a ``[cache]`` table (``inputs``: JSON) at its head and a ``[checksum]`` table
(``sha256``) at its end, so an entry cut short anywhere lacks its checksum or does not parse; a
JSON entry is ``{"inputs", "result", "sha256"}``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path

from ...config import tomllib
from ...threads import thread_limits
from ..outputs import json_safe, write_json, write_text
from .options import PMJ_BLOCK_MARGIN, PMJ_DELAY_TOL_MS, TwinOptions, calibration_cell_model

#: Why a cache entry is not used (the first words of its stderr report).
UNREADABLE = "unreadable"
INPUTS_DIFFER = "inputs differ"
CHECKSUM_MISMATCH = "checksum mismatch"
UNVERIFIABLE = "unverifiable (records no inputs and checksum)"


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


# ---------------------------------------------------------------------- verified entries
def _canonical(data) -> str:
    """``data`` as canonical JSON (:func:`~purkinfer.pipeline.outputs.json_safe`, sorted keys, no spaces)."""
    return json.dumps(json_safe(data), sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def entry_checksum(result: dict, inputs: dict) -> str:
    """The sha256 (hex) of a cache entry: over the canonical JSON of ``{"inputs", "result"}``."""
    return hashlib.sha256(_canonical({"inputs": inputs, "result": result}).encode()).hexdigest()


def _verified(result, recorded, checksum, inputs) -> tuple[dict | None, str | None]:
    if _canonical(recorded) != _canonical(inputs):
        return None, INPUTS_DIFFER
    if checksum != entry_checksum(result, recorded):
        return None, CHECKSUM_MISMATCH
    return result, None


def _read_json_entry(path: Path, inputs: dict) -> tuple[dict | None, str | None]:
    """(result, None) for a verified JSON entry ``{"inputs", "result", "sha256"}`` computed for
    ``inputs``, else (None, why it is not used)."""
    try:
        entry = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return None, f"{UNREADABLE} ({exc})"
    if not isinstance(entry, dict):
        return None, f"{UNREADABLE} (not a JSON object)"
    if "inputs" not in entry and "sha256" not in entry:
        return None, UNVERIFIABLE
    if not isinstance(entry.get("result"), dict) or not isinstance(entry.get("sha256"), str) or "inputs" not in entry:
        return None, f"{UNREADABLE} (expected the fields inputs, result and sha256)"
    return _verified(entry["result"], entry["inputs"], entry["sha256"], inputs)


def _write_json_entry(path: Path, result: dict, inputs: dict) -> None:
    write_json(path, {"inputs": inputs, "result": result, "sha256": entry_checksum(result, inputs)}, indent=None)


def _read_toml_entry(path: Path, inputs: dict) -> tuple[dict | None, str | None]:
    """(calibration tables, None) for a verified TOML entry computed for ``inputs``, else (None,
    why it is not used)."""
    try:
        tables = tomllib.loads(path.read_text())
    except (OSError, ValueError) as exc:  # TOMLDecodeError and UnicodeDecodeError are ValueErrors
        return None, f"{UNREADABLE} ({exc})"
    head, seal = tables.pop("cache", None), tables.pop("checksum", None)
    if not all(isinstance(tables.get(t), dict) for t in ("calibration", "conductivity")):
        return None, f"{UNREADABLE} (expected the tables [calibration] and [conductivity])"
    if head is None and seal is None:
        return None, UNVERIFIABLE
    try:
        recorded, checksum = json.loads(head["inputs"]), seal["sha256"]
    except (TypeError, KeyError, ValueError):
        return None, f"{UNREADABLE} (expected [cache] inputs and [checksum] sha256)"
    return _verified(tables, recorded, checksum, inputs)


def _toml_entry(text: str, inputs: dict) -> tuple[str, dict]:
    """The TOML cache entry of the calibration TOML ``text`` (tables only, no top-level keys)
    computed for ``inputs``, and its tables as they read back."""
    tables = tomllib.loads(text)
    head = (
        "# A calibration cache entry: [cache] holds the inputs it was computed for (JSON), [checksum] the\n"
        "# sha256 of the canonical JSON of those inputs and the tables between them.\n"
        f"[cache]\ninputs = {json.dumps(_canonical(inputs), ensure_ascii=False)}\n\n"
    )
    return f'{head}{text}\n[checksum]\nsha256 = "{entry_checksum(tables, inputs)}"\n', tables


def _reusable(path: Path, inputs: dict, read) -> dict | None:
    """The verified entry at ``path`` for ``inputs`` (``read``: :func:`_read_json_entry` or
    :func:`_read_toml_entry`), or None: no file, or one reported on stderr as not used."""
    if not path.is_file():
        return None
    result, why = read(path, inputs)
    if why is not None:
        print(f"purkinfer twin: calibration cache {path}: {why}; recomputing it", file=sys.stderr)
    return result


# ---------------------------------------------------------------------- calibrations
def conductivity_calibration(options: TwinOptions, speeds: dict, cache: Path) -> dict:
    """The conductivities (S/m; ``endo_factor``; ``purkinje``) that give ``speeds`` (mm/ms:
    ``fibre``, ``sheet``, ``normal``, ``endocardial`` and, for a network, ``purkinje``) on the
    calibration slab (:func:`purkinfer.monodomain.calibration.calibrate`), read from ``cache``
    when it holds a verified entry of this calibration, else computed and written there. The key
    (the entry's inputs): cell and Purkinje models, ``dx``, ``dt``, ``purkinje_dx`` and the speeds
    to 5 decimals. Returns ``{"conductivity", "measured", "target", "cached", "path",
    "iterations", "wall_time_s"}``."""
    from ...monodomain.calibration import calibrate

    o = options
    model = calibration_cell_model(o)
    key = {
        "cell_model": model,
        "purkinje_model": o.purkinje_model,
        "dx": o.dx,
        "dt": o.dt,
        "purkinje_dx": o.purkinje_dx,
        "speeds": {k: round(float(v), 5) for k, v in sorted(speeds.items())},
    }
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    path = Path(cache) / f"{model.replace(':', '-')}_dx{o.dx}_dt{o.dt}_{digest}.toml"
    data = _reusable(path, key, _read_toml_entry)
    cached = data is not None
    if not cached:
        t0 = time.perf_counter()
        with thread_limits(o.threads):
            res = calibrate(model, speeds, o.dx, o.dt, purkinje_dx=o.purkinje_dx, purkinje_model=o.purkinje_model)
        text, data = _toml_entry(res.to_toml(), key)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, text)
        calibration_s = time.perf_counter() - t0
    return {
        "conductivity": dict(data["conductivity"]),
        "measured": dict(data.get("measured", {})),
        "target": dict(data.get("target", {})),
        "cached": cached,
        "path": str(path),
        "iterations": int(data["calibration"].get("iterations", 0)),
        "wall_time_s": 0.0 if cached else calibration_s,
    }


def transmural_calibration(options: TwinOptions, speeds: dict, axis: str, conductivity: dict, path: Path) -> dict:
    """The factor on the transmural conductivity (``axis``: ``"sheet"`` or ``"normal"``) beneath
    the fast layer (``TwinOptions.transmural_calibration``;
    :func:`~purkinfer.monodomain.layer_calibration.calibrate_transmural`) for the particle's
    ``speeds`` (mm/ms, by axis name) over the calibrated ``conductivity`` (S/m), cached beside the
    conductivities' TOML ``path`` (inputs: the calibration's arguments): ``{"axis", "scale",
    "slope", "target_slope", "layer_speed", "runs", "calibrated", "wall_time_s", "cached"}``
    (slopes ms/mm, speed m/s); scale 1 (and ``calibrated`` False) when switched off."""
    from ...monodomain import Conductivity, get_cell_model
    from ...monodomain.layer_calibration import calibrate_transmural

    o = options
    if not o.transmural_calibration:
        return {"axis": axis, "scale": 1.0, "calibrated": False}
    layer = o.endo_layer_cubes
    side = Path(path).with_suffix(f".transmural_{axis}_{layer}cubes.json")
    c = conductivity
    tissue = {"fibre": c["fibre"], "sheet": c["sheet"], "normal": c["normal"], "endo_factor": c.get("endo_factor", 1.0)}
    args = {
        "fibre_speed": speeds["fibre"],
        "transmural_speed": speeds[axis],
        "dx": o.dx,
        "dt": o.dt,
        "layer_mm": layer * o.dx,
        "axis": axis,
    }
    inputs = {"cell_model": calibration_cell_model(o), "conductivity": tissue, **args}
    found = _reusable(side, inputs, _read_json_entry)
    if found is not None:
        return {**found, "cached": True}
    sigma = Conductivity(**tissue, endo_isotropic=True)
    t0 = time.perf_counter()
    with thread_limits(o.threads):
        scale, measured, rows = calibrate_transmural(get_cell_model(inputs["cell_model"]), sigma, **args)
    out = {
        "axis": axis,
        "scale": scale,
        **measured,
        "runs": len(rows),
        "calibrated": True,
        "wall_time_s": time.perf_counter() - t0,
    }
    _write_json_entry(side, out, inputs)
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
    beside the conductivities' TOML ``path`` (inputs: the calibration's arguments). Returns
    ``{"r_pmj", "n_pmj", "delay_ms", "endo_factor", "target_met", "cached"}``."""
    from ...monodomain import Conductivity
    from ...monodomain.calibration import calibrate_pmj_resistance

    o = options
    layer = o.endo_layer_cubes
    slab = (max(6.0, 4 * o.dx),) * 2 + (max(3.0, (layer + 3) * o.dx),)
    side = Path(path).with_suffix(
        f".pmj{n_pmj}_{o.pmj_delay_ms:g}ms_{o.cell_model.replace(':', '-')}_layer{layer}"
        f"{'_transitional' if o.pmj_transitional else ''}_k{factor:.6g}.json"
    )
    c = conductivity
    tissue = {"fibre": c["fibre"], "sheet": c["sheet"], "normal": c["normal"], "endo_factor": factor}
    args = {
        "target_ms": o.pmj_delay_ms,
        "n_pmj": n_pmj,
        "r_low": 1.0,
        "r_high": 5000.0,
        "tol_ms": PMJ_DELAY_TOL_MS,
        "tissue_model": calibration_cell_model(o),
        "purkinje_model": o.purkinje_model,
        "purkinje_sigma": c["purkinje"],
        "dx": o.dx,
        "purkinje_dx": o.purkinje_dx,
        "slab": slab,
        "endo_layer": layer,
        "coupling": "semi-implicit",
        "dt": o.dt,
        "t_end": 60.0,
        "block_margin": PMJ_BLOCK_MARGIN,
    }
    if o.pmj_transitional:  # only then an input: entries of junctions into the layer keep their inputs
        args["transitional"] = True
    inputs = {"conductivity": tissue, **args}
    found = _reusable(side, inputs, _read_json_entry)
    if found is not None:
        return {**found, "cached": True}
    sigma = Conductivity(**tissue, endo_isotropic=True)
    with thread_limits(o.threads):
        r, res, _ = calibrate_pmj_resistance(conductivity=sigma, **args)
    out = {
        "r_pmj": float(r),
        "n_pmj": int(n_pmj),
        "delay_ms": float(res.delay_ms),
        "endo_factor": factor,
        "target_met": abs(res.delay_ms - o.pmj_delay_ms) <= PMJ_DELAY_TOL_MS,
    }
    _write_json_entry(side, out, inputs)
    return {**out, "cached": False}


__all__ = [
    "CHECKSUM_MISMATCH",
    "INPUTS_DIFFER",
    "UNREADABLE",
    "UNVERIFIABLE",
    "cache_folder",
    "conductivity_calibration",
    "entry_checksum",
    "pmj_calibration",
    "transmural_calibration",
    "with_transmural_factor",
]
