"""Fuzzed readers of data files: activation JSON, ECG CSV (table and rows), WFDB headers, VTU and
legacy VTK meshes, openCARP meshes (.pts/.elem/.lon) and their .vtx node lists. Each is mutated from
a valid file; every case ends in success or in one PurkinferError naming the file and the field."""

from __future__ import annotations

import json

import numpy as np
import pytest
from fuzz_helpers import (
    ELECTRODES,
    PROFILES,
    corrupted_bytes,
    dump_json,
    mutated,
    mutated_lines,
    outcome,
    run_cases,
    tiny_box,
    write_vtx,
)
from hypothesis import strategies as st

from purkinfer.errors import PurkinferError


def file_cases(valid_text: str, valid_doc=None, lines=True):
    """Byte corruptions of ``valid_text``, line / token mutations and (for JSON) structural ones."""
    options = [corrupted_bytes(valid_text.encode()).map(lambda b: ("bytes", b))]
    if lines:
        options += [mutated_lines(valid_text).map(lambda t: ("bytes", t.encode()))] * 2
    if valid_doc is not None:
        options += [mutated(valid_doc).map(lambda m: ("bytes", dump_json(m[0]).encode()))] * 2
    return st.one_of(*options)


def fuzz_file(profile, path, valid_text, reader, name, valid_doc=None, names=(), lines=True):
    path.write_text(valid_text)
    assert not isinstance(outcome(lambda: reader(path), [path, *names]), PurkinferError), "the valid file must load"

    def check(case):
        path.write_bytes(case[1])
        outcome(lambda: reader(path), [path, *names])

    return run_cases(profile, file_cases(valid_text, valid_doc, lines), check, name)


# ---------------------------------------------------------------------------------- activation JSON
ACTIVATION = {
    "speeds": {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05, "purkinje": 2.0},
    "roots": [{"node": 3, "time": 0.0}, {"node": 7, "time": 4.2}],
    "electrodes": {"electrode_dx_mm": 15.0, "electrode_V1_dz_mm": -2.0},
}


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_activation_json(tmp_path, profile):
    from purkinfer.forward.activation import Activation

    def read(path):
        act = Activation.read(path)
        assert np.isfinite(act.root_times).all() and all(np.isfinite(list(act.speeds.values())))
        return act

    text = json.dumps(ACTIVATION, indent=1)
    assert fuzz_file(profile, tmp_path / "params.json", text, read, "activation", ACTIVATION) > 100


# ---------------------------------------------------------------------------------- ECG CSV
ECG_TABLE = "time_ms,I,II,V1,V2\n" + "".join(f"{t},{0.1 * t:.2f},{-0.05 * t:.3f},{0.01 * t},{1.0 - 0.1 * t}\n" for t in range(12))
ECG_ROWS = "".join(",".join(f"{np.sin(0.3 * k + j):.4f}" for k in range(15)) + "\n" for j in range(3))


def _finite_ecg(ecg):
    assert np.isfinite(np.asarray(ecg.data)).all() and ecg.sampling_hz > 0
    return ecg


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_ecg_table(tmp_path, profile):
    from purkinfer.signals.readers import read_ecg_record, read_ecg_table

    def read(path):
        _finite_ecg(read_ecg_table(path, "time_ms", ["I", "V1"]))
        return _finite_ecg(read_ecg_record(path))

    assert fuzz_file(profile, tmp_path / "ecg.csv", ECG_TABLE, read, "ecg-table") > 100


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_ecg_rows(tmp_path, profile):
    from purkinfer.signals.readers import read_ecg_rows

    def read(path):
        return _finite_ecg(read_ecg_rows(path, ["I", "II", "V1"], 1000.0))

    assert fuzz_file(profile, tmp_path / "rows.csv", ECG_ROWS, read, "ecg-rows") > 100


@pytest.fixture
def wfdb_record(tmp_path):
    import wfdb

    t = np.arange(200) / 500.0
    signal = np.stack([np.sin(2 * np.pi * 3 * t), np.cos(2 * np.pi * 3 * t), 0.5 * np.sin(2 * np.pi * 5 * t)], 1)
    wfdb.wrsamp(
        "rec",
        fs=500,
        units=["mV", "mV", "mV"],
        sig_name=["i", "ii", "v1"],
        p_signal=signal,
        fmt=["16"] * 3,
        write_dir=str(tmp_path),
    )
    return tmp_path / "rec.hea"


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_wfdb_header(wfdb_record, profile):
    from purkinfer.signals.readers import read_ecg_record

    valid = wfdb_record.read_text()
    assert fuzz_file(profile, wfdb_record, valid, lambda p: _finite_ecg(read_ecg_record(p)), "wfdb-header") > 100


# ---------------------------------------------------------------------------------- meshes
def _write_box_files(folder):
    """The tiny box as VTU (ASCII), legacy VTK (ASCII) and openCARP files, its node lists and electrodes."""
    import meshio

    nodes, tets, fields, lv, rv = tiny_box()
    mesh = meshio.Mesh(nodes, [("tetra", tets)], point_data=fields)
    meshio.write(folder / "box.vtu", mesh, file_format="vtu", binary=False)
    meshio.write(folder / "box.vtk", mesh, file_format="vtk", binary=False)
    write_vtx(folder / "lv.vtx", lv)
    write_vtx(folder / "rv.vtx", rv)
    write_vtx(folder / "base.vtx", np.flatnonzero(np.isclose(nodes[:, 2], nodes[:, 2].max())))
    write_vtx(folder / "apex.vtx", [0])
    (folder / "electrodes.json").write_text(json.dumps(ELECTRODES))
    (folder / "box.pts").write_text(f"{len(nodes)}\n" + "".join(f"{x * 1000:g} {y * 1000:g} {z * 1000:g}\n" for x, y, z in nodes))
    (folder / "box.elem").write_text(f"{len(tets)}\n" + "".join("Tt " + " ".join(map(str, t)) + " 1\n" for t in tets))
    (folder / "box.lon").write_text("2\n" + "1 0 0 0 1 0\n" * len(tets))
    return nodes


VTK_FILES = {"lv_endocardium": "lv.vtx", "rv_endocardium": "rv.vtx", "electrodes": "electrodes.json"}


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("suffix", [".vtu", ".vtk"])
def test_fuzzed_vtk_mesh(tmp_path, profile, suffix):
    from purkinfer.geometry.loaders_vtk import load_vtk_heart

    _write_box_files(tmp_path)
    path = tmp_path / f"box{suffix}"
    valid = path.read_text()

    def read(p):
        return load_vtk_heart(tmp_path, mesh=p.name, **VTK_FILES)

    # token mutations of an XML / legacy file: numbers, counts, names
    assert fuzz_file(profile, path, valid, read, f"mesh{suffix}", names=[tmp_path]) > 100


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("part", ["pts", "elem", "lon", "lv.vtx"])
def test_fuzzed_opencarp_mesh(tmp_path, profile, part):
    from purkinfer.geometry.elements import to_tetrahedra
    from purkinfer.geometry.loaders_common import read_vtx
    from purkinfer.geometry.loaders_opencarp import read_elem, read_lon, read_pts

    _write_box_files(tmp_path)
    path = tmp_path / (part if part.endswith(".vtx") else f"box.{part}")
    valid = path.read_text()

    def read(p):
        # the parse layer of load_opencarp_heart, then the element split its heart_from_arrays runs
        # (the field completion after it needs a ventricle-shaped mesh, which a fuzz case is not);
        # an empty .vtx reads as no nodes (the Heart refuses an empty endocardium: test_empty_vtx)
        nodes = read_pts(tmp_path / "box.pts")
        blocks, tags, order = read_elem(tmp_path / "box.elem")
        fibres, _ = read_lon(tmp_path / "box.lon", len(tags))
        lv = read_vtx(tmp_path / "lv.vtx", len(nodes))
        tets, _, _ = to_tetrahedra(nodes * 1e-3, blocks, str(tmp_path / "box.elem"))
        assert np.isfinite(nodes).all() and np.isfinite(fibres).all() and len(order) == len(tags) == len(fibres)
        assert tets.min() >= 0 and tets.max() < len(nodes) and (lv.size == 0 or lv.max() < len(nodes))
        return tets

    assert fuzz_file(profile, path, valid, read, f"opencarp-{part}", names=[tmp_path]) > 100


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_vtx(tmp_path, profile):
    from purkinfer.geometry.loaders_common import read_vtx

    path = write_vtx(tmp_path / "set.vtx", [0, 3, 5, 11])

    def read(p):
        idx = read_vtx(p, 12)
        assert idx.dtype == np.int64 and ((idx >= 0) & (idx < 12)).all()
        return idx

    assert fuzz_file(profile, path, path.read_text(), read, "vtx") > 100
