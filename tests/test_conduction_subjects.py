"""Conduction system on the synthetic biventricle and on DTI004 (its shipped coordinates).

The synthetic heart runs at 2.5 mm by default and at its default 1.2 mm (153k nodes) with ``-m slow``.

Independent checks: endocardial masks and mesh edges straight from the Heart (not from the
conduction module's own graph), a fresh Dijkstra on ``heart.endocardial_graph`` for the candidate
spacing, path lengths re-summed from node coordinates, and the network's tree property via csgraph.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse import csgraph

from purkinfer.conduction import DEFAULT_RULES, ConductionConfig, PurkinjeSystem, length_from_his
from purkinfer.errors import PurkinferError
from purkinfer.subjects import data_root, load_subject

DTI004 = data_root() / "camps-dti004-biv-clinical-ecg"


def _load(spec):
    if spec == "dti004" and not DTI004.exists():
        pytest.skip(f"DTI004 data not found at {DTI004}")
    try:
        if spec == "synthetic-coarse":  # the synthetic biventricle at 2.5 mm (fast)
            from purkinfer.geometry.synthetic import synthetic_biventricle

            return synthetic_biventricle(spacing_mm=2.5)
        return load_subject(spec).heart
    except (ImportError, PurkinferError) as exc:  # pragma: no cover - depends on other modules landing
        pytest.skip(f"subject {spec!r} not loadable: {exc}")


@pytest.fixture(scope="module", params=["synthetic-coarse", "dti004", pytest.param("synthetic", marks=pytest.mark.slow)])
def case(request):
    heart = _load(request.param)
    return heart, PurkinjeSystem(heart, lv_spacing_mm=15.0, rv_spacing_mm=25.0)


def test_candidates_lie_on_their_endocardium_below_ab_08(case):
    heart, system = case
    assert system.n_lv >= 5 and system.n_rv >= 3
    lv = system.candidates[system.candidate_ventricle == 0]
    rv = system.candidates[system.candidate_ventricle == 1]
    assert heart.lv_endocardium[lv].all() and heart.rv_endocardium[rv].all()
    assert (heart.ab[system.candidates] <= DEFAULT_RULES.max_ab).all()
    assert np.unique(system.candidates).size == system.n_candidates


def test_candidate_spacing_with_an_independent_dijkstra(case):
    heart, system = case
    for code, name, spacing in ((0, "lv", 15.0), (1, "rv", 25.0)):
        g = heart.endocardial_graph(name)
        nodes = system.candidates[system.candidate_ventricle == code]
        d = csgraph.dijkstra(g, directed=False, indices=nodes)
        pair = d[:, nodes][~np.eye(nodes.size, dtype=bool)]
        assert pair.min() >= spacing - 1e-9
        tree = system.trees[code]
        pool = tree.graph.nodes[tree.eligible]
        assert d.min(axis=0)[pool].max() < spacing


def test_paths_are_simple_mesh_paths_and_times_follow_lengths(case):
    heart, system = case
    edges = {tuple(e) for e in heart.edges.tolist()}
    cfg = ConductionConfig()
    t = system.root_times(cfg)
    for i, node in enumerate(system.candidates):
        tree = system.trees[int(system.candidate_ventricle[i])]
        local = int(np.searchsorted(tree.graph.nodes, node))
        path = tree.graph.nodes[tree.path(local)]
        assert path[-1] == node and path[0] == tree.graph.nodes[tree.bundle.his]
        assert len(set(path.tolist())) == path.size  # no U-turn / loop
        assert all((min(a, b), max(a, b)) in edges for a, b in itertools.pairwise(path))
        length = np.linalg.norm(np.diff(heart.nodes[path], axis=0), axis=1).sum()
        assert system.path_length_mm[i] == pytest.approx(length, rel=1e-12)
        assert t[i] == pytest.approx(length / 2.0, rel=1e-12)
    order = np.argsort(system.path_length_mm)
    assert np.all(np.diff(t[order]) >= 0)
    assert np.all(system.root_times(ConductionConfig(mode="simultaneous")) == 0)


def test_bundle_runs_from_his_to_apex_landmarks(case):
    heart, system = case
    for code, mask in ((0, heart.lv_endocardium), (1, heart.rv_endocardium)):
        tree = system.trees[code]
        nodes = np.flatnonzero(mask)
        for landmark, (ab0, rt0) in ((tree.bundle.his, (1.0, 0.85)), (tree.bundle.apex, (0.0, 0.85))):
            drt = np.abs(heart.rt[nodes] - rt0)
            d2 = (heart.ab[nodes] - ab0) ** 2 + np.minimum(drt, 1 - drt) ** 2  # brute force
            assert tree.graph.nodes[landmark] == nodes[np.argmin(d2)]
        g = tree.graph
        assert g.ab[tree.bundle.his] > 0.9 and g.ab[tree.bundle.apex] < 0.2
        straight = np.linalg.norm(g.xyz[tree.bundle.his] - g.xyz[tree.bundle.apex])
        assert straight <= tree.bundle.length_mm <= 2.0 * straight


def test_rules_cover_the_endocardium_below_ab_08(case):
    heart, system = case
    for name in ("lv", "rv"):
        mask = (heart.lv_endocardium if name == "lv" else heart.rv_endocardium) & (heart.ab <= 0.8)
        DEFAULT_RULES.check_coverage(name, heart.ab[mask], heart.rt[mask] % 1.0)
    for tree in system.trees.values():
        assert (tree.rule[tree.eligible] >= 0).all()
        assert np.isfinite(tree.distance_mm[tree.eligible]).all()


@pytest.mark.parametrize("speed", [2.0, 4.0])
def test_network_of_all_candidates_is_a_tree_with_exact_root_times(case, speed):
    heart, system = case
    cfg = ConductionConfig(purkinje_speed=speed)
    net = system.minimal_network(np.arange(system.n_candidates), cfg)
    m = net.n_nodes
    g = sp.coo_matrix((np.ones(m - 1), (net.edges[:, 0], net.edges[:, 1])), shape=(m, m))
    assert csgraph.connected_components(g, directed=False)[0] == 1 and len(net.edges) == m - 1
    assert csgraph.breadth_first_order(g, 0, directed=True, return_predecessors=False).size == m
    assert len({tuple(sorted(e)) for e in net.edges.tolist()}) == m - 1
    t = system.root_times(cfg)
    for i in net.pmj_nodes:
        k = int(np.flatnonzero(system.candidates == net.heart_node[i])[0])
        assert length_from_his(net, i) / speed == pytest.approx(t[k], rel=0.01)
        assert net.lat[i] == pytest.approx(t[k], abs=1.0)
    assert system.root_time_error_ms(net) < 1.0
    both = net.points[net.heart_node >= 0]
    np.testing.assert_array_equal(both, heart.nodes[net.heart_node[net.heart_node >= 0]])


def test_cli_purkinje_on_dti004(tmp_path):
    import json

    from purkinfer.cli import main
    from purkinfer.resources import shipped_folder

    if not DTI004.exists():
        pytest.skip(f"DTI004 data not found at {DTI004}")
    out = tmp_path / "out"
    rc = main(["purkinje", "dti004", "--config", str(shipped_folder("conduction") / "pk400.toml"), "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert {p.name for p in out.iterdir()} >= {"candidates.vtp", "network.vtp", "network.txt", "summary.json"}
    assert len(summary["root_times_ms"]) == summary["lv_candidates"] + summary["rv_candidates"]
    assert summary["max_time_error_ms"] < 1.0 and summary["purkinje_speed_mm_per_ms"] == 4.0
    bad = tmp_path / "roots.json"
    bad.write_text('{"roots": [1000000000]}')  # out of range: a clean error, exit code 2
    assert main(["purkinje", "dti004", "--roots", str(bad), "--out", str(out)]) == 2
