"""Conduction export (VTP, text), configuration TOMLs, bull's-eye segments and the purkinje CLI."""

from __future__ import annotations

import itertools
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from test_conduction import cylinder_heart

from purkinfer.conduction import (
    BULLSEYE_SEGMENTS,
    DEFAULT_RULES,
    ConductionConfig,
    PurkinjeSystem,
    bullseye_segments,
    load_rules,
)
from purkinfer.conduction.export import (
    network_chains,
    read_network_text,
    write_network_text,
    write_network_vtp,
    write_points_vtp,
)
from purkinfer.errors import ConfigError, InputFileError
from purkinfer.pipeline.purkinje import read_roots, run_purkinje
from purkinfer.resources import shipped_folder


@pytest.fixture(scope="module")
def heart():
    return cylinder_heart()


@pytest.fixture(scope="module")
def network(heart):
    system = PurkinjeSystem(heart)
    return system.minimal_network([0, 3, system.n_lv, system.n_lv + 1])


def _vtp_arrays(path):
    root = ET.parse(path).getroot()
    piece = root.find("PolyData/Piece")
    out = {}
    for arr in piece.iter("DataArray"):
        kind = float if arr.get("type").startswith("Float") else int
        out[arr.get("Name")] = np.array([kind(x) for x in (arr.text or "").split()])
    return piece, out


def test_text_format_round_trips_exactly(network, tmp_path):
    path = write_network_text(network, tmp_path / "net.txt")
    back = read_network_text(path)
    np.testing.assert_array_equal(back.points, network.points)
    np.testing.assert_array_equal(back.lat, network.lat)
    np.testing.assert_array_equal(back.ventricle, network.ventricle)
    np.testing.assert_array_equal(back.heart_node, network.heart_node)
    np.testing.assert_array_equal(back.edges, network.edges)
    np.testing.assert_array_equal(back.pmjs, network.pmj_nodes)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda s: s.replace("# purkinfer purkinje network 1", "# something else"), "header"),
        (lambda s: s.replace("edges ", "edgez "), "edges"),
        (lambda s: s.replace("pmjs 4", "pmjs 9"), "expected 9 lines"),
    ],
)
def test_text_reader_rejects_malformed_files(network, tmp_path, mutate, match):
    path = write_network_text(network, tmp_path / "net.txt")
    path.write_text(mutate(path.read_text()))
    with pytest.raises(InputFileError, match=match):
        read_network_text(path)


def test_network_vtp_polylines_cover_every_edge_once(network, tmp_path):
    path = write_network_vtp(network, tmp_path / "net.vtp")
    piece, arrays = _vtp_arrays(path)
    m = network.n_nodes
    assert int(piece.get("NumberOfPoints")) == m
    np.testing.assert_allclose(arrays["Points"].reshape(-1, 3), network.points)
    np.testing.assert_allclose(arrays["lat"], network.lat)
    np.testing.assert_array_equal(arrays["is_pmj"], network.is_pmj.astype(int))
    np.testing.assert_array_equal(arrays["ventricle"], network.ventricle)
    lines = piece.find("Lines")
    conn = next(a for a in lines.iter("DataArray") if a.get("Name") == "connectivity")
    offs = next(a for a in lines.iter("DataArray") if a.get("Name") == "offsets")
    conn = np.array(conn.text.split(), int)
    offs = np.array(offs.text.split(), int)
    assert int(piece.get("NumberOfLines")) == offs.size
    segs = set()
    start = 0
    for end in offs:
        poly = conn[start:end]
        start = end
        for a, b in itertools.pairwise(poly):
            key = (min(a, b), max(a, b))
            assert key not in segs
            segs.add(key)
    assert segs == {tuple(sorted(e)) for e in network.edges.tolist()}
    assert len(network_chains(network)) == offs.size


def test_points_vtp_has_the_requested_fields(tmp_path):
    pts = np.arange(12, dtype=float).reshape(4, 3)
    path = write_points_vtp(
        pts,
        tmp_path / "c.vtp",
        lat=np.array([0.5, 1.0, 2.0, 3.25]),
        ventricle=(np.array([0, 0, 1, 1]), "Int8"),
        node=np.array([5, 6, 7, 8]),
    )
    piece, arrays = _vtp_arrays(path)
    assert int(piece.get("NumberOfVerts")) == 4
    np.testing.assert_array_equal(arrays["Points"].reshape(-1, 3), pts)
    np.testing.assert_array_equal(arrays["lat"], [0.5, 1.0, 2.0, 3.25])
    np.testing.assert_array_equal(arrays["node"], [5, 6, 7, 8])


@pytest.mark.parametrize(
    "name, mode, speed", [("pk200", "purkinje", 2.0), ("pk400", "purkinje", 4.0), ("simultaneous", "simultaneous", None)]
)
def test_shipped_conduction_tomls_load(name, mode, speed):
    cfg = ConductionConfig.from_toml(shipped_folder("conduction") / f"{name}.toml")
    assert cfg.name == name and cfg.mode == mode
    assert (cfg.lv_spacing_mm, cfg.rv_spacing_mm) == (15.0, 25.0)
    if speed is not None:
        assert cfg.purkinje_speed == speed
    assert cfg.rules.rules == DEFAULT_RULES.rules  # the shipped table is the paper's table


@pytest.mark.parametrize("name", ["lbbb", "rbbb", "lafb", "lpfb"])
def test_shipped_block_configurations_load(name):
    cfg = ConductionConfig.from_toml(shipped_folder("conduction") / f"{name}.toml")
    assert (cfg.name, cfg.block, cfg.block_delay_ms, cfg.purkinje_speed) == (name, name, None, 2.0)
    assert cfg.rules.rules == DEFAULT_RULES.rules


def test_block_keys_are_validated(tmp_path):
    path = tmp_path / "b.toml"
    path.write_text('[conduction]\npurkinje_speed = 2.0\nblock = "lbbb"\nblock_delay_ms = -3\n')
    with pytest.raises(ConfigError, match=r"b.toml: field 'block_delay_ms': expected a number >= 0.0 \(ms\)"):
        ConductionConfig.from_toml(path)
    path.write_text("[conduction]\npurkinje_speed = 2.0\nblock_delay_ms = 3\n")
    with pytest.raises(ConfigError, match="field 'block_delay_ms': needs a block"):
        ConductionConfig.from_toml(path)


def test_shipped_rule_table_equals_the_default():
    table = load_rules(shipped_folder("rules") / "camps2024.toml")
    assert table.rules == DEFAULT_RULES.rules
    assert (table.his, table.apex, table.max_ab) == (DEFAULT_RULES.his, DEFAULT_RULES.apex, DEFAULT_RULES.max_ab)


@pytest.mark.parametrize(
    "body, match",
    [
        ("[conduction]\nmode = 'purkinje'\n", "purkinje_speed"),
        ("[conduction]\nmode = 'fast'\npurkinje_speed = 2.0\n", "mode"),
        ("[conduction]\npurkinje_speed = -1.0\n", "positive"),
        ("[conduction]\npurkinje_speed = 2.0\nspeed = 3\n", "unknown key"),
        ("[conduction]\npurkinje_speed = 2.0\nrules = 'missing.toml'\n", "not found"),
    ],
)
def test_bad_conduction_toml_is_rejected_with_its_field(tmp_path, body, match):
    path = tmp_path / "c.toml"
    path.write_text(body)
    with pytest.raises(ConfigError, match=match):
        ConductionConfig.from_toml(path)


def test_bullseye_matches_aha_construction():
    """Second implementation: angles in degrees, AHA sectors by hand."""
    ab, rt = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 720, endpoint=False))
    ab, rt = ab.ravel(), rt.ravel()
    seg = bullseye_segments(ab, rt)
    assert set(np.unique(seg).tolist()) == set(range(1, 18)) == set(BULLSEYE_SEGMENTS)
    deg = rt * 360.0
    # six-sector rings, starting at rt 0 (posterior junction) with the inferior segment
    six_names = ["inferior", "inferolateral", "anterolateral", "anterior", "anteroseptal", "inferoseptal"]
    for i in range(ab.size):
        if ab[i] < 0.1:
            want = "apex"
        elif ab[i] < 0.4:
            a = (deg[i] - 255.0) % 360.0  # septal quarter centred on 300 degrees
            want = "apical " + ["septal", "inferior", "lateral", "anterior"][int(a // 90)]
        else:
            ring = "mid" if ab[i] < 0.7 else "basal"
            want = f"{ring} {six_names[int(deg[i] // 60)]}"
        assert BULLSEYE_SEGMENTS[int(seg[i])] == want, (ab[i], rt[i])


def test_run_purkinje_writes_consistent_files(heart, tmp_path):
    cfg = ConductionConfig.from_toml(shipped_folder("conduction") / "pk200.toml")
    system = PurkinjeSystem(heart)
    roots = [int(system.candidates[1]), int(system.candidates[-1])]
    (tmp_path / "roots.json").write_text(json.dumps({"roots": roots}))
    summary = run_purkinje(heart, cfg, tmp_path / "out", tmp_path / "roots.json")
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert on_disk == summary
    for key in ("lv_candidates", "rv_candidates", "root_times_ms", "network_nodes", "network_length_mm", "max_time_error_ms"):
        assert key in summary
    assert summary["lv_candidates"] == system.n_lv and summary["rv_candidates"] == system.n_rv
    np.testing.assert_allclose(summary["root_times_ms"], system.root_times(cfg)[[1, system.n_candidates - 1]])
    assert summary["max_time_error_ms"] < 1.0
    _, cand = _vtp_arrays(tmp_path / "out" / "candidates.vtp")
    np.testing.assert_array_equal(cand["node"], system.candidates)
    np.testing.assert_allclose(cand["lat"], system.root_times(cfg))
    back = read_network_text(tmp_path / "out" / "network.txt")
    assert back.points.shape[0] == summary["network_nodes"]
    assert set(back.heart_node[back.pmjs].tolist()) == set(roots)


@pytest.mark.parametrize(
    "body, match",
    [
        ('{"root": [1]}', "expected"),
        ('{"roots": []}', "at least one"),
        ('{"roots": [1.5]}', "integer"),
        ('{"roots": [1, 1]}', "duplicate"),
        ('{"roots": [99999999]}', "out of range"),
        ("{roots", "JSON"),
    ],
)
def test_roots_json_is_validated(tmp_path, body, match):
    path = tmp_path / "r.json"
    path.write_text(body)
    with pytest.raises(InputFileError, match=match):
        read_roots(path, 1000)


def test_rules_edited_in_toml_reroute_without_code(heart, tmp_path):
    """Copy the shipped table, move the LV free-wall waypoint, point a conduction TOML at it."""
    text = (shipped_folder("rules") / "camps2024.toml").read_text()
    assert "via = [[0.4, 0.35]]" in text
    (tmp_path / "rules.toml").write_text(text.replace("via = [[0.4, 0.35]]", "via = [[0.6, 0.3]]"))
    (tmp_path / "c.toml").write_text('[conduction]\npurkinje_speed = 3.0\nrules = "rules.toml"\n')
    cfg = ConductionConfig.from_toml(tmp_path / "c.toml")
    assert cfg.rules.rules[-1].via == ((0.6, 0.3),)
    system = PurkinjeSystem.from_config(heart, cfg)
    tree = system.trees[0]
    i = cfg.rules.names.index("lv_freewall")
    w = tree.graph.nearest(0.6, 0.3)
    served = np.flatnonzero((tree.rule == i) & (tree.kind == 2))
    assert served.size > 100 and all(w in tree.path(int(n)) for n in served[::40])
    np.testing.assert_allclose(system.root_times(cfg), system.path_length_mm / 3.0)


def test_candidate_segments_follow_their_coordinates(heart):
    system = PurkinjeSystem(heart)
    seg = system.candidate_segment
    ab, rt = heart.ab[system.candidates], heart.rt[system.candidates]
    np.testing.assert_array_equal(seg, bullseye_segments(ab, rt))
    assert np.all((seg == 17) == (ab < 0.1))
    assert np.all(((seg >= 13) & (seg <= 16)) == ((ab >= 0.1) & (ab < 0.4)))
