"""The twin's calibration cache (``purkinfer.pipeline.twin.calibration``) cannot lie: an entry is
used only when it parses, was computed for the inputs asked for and its checksum matches; a
truncated, garbled, edited, foreign or unverifiable entry is reported on stderr with its reason,
recomputed and rewritten. The expensive calibrations are replaced by counting fakes whose results
are known functions of their inputs, so the cache's bookkeeping is all that runs."""

from __future__ import annotations

import json
import re
import shutil
from types import SimpleNamespace

import pytest

from purkinfer.monodomain.calibration import CalibrationResult, load_calibration
from purkinfer.pipeline.twin import TwinOptions
from purkinfer.pipeline.twin import calibration as cal

OPTIONS = TwinOptions(cell_model="ms", purkinje_model="ms", dx=2.0, dt=0.05, purkinje_dx=0.2, endo_layer_cubes=1)
#: mm/ms: two particles' speeds (two conductivity keys)
SPEEDS = {
    "a": {"fibre": 0.65, "sheet": 0.4, "normal": 0.3, "endocardial": 1.5, "purkinje": 2.0},
    "b": {"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endocardial": 1.5, "purkinje": 2.0},
}
#: S/m: the calibrated conductivities the transmural and PMJ calibrations start from
CONDUCTIVITY = {"fibre": 0.2, "sheet": 0.08, "normal": 0.05, "endo_factor": 4.0, "purkinje": 1.5}
AXES = {"a": "sheet", "b": "normal"}  # transmural: two keys
FACTORS = {"a": 2.0, "b": 3.0}  # PMJ: two keys
KINDS = ("conductivity", "transmural", "pmj")


def _fake_calibrate(model, speeds, dx, dt, purkinje_dx=0.1, purkinje_model=None):
    conductivity = {k: 0.3 * speeds[k] ** 2 for k in ("fibre", "sheet", "normal")}
    conductivity.update(endo_factor=(speeds["endocardial"] / speeds["fibre"]) ** 2, purkinje=0.4 * speeds["purkinje"] ** 2)
    return CalibrationResult(
        model,
        dx,
        dt,
        dict(speeds),
        conductivity,
        dict(speeds),
        7,
        purkinje_dx=purkinje_dx,
        purkinje_model=purkinje_model or model,
    )


def _fake_transmural(cell_model, sigma, fibre_speed, transmural_speed, dx, dt, layer_mm, axis="sheet"):
    scale = getattr(sigma, axis) * transmural_speed / fibre_speed
    return scale, {"slope": 1.0 / transmural_speed, "target_slope": 1.0 / transmural_speed, "layer_speed": 2.5}, [{}, {}]


def _fake_pmj(target_ms, n_pmj, *, conductivity, **kwargs):
    return 100.0 * conductivity.endo_factor + n_pmj, SimpleNamespace(delay_ms=target_ms + 0.1), []


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A cache folder and ``call(kind, variant)`` -> (result, its entry file), with the number of
    calibrations computed in ``cache.computed``."""
    from purkinfer.monodomain import calibration as mono
    from purkinfer.monodomain import layer_calibration

    computed = []

    def counted(fake):
        return lambda *a, **k: (computed.append(fake.__name__), fake(*a, **k))[1]

    monkeypatch.setattr(mono, "calibrate", counted(_fake_calibrate))
    monkeypatch.setattr(layer_calibration, "calibrate_transmural", counted(_fake_transmural))
    monkeypatch.setattr(mono, "calibrate_pmj_resistance", counted(_fake_pmj))
    folder = tmp_path / "calibrations"
    toml = folder / "conductivities.toml"  # the TOML the side entries are named after
    paths = {}  # (kind, variant) -> its entry file, the one file its first call wrote

    def call(kind, variant="a"):
        before = set(folder.glob("*"))
        if kind == "conductivity":
            out = cal.conductivity_calibration(OPTIONS, SPEEDS[variant], folder)
        elif kind == "transmural":
            out = cal.transmural_calibration(OPTIONS, SPEEDS["a"], AXES[variant], CONDUCTIVITY, toml)
        else:
            out = cal.pmj_calibration(OPTIONS, FACTORS[variant], 4, CONDUCTIVITY, toml)
        if (kind, variant) not in paths:
            (paths[kind, variant],) = set(folder.glob("*")) - before
        return out, paths[kind, variant]

    return SimpleNamespace(call=call, computed=computed, folder=folder)


def _value(result: dict) -> dict:
    """What a calibration gives, without whether it came from the cache and how long it took."""
    return {k: v for k, v in result.items() if k not in ("cached", "wall_time_s")}


def _reported(capsys, path, reason: str) -> None:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert str(path) in lines[0] and f": {reason}" in lines[0], lines[0]


def _recovers(cache, capsys, kind, variant, fresh, path, reason, count):
    """The entry at ``path`` is reported with ``reason``, recomputed once (``count`` + 1) to the
    ``fresh`` result, and rewritten so that the next call reads it from the cache."""
    out, _ = cache.call(kind, variant)
    assert len(cache.computed) == count + 1, "an entry that fails verification was used"
    assert out["cached"] is False
    assert _value(out) == _value(fresh)
    _reported(capsys, path, reason)
    again, _ = cache.call(kind, variant)
    assert again["cached"] is True and len(cache.computed) == count + 1, "the rewritten entry does not verify"
    assert _value(again) == _value(fresh)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("kind", KINDS)
def test_a_second_call_reads_the_cache(cache, capsys, kind):
    first, path = cache.call(kind)
    assert first["cached"] is False and len(cache.computed) == 1 and path.is_file()
    second, _ = cache.call(kind)
    assert second["cached"] is True and len(cache.computed) == 1
    assert _value(second) == _value(first)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("cut", [0.0, 0.3, 0.6, 0.9, "last two bytes"])
@pytest.mark.parametrize("kind", KINDS)
def test_a_truncated_entry_is_unreadable(cache, capsys, kind, cut):
    fresh, path = cache.call(kind)
    data = path.read_bytes()
    keep = len(data) - 2 if cut == "last two bytes" else int(cut * len(data))
    path.write_bytes(data[:keep])
    _recovers(cache, capsys, kind, "a", fresh, path, cal.UNREADABLE, 1)


@pytest.mark.parametrize("kind", KINDS)
def test_a_garbled_entry_is_unreadable(cache, capsys, kind):
    fresh, path = cache.call(kind)
    path.write_bytes(b"\x00\xff\xfe not a calibration \x81")
    _recovers(cache, capsys, kind, "a", fresh, path, cal.UNREADABLE, 1)


def _edit(kind, path) -> None:
    """Change one number of the entry's result, leaving its recorded inputs and checksum."""
    text = path.read_text()
    if kind == "conductivity":
        head, _, tail = text.partition("[conductivity]\n")
        edited = head + "[conductivity]\n" + re.sub(r"^fibre = .*$", "fibre = 0.123", tail, count=1, flags=re.MULTILINE)
    else:
        entry = json.loads(text)
        field = "scale" if kind == "transmural" else "r_pmj"
        entry["result"][field] = 1.5 * entry["result"][field]
        edited = json.dumps(entry)
    assert edited != text
    path.write_text(edited)


@pytest.mark.parametrize("kind", KINDS)
def test_an_edited_result_is_a_checksum_mismatch(cache, capsys, kind):
    fresh, path = cache.call(kind)
    _edit(kind, path)
    _recovers(cache, capsys, kind, "a", fresh, path, cal.CHECKSUM_MISMATCH, 1)


@pytest.mark.parametrize("kind", KINDS)
def test_an_entry_copied_from_another_key_has_other_inputs(cache, capsys, kind):
    other, other_path = cache.call(kind, "a")
    fresh, path = cache.call(kind, "b")
    assert path != other_path and _value(fresh) != _value(other) and len(cache.computed) == 2
    shutil.copyfile(other_path, path)
    _recovers(cache, capsys, kind, "b", fresh, path, cal.INPUTS_DIFFER, 2)


@pytest.mark.parametrize("kind", KINDS)
def test_an_entry_without_inputs_and_checksum_is_recomputed_once(cache, capsys, kind):
    fresh, path = cache.call(kind)
    if kind == "conductivity":  # the calibration TOML alone
        bare = _fake_calibrate(
            cal.calibration_cell_model(OPTIONS), SPEEDS["a"], OPTIONS.dx, OPTIONS.dt, OPTIONS.purkinje_dx, OPTIONS.purkinje_model
        ).to_toml()
    else:  # the result alone
        bare = json.dumps(json.loads(path.read_text())["result"])
    path.write_text(bare)
    _recovers(cache, capsys, kind, "a", fresh, path, cal.UNVERIFIABLE, 1)


def test_the_conductivity_entry_is_a_calibration_file(cache):
    out, path = cache.call("conductivity")
    data = load_calibration(path)
    assert data["conductivity_table"] == out["conductivity"]
    assert data["conductivity"].fibre == pytest.approx(0.3 * 0.65**2)
    assert data["purkinje"] == pytest.approx(0.4 * 2.0**2)
