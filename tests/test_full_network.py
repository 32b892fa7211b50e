"""Full Purkinje network (paper section 2.7, Algorithm A1) on the synthetic biventricle and DTI004.

Independent truth used here:
- the target LAT is a graph-Eikonal solution (purkinfer.forward, not conduction) fired from the
  minimal network's roots at their network times, and the grown network is checked by firing the
  same Eikonal from its PMJs at their achieved times;
- achieved PMJ times are re-summed from the point coordinates (``length_from_his``), not read
  from the growth's own bookkeeping;
- geometry checks use the Heart's own mesh edges and endocardial graphs, spacings a fresh Dijkstra;
- the graphs' dense/sparse flags are compared with the Eikonal's fast layer (``geometry.fast_endocardium.fast_layer``);
- the MonoAlg3D files are parsed back with meshio's legacy-VTK reader.
"""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
from scipy.sparse import csgraph

from purkinfer.conduction import (
    ConductionConfig,
    FullNetworkConfig,
    PurkinjeSystem,
    endocardial_areas,
    grow_full_network,
    length_from_his,
    sample_pmj_candidates,
)
from purkinfer.conduction.export import (
    read_network_text,
    write_full_network_vtp,
    write_monoalg3d_network,
    write_monoalg3d_pmjs,
    write_network_text,
)
from purkinfer.conduction.pmj import graph_dense
from purkinfer.conduction.surface_graph import ventricle_graph
from purkinfer.errors import ConfigError
from purkinfer.forward import Eikonal
from purkinfer.geometry.fast_endocardium import fast_layer
from purkinfer.geometry.vtk_io import read_legacy_polydata
from purkinfer.resources import data_root

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
DTI004 = data_root() / "camps-dti004-biv-clinical-ecg"
#: fibre, sheet, normal, endo_dense, endo_sparse (mm/ms): plausible speeds (paper Table A1 ranges)
SPEEDS = torch.tensor([0.65, 0.45, 0.48, 1.6, 1.1])
PK200 = ConductionConfig()


def _fire(eikonal, nodes, times) -> np.ndarray:
    lat = eikonal(
        SPEEDS,
        torch.as_tensor(np.asarray(nodes)),
        torch.as_tensor(np.asarray(times), dtype=torch.float32),
    )
    return lat[0].numpy().astype(np.float64)


def _root_set(system):
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    return np.r_[lv[[0, len(lv) // 3, 2 * len(lv) // 3]], rv[[0, len(rv) // 2]]]


@pytest.fixture(scope="module")
def synth():
    from purkinfer.geometry.synthetic import synthetic_biventricle

    heart = synthetic_biventricle(spacing_mm=2.5)
    system = PurkinjeSystem(heart)
    minimal = system.minimal_network(_root_set(system), PK200)
    eikonal = Eikonal(heart)
    target = _fire(eikonal, minimal.heart_node[minimal.is_pmj], minimal.lat[minimal.is_pmj])
    return heart, system, minimal, eikonal, target


@pytest.fixture(scope="module")
def grown(synth):
    """Networks grown on the synthetic heart: LAT-guided scaffold, the paper's CF_i, angle limit."""
    _, system, minimal, _, target = synth
    return {
        "lat": grow_full_network(system, minimal, target, FullNetworkConfig(intermediate_cost="lat")),
        "length": grow_full_network(system, minimal, target, FullNetworkConfig()),
        "angle": grow_full_network(
            system,
            minimal,
            target,
            FullNetworkConfig(intermediate_cost="lat", min_bifurcation_angle_deg=45.0),
        ),
        "unpruned": grow_full_network(system, minimal, target, FullNetworkConfig(prune=False)),
        "reach": grow_full_network(system, minimal, target, FullNetworkConfig(active_branch_length_mm=24.0)),
    }


# --------------------------------------------------------------------------- PMJ candidates
def test_the_pmj_dense_region_is_the_eikonal_one(synth):
    """Each ventricle's graph flags as dense exactly the Eikonal's dense fast-layer nodes."""
    heart = synth[0]
    lv, rv, dense = fast_layer(heart)
    for name, fast in (("lv", lv), ("rv", rv)):
        g = ventricle_graph(heart, name)
        on_layer = fast[g.nodes]
        np.testing.assert_array_equal(graph_dense(g)[on_layer], dense[g.nodes][on_layer])
        assert 0.1 < graph_dense(g)[on_layer].mean() < 0.9, name


def test_pmj_candidates_are_geodesically_spaced_and_cover_each_region(synth):
    heart = synth[0]
    for name in ("lv", "rv"):
        g = ventricle_graph(heart, name)
        dense = graph_dense(g)
        eligible = g.main & (g.ab <= 0.8)
        local, is_dense = sample_pmj_candidates(g, eligible, dense, 5.0, 10.0)
        nodes = g.nodes[local]
        assert (heart.endocardium[nodes]).all() and (heart.ab[nodes] <= 0.8).all()
        graph = heart.endocardial_graph(name)  # independent of the local graph
        d = csgraph.dijkstra(graph, directed=False, indices=nodes)
        dd = d[np.ix_(is_dense, nodes[is_dense])]
        np.fill_diagonal(dd, np.inf)
        assert dd.min() >= 5.0 - 1e-9
        ss = d[np.ix_(~is_dense, nodes[~is_dense])]
        np.fill_diagonal(ss, np.inf)
        assert ss.min() >= 10.0 - 1e-9
        assert d[np.ix_(~is_dense, nodes[is_dense])].min() >= 5.0 - 1e-9
        # maximal: every eligible node of a region lies within its spacing of a candidate
        near_dense = d[is_dense].min(axis=0)[g.nodes]
        near_sparse = d[~is_dense].min(axis=0)[g.nodes]
        assert (near_dense[eligible & dense] < 5.0).all()
        assert ((near_sparse < 10.0) | (near_dense < 5.0))[eligible & ~dense].all()


def test_endocardial_areas_sum_to_the_endocardial_surface(synth):
    heart = synth[0]
    low = endocardial_areas(heart, max_ab=0.8)
    full = endocardial_areas(heart, max_ab=1.0)
    assert all(v > 0 for v in low.values())
    for region in low:
        assert low[region] <= full[region] + 1e-9
    # the LV cavity of the synthetic heart is a few thousand mm^2 (a 50-60 mm ellipsoid cap)
    lv = full["lv_dense"] + full["lv_sparse"]
    assert 2000.0 < lv < 20000.0


# ------------------------------------------------------------------ growth against a known target
def test_lat_guided_growth_connects_90_percent_and_reproduces_the_target(synth, grown):
    heart, _, _, eikonal, target = synth
    full = grown["lat"]
    s = full.stats
    assert s["pmj_candidates"] >= 100
    assert s["pmj_within_threshold_fraction"] >= 0.9
    v = PK200.purkinje_speed
    cand = full.candidates
    for i in np.flatnonzero(cand.connected):
        node = int(cand.network_node[i])
        achieved = length_from_his(full.network, node) / v  # His at 0 ms
        assert abs(achieved - target[cand.heart_node[i]]) < 2.0 + 1e-6
    lat = _fire(eikonal, full.pmj_heart_nodes, full.pmj_times)
    endo = heart.endocardium & (heart.ab <= 0.8)
    assert np.abs(lat - target)[endo].mean() <= 2.0


def test_dense_known_tree_target_is_regrown_within_tolerance(synth, grown):
    """Target: the Eikonal fired from a *dense* known PMJ set (a grown tree's PMJs at its times);
    a growth with another seed (another scaffold) must meet it."""
    heart, system, minimal, eikonal, _ = synth
    known = grown["lat"]
    assert known.pmj_heart_nodes.size >= 100
    target = _fire(eikonal, known.pmj_heart_nodes, known.pmj_times)
    again = grow_full_network(system, minimal, target, FullNetworkConfig(intermediate_cost="lat", seed=5))
    assert again.stats["pmj_within_threshold_fraction"] >= 0.9
    assert not np.array_equal(again.network.heart_node, known.network.heart_node)  # another tree
    lat = _fire(eikonal, again.pmj_heart_nodes, again.pmj_times)
    endo = heart.endocardium & (heart.ab <= 0.8)
    assert np.abs(lat - target)[endo].mean() <= 2.0


def test_paper_cost_accepts_only_within_tolerance_and_reports_the_rest(grown):
    full = grown["length"]
    cand = full.candidates
    conn = cand.connected
    assert 0.3 <= conn.mean() <= 1.0
    assert full.stats["pmj_connected"] == int(conn.sum())
    err = np.abs(cand.lat_error[conn])
    assert err.max() < 2.0 and np.isclose(err.max(), full.stats["pmj_lat_error_ms"]["max"])
    assert np.isnan(cand.achieved_lat[~conn]).all()  # never forced
    assert full.stats["pmj_within_threshold_fraction"] == pytest.approx(conn.mean())
    assert grown["lat"].stats["pmj_connected"] > full.stats["pmj_connected"]


def test_longer_active_branches_reach_more_pmjs(grown):
    strict, reach = grown["length"], grown["reach"]
    assert reach.stats["pmj_connected"] > strict.stats["pmj_connected"]
    net = reach.network
    e = net.edges[reach.branch_kind[net.edges[:, 1]] == 2]
    seg = np.linalg.norm(net.points[e[:, 1]] - net.points[e[:, 0]], axis=1)
    lengths = np.bincount(reach.branch[e[:, 1]], weights=seg)
    assert lengths.max() > reach.config.branch_length_mm  # the option is in force ...
    assert lengths.max() <= 24.0 + 1e-9  # ... and bounded


def test_lat_offset_is_estimated_at_the_roots(synth, grown):
    _, system, minimal, _, target = synth
    shifted = grow_full_network(system, minimal, target + 7.0, FullNetworkConfig(intermediate_cost="lat"))
    assert shifted.stats["target_lat_offset_ms"] == pytest.approx(7.0, abs=1e-4)
    np.testing.assert_array_equal(shifted.network.heart_node, grown["lat"].network.heart_node)


# --------------------------------------------------------------------------- tree invariants
@pytest.mark.parametrize("which", ["lat", "length", "angle", "unpruned", "reach"])
def test_tree_invariants(synth, grown, which):
    heart, _, minimal, _, _ = synth
    full = grown[which]
    net = full.network
    m = net.n_nodes
    e = net.edges
    assert e.shape == (m - 1, 2)
    assert np.unique(np.sort(e, axis=1), axis=0).shape[0] == m - 1  # no edge twice
    adj = __import__("scipy.sparse", fromlist=["coo_matrix"]).coo_matrix((np.ones(m - 1), (e[:, 0], e[:, 1])), shape=(m, m))
    ncomp, _ = csgraph.connected_components(adj, directed=False)
    assert ncomp == 1  # connected + M-1 edges: a tree
    for code in (0, 1):  # each ventricle is one subtree hanging from the His junction (node 0)
        sub = np.flatnonzero(net.ventricle == code)
        assert (net.parent[sub] >= 0).all()
        assert np.isin(net.ventricle[net.parent[sub]], [code, 2]).all()
        assert np.isin(net.heart_node[sub], np.flatnonzero(heart.endocardium)).all()
    grown_nodes = np.flatnonzero(full.branch_kind > 0)
    g_edges = e[full.branch_kind[e[:, 1]] > 0]
    for code, name in ((0, "lv"), (1, "rv")):
        graph = heart.endocardial_graph(name).tocsr()
        sel = net.ventricle[g_edges[:, 1]] == code
        a, b = net.heart_node[g_edges[sel, 0]], net.heart_node[g_edges[sel, 1]]
        assert (np.asarray(graph[a, b]).ravel() > 0).all()  # mesh edges on that endocardium
    assert (heart.ab[net.heart_node[grown_nodes]] <= full.config.max_ab + 1e-12).all()
    # every grown node sits on its own Heart node: no crossing, no revisit (no U-turn)
    hn = net.heart_node[grown_nodes]
    assert np.unique(hn).size == hn.size
    assert not np.isin(hn, minimal.heart_node).any()
    # every segment (mesh edge) within l_d; intermediate branches within l_d, active ones within
    # the active reach (l_d unless configured)
    seg = np.linalg.norm(net.points[g_edges[:, 1]] - net.points[g_edges[:, 0]], axis=1)
    assert seg.max() <= full.config.branch_length_mm
    lengths = np.bincount(full.branch[g_edges[:, 1]], weights=seg)
    kind = np.zeros(lengths.size, np.int8)
    kind[full.branch[g_edges[:, 1]]] = full.branch_kind[g_edges[:, 1]]
    used = np.unique(full.branch[g_edges[:, 1]])
    inter, act = used[kind[used] == 1], used[kind[used] == 2]
    assert lengths[inter].max(initial=0) <= full.config.branch_length_mm + 1e-9
    assert lengths[act].max(initial=0) <= full.config.active_reach_mm + 1e-9
    assert full.stats["branches"] == np.unique(full.branch[full.branch >= 0]).size
    # connected PMJs are terminals
    n_child = np.bincount(e[:, 0], minlength=m)
    pmj = full.candidates.network_node[full.candidates.connected]
    assert (n_child[pmj] == 0).all()
    assert np.isnan(full.target_lat[~net.is_pmj]).all() and np.isfinite(full.target_lat[net.is_pmj]).all()


def test_pruning_keeps_only_paths_to_pmjs_and_changes_no_time(grown):
    full, raw = grown["length"], grown["unpruned"]
    net = full.network
    n_child = np.bincount(net.edges[:, 0], minlength=net.n_nodes)
    leaves = np.flatnonzero((n_child == 0) & (full.branch_kind > 0))
    assert net.is_pmj[leaves].all()
    assert full.stats["full_length_mm"] < raw.stats["full_length_mm"]
    assert full.stats["pmj_connected"] == raw.stats["pmj_connected"]
    a = dict(zip(full.candidates.heart_node.tolist(), full.candidates.achieved_lat.tolist()))
    b = dict(zip(raw.candidates.heart_node.tolist(), raw.candidates.achieved_lat.tolist()))
    assert a.keys() == b.keys()
    assert all((np.isnan(a[k]) and np.isnan(b[k])) or a[k] == b[k] for k in a)


def test_minimal_network_is_kept_exactly(synth, grown):
    minimal = synth[2]
    for full in grown.values():
        net = full.network
        k = minimal.n_nodes
        np.testing.assert_array_equal(net.points[:k], minimal.points)
        np.testing.assert_array_equal(net.parent[:k], minimal.parent)
        np.testing.assert_array_equal(net.lat[:k], minimal.lat)
        for i in minimal.pmj_nodes:
            assert net.is_pmj[i]
            assert abs(length_from_his(net, i) - length_from_his(minimal, i)) / 2.0 <= 1e-9
        assert (full.generation[:k] == 0).all() and (full.generation[k:] >= 1).all()


def test_min_bifurcation_angle_is_enforced(grown):
    def min_angle(full):
        net = full.network
        nbrs = [[] for _ in range(net.n_nodes)]
        for a, b in net.edges:
            nbrs[a].append(b)
            nbrs[b].append(a)
        worst = 180.0
        for node in range(1, net.n_nodes):
            for x, y in itertools.combinations(nbrs[node], 2):
                if full.branch_kind[x] == 0 and full.branch_kind[y] == 0 and full.branch_kind[node] == 0:
                    continue  # minimal-network junctions are not grown
                u, w = net.points[x] - net.points[node], net.points[y] - net.points[node]
                c = u @ w / np.linalg.norm(u) / np.linalg.norm(w)
                worst = min(worst, float(np.degrees(np.arccos(np.clip(c, -1, 1)))))
        return worst

    assert min_angle(grown["angle"]) >= 45.0 - 1e-6
    assert min_angle(grown["lat"]) < 45.0  # the limit is what made the difference


def test_same_seed_same_network_other_seed_other_network(synth, grown):
    _, system, minimal, _, target = synth
    again = grow_full_network(system, minimal, target, FullNetworkConfig())
    ref = grown["length"].network
    np.testing.assert_array_equal(again.network.heart_node, ref.heart_node)
    np.testing.assert_array_equal(again.network.parent, ref.parent)
    other = grow_full_network(system, minimal, target, FullNetworkConfig(seed=3))
    assert other.network.n_nodes != ref.n_nodes or (other.network.heart_node != ref.heart_node).any()


def test_candidates_without_a_target_are_left_out(synth):
    heart, system, minimal, _, target = synth
    holey = target.copy()
    holey[heart.rt > 0.5] = np.nan  # e.g. a LAT map that covers half of the heart
    full = grow_full_network(system, minimal, holey, FullNetworkConfig(intermediate_cost="lat"))
    assert full.stats["pmj_without_target"] > 0
    cand = full.candidates
    assert np.isfinite(cand.target_lat).all() and (heart.rt[cand.heart_node] <= 0.5).all()
    assert np.isfinite(full.lat_error[cand.network_node[cand.connected]]).all()
    roots = minimal.pmj_nodes  # a root without a target keeps its time, its error is unknown
    np.testing.assert_array_equal(np.isnan(full.lat_error[roots]), np.isnan(holey[minimal.heart_node[roots]]))


def test_bad_inputs_raise_config_errors(synth):
    _, system, minimal, _, target = synth
    with pytest.raises(ConfigError, match="target_lat"):
        grow_full_network(system, minimal, target[:-1])
    simultaneous = system.minimal_network(_root_set(system), ConductionConfig(mode="simultaneous"))
    with pytest.raises(ConfigError, match="mode"):
        grow_full_network(system, simultaneous, target)
    with pytest.raises(ConfigError, match="lat_offset_ms"):
        grow_full_network(system, minimal, target, lat_offset_ms="median")


# --------------------------------------------------------------------------- configuration
def test_shipped_toml_is_the_paper_default():
    cfg = FullNetworkConfig.from_toml(ROOT / "models" / "conduction" / "full-network.toml")
    default = FullNetworkConfig()
    assert cfg.as_dict() == default.as_dict()
    assert (cfg.dense_spacing_mm, cfg.sparse_spacing_mm, cfg.branch_length_mm) == (5.0, 10.0, 8.0)
    assert (cfg.n_intermediate, cfg.n_active, cfg.connection_rate, cfg.lat_error_ms) == (
        20,
        200,
        25,
        2.0,
    )


@pytest.mark.parametrize(
    "body, field",
    [
        ("[full_network]\nn_activ = 200\n", "n_activ"),
        ("[full_network]\nn_active = 0\n", "n_active"),
        ("[full_network]\nlat_error_ms = -1.0\n", "lat_error_ms"),
        ("[full_network]\nmax_ab = 1.5\n", "max_ab"),
        ("[full_network]\nconnection_rate = 2.5\n", "connection_rate"),
        ('[full_network]\nbranch_length_mm = "8"\n', "branch_length_mm"),
        ('[full_network]\nintermediate_cost = "shortest"\n', "intermediate_cost"),
        ("[full_network]\nmin_bifurcation_angle_deg = 200\n", "min_bifurcation_angle_deg"),
        ("[full_network]\nprune = 1\n", "prune"),
        ("[full_network]\nactive_branch_length_mm = -8.0\n", "active_branch_length_mm"),
        ('[conduction]\nname = "x"\n', "full_network"),
        ("[full_network\n", "full_network"),
    ],
)
def test_config_errors_name_file_and_field(tmp_path, body, field):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ConfigError) as err:
        FullNetworkConfig.from_toml(path)
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)


def test_table_inside_a_larger_file(tmp_path):
    path = tmp_path / "both.toml"
    path.write_text("[conduction]\nname = 'pk200'\n\n[full_network]\nseed = 4\nlat_error_ms = 1.5\n")
    cfg = FullNetworkConfig.from_toml(path)
    assert cfg.seed == 4 and cfg.lat_error_ms == 1.5 and cfg.source == str(path)


# --------------------------------------------------------------------------- export
def test_summary_is_json_ready(grown):
    import json

    back = json.loads(json.dumps(grown["length"].summary()))
    assert back["config"]["n_active"] == 200 and back["pmj_candidates"] > 0
    assert set(back["pmj_density_per_mm2"]) == {"lv_dense", "lv_sparse", "rv_dense", "rv_sparse"}


def test_text_export_round_trips(grown, tmp_path):
    net = grown["lat"].network
    back = read_network_text(write_network_text(net, tmp_path / "full.txt"))
    np.testing.assert_array_equal(back.points, net.points)
    np.testing.assert_array_equal(back.lat, net.lat)
    np.testing.assert_array_equal(back.edges, net.edges)
    np.testing.assert_array_equal(back.pmjs, net.pmj_nodes)
    np.testing.assert_array_equal(back.heart_node, net.heart_node)


def test_full_network_vtp_has_the_fields_and_every_edge_once(grown, tmp_path):
    full = grown["lat"]
    net = full.network
    root = ET.parse(write_full_network_vtp(full, tmp_path / "full_network.vtp")).getroot()
    piece = root.find("PolyData/Piece")
    arrays = {a.get("Name"): np.array([float(x) for x in (a.text or "").split()]) for a in piece.iter("DataArray")}
    assert int(piece.get("NumberOfPoints")) == net.n_nodes
    for name in ("lat", "ventricle", "is_pmj", "target_lat", "lat_error", "generation"):
        assert arrays[name].size == net.n_nodes, name
    np.testing.assert_allclose(arrays["lat"], net.lat)
    np.testing.assert_array_equal(arrays["is_pmj"].astype(bool), net.is_pmj)
    np.testing.assert_array_equal(np.isnan(arrays["lat_error"]), ~net.is_pmj)
    np.testing.assert_allclose(arrays["lat_error"][net.is_pmj], full.lat_error[net.is_pmj])
    conn, off = arrays["connectivity"].astype(int), arrays["offsets"].astype(int)
    pairs = set()
    for chain in np.split(conn, off[:-1]):
        for a, b in itertools.pairwise(chain):
            pairs.add((min(a, b), max(a, b)))
    assert pairs == {(min(a, b), max(a, b)) for a, b in net.edges.tolist()}


def _monoalg3d_scan(text: str):
    """Read a file the way MonoAlg3D's readers scan it (whitespace tokens): skip to ``POINTS``,
    read the count and the coordinates, skip to ``LINES`` / ``VERTICES`` and read the cells, and
    for point data skip to each ``float`` keyword and read one value per point."""
    tok = text.split()
    i = tok.index("POINTS")
    n = int(tok[i + 1])
    pts = np.array(tok[i + 3 : i + 3 + 3 * n], dtype=float).reshape(n, 3)
    out = {"points": pts}
    if "LINES" in tok:
        j = tok.index("LINES")
        e = int(tok[j + 1])
        cells = np.array(tok[j + 3 : j + 3 + 3 * e], dtype=int).reshape(e, 3)
        out["sizes"], out["lines"] = cells[:, 0], cells[:, 1:]
    if "VERTICES" in tok:
        j = tok.index("VERTICES")
        v = int(tok[j + 1])
        cells = np.array(tok[j + 3 : j + 3 + 2 * v], dtype=int).reshape(v, 2)
        out["sizes"], out["vertices"] = cells[:, 0], cells[:, 1]
    if "POINT_DATA" in tok:
        k = tok.index("POINT_DATA")
        floats = [m for m in range(k, len(tok)) if tok[m] == "float"]
        out["rpmj"] = np.array(tok[floats[0] + 1 : floats[0] + 1 + n], dtype=float)
        out["nmin"] = np.array(tok[floats[1] + 1 : floats[1] + 1 + n], dtype=int)  # read as %u
    return out


def test_monoalg3d_files_parse_back_in_micrometres(grown, tmp_path):
    net = grown["lat"].network
    p_net = write_monoalg3d_network(net, tmp_path / "network.vtk")
    p_pmj = write_monoalg3d_pmjs(net, tmp_path / "pmjs.vtk", rpmj_kohm=1000.0, nmin_pmj=10)
    text = p_net.read_text()
    assert text.startswith("# vtk DataFile Version") and "DATASET POLYDATA" in text
    assert "POINT_DATA" not in text  # MonoAlg3D would take it for conductivities
    got = _monoalg3d_scan(text)
    np.testing.assert_allclose(got["points"], net.points * 1000.0, rtol=1e-8, atol=1e-3)  # um
    assert (got["sizes"] == 2).all()
    np.testing.assert_array_equal(got["lines"], net.edges)
    pm = _monoalg3d_scan(p_pmj.read_text())
    pmj = net.pmj_nodes
    assert pm["points"].shape == (pmj.size, 3)
    np.testing.assert_allclose(pm["points"], net.points[pmj] * 1000.0, rtol=1e-8, atol=1e-3)
    np.testing.assert_array_equal(pm["vertices"], np.arange(pmj.size))
    np.testing.assert_array_equal(pm["rpmj"], np.full(pmj.size, 1000.0))
    np.testing.assert_array_equal(pm["nmin"], np.full(pmj.size, 10))
    ours = read_legacy_polydata(p_pmj)
    np.testing.assert_array_equal(ours.fields["Rpmj"], pm["rpmj"])
    np.testing.assert_array_equal(read_legacy_polydata(p_net).lines, net.edges)


# --------------------------------------------------------------------------- DTI004
@pytest.mark.slow  # about 40 s on 2 cores (mesh, lead field, two Eikonal + ECG runs, growth)
def test_dti004_full_network_reproduces_the_root_set_qrs():
    if not DTI004.exists():
        pytest.skip(f"DTI004 data not found at {DTI004}")
    from purkinfer.forward import Simulator
    from purkinfer.subjects import load_subject

    heart = load_subject("dti004").heart
    system = PurkinjeSystem(heart)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    minimal = system.minimal_network(np.r_[lv[[2, 9, 17, 25]], rv[[1, 6]]], PK200)
    sim = Simulator(heart, normalise=False, align_onset=False)

    def run(nodes, times):
        s = sim.simulate(SPEEDS, torch.as_tensor(nodes)[None], torch.as_tensor(times, dtype=torch.float32)[None])
        return s.lat[0].numpy().astype(np.float64), s.ecg.data[0].numpy().astype(np.float64)

    target, ecg_roots = run(minimal.heart_node[minimal.is_pmj], minimal.lat[minimal.is_pmj])
    full = grow_full_network(system, minimal, target, FullNetworkConfig())
    _, ecg_full = run(full.pmj_heart_nodes, full.pmj_times)
    pcc = np.mean([np.corrcoef(a, b)[0, 1] for a, b in zip(ecg_roots, ecg_full)])
    assert pcc >= 0.95
    d = full.stats["pmj_density_per_mm2"]
    assert d["lv_dense"] > d["lv_sparse"] and d["rv_dense"] > d["rv_sparse"]
    assert full.stats["pmj_within_threshold_fraction"] >= 0.5
