"""Conduction system against analytic truth on a two-cylinder 'heart'.

Each ventricle is a thick-walled cylinder (radius R, length L, structured tetrahedral mesh); its
endocardium is the inner surface with ab = z / L and rt = azimuth / 2 pi. On the unrolled cylinder
geodesics are straight lines, so every rule's His->node length has a closed form:

- bundle: the straight meridian from (ab 1, rt_b) to (ab 0, rt_b), length L;
- nodes reached along a mesh row (RV rib cage; LV apex, ab < 0.4) lie at (L - z) + n * chord,
  exactly (n circumferential edges of length 2 R sin(pi / n_phi));
- other nodes: a straight line in the unrolled plane from the nearest point of the allowed part of
  the bundle (or from the waypoint) -- the graph length lies between that and the metrication
  bound of this triangulation (measured 11.6 % worst case for random pairs).
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse import csgraph

from purkinfer.conduction import (
    DEFAULT_RULES,
    Box,
    ConductionConfig,
    PurkinjeSystem,
    Rule,
    RuleTable,
    length_from_his,
)
from purkinfer.conduction.rules import bundle_part, rules_from_dict
from purkinfer.conduction.surface_graph import ventricle_graph
from purkinfer.conduction.tree import BRANCH, TRUNK
from purkinfer.errors import ConfigError, GeometryError
from purkinfer.geometry.heart import Heart

R, L, WALL, N_PHI, N_Z = 20.0, 60.0, 4.0, 96, 61
CHORD = 2 * R * np.sin(np.pi / N_PHI)
METRICATION = 1.12

_KUHN = []
for _perm in itertools.permutations(range(3)):
    _v, _tet = [0, 0, 0], [0]
    for _ax in _perm:
        _v[_ax] = 1
        _tet.append(_v[0] + 2 * _v[1] + 4 * _v[2])
    _KUHN.append(_tet)
_KUHN = np.array(_KUHN)


def cylinder_heart(n_r: int = 3, gap: float = 30.0) -> Heart:
    """Two thick-walled cylinders (LV at x = 0, RV beside it), mm, structured Kuhn tetrahedra
    mirrored cell by cell so face diagonals alternate (and still match across faces)."""
    nodes, tv, ab, rt, tm, tets, centres = [], [], [], [], [], [], []
    offset = 0
    for ventricle, x0 in ((0, 0.0), (1, 2 * (R + WALL) + gap)):
        r = np.linspace(R, R + WALL, n_r)
        phi = np.arange(N_PHI) * 2 * np.pi / N_PHI
        z = np.linspace(0.0, L, N_Z)
        rr, pp, zz = np.meshgrid(r, phi, z, indexing="ij")
        xyz = np.stack([x0 + rr * np.cos(pp), rr * np.sin(pp), zz], -1).reshape(-1, 3)
        idx = np.arange(rr.size).reshape(rr.shape)
        i, j, k = np.meshgrid(np.arange(n_r - 1), np.arange(N_PHI), np.arange(N_Z - 1), indexing="ij")
        i, j, k = i.ravel(), j.ravel(), k.ravel()
        corner = np.empty((i.size, 8), np.int64)
        for b in range(8):
            dx, dy, dz = b & 1, (b >> 1) & 1, (b >> 2) & 1
            dx = np.where(i % 2 == 1, 1 - dx, dx)
            dy = np.where(j % 2 == 1, 1 - dy, dy)
            dz = np.where(k % 2 == 1, 1 - dz, dz)
            corner[:, b] = idx[i + dx, (j + dy) % N_PHI, k + dz]
        tets.append(corner[:, _KUHN].reshape(-1, 4) + offset)
        nodes.append(xyz)
        tv.append(np.full(len(xyz), ventricle))
        ab.append((zz / L).ravel())
        rt.append((pp / (2 * np.pi)).ravel())
        tm.append((1 - (rr - R) / WALL).ravel())
        centres.append(np.tile([x0, 0.0, 0.0], (len(xyz), 1)))
        offset += len(xyz)
    nodes = np.concatenate(nodes)
    tv, ab, rt, tm = (np.concatenate(a).astype(float) for a in (tv, ab, rt, tm))
    er = nodes - np.concatenate(centres)
    er[:, 2] = 0
    er /= np.linalg.norm(er, axis=1, keepdims=True)
    ez = np.tile([0.0, 0.0, 1.0], (len(nodes), 1))
    inner = tm > 1 - 1e-9
    return Heart(
        nodes=nodes,
        fibre=ez,
        sheet=er,
        normal=np.cross(ez, er),
        ab=ab,
        rt=np.clip(rt, 0, 1),
        tm=tm,
        tv=tv,
        lv_endocardium=inner & (tv == 0),
        rv_endocardium=inner & (tv == 1),
        tetrahedra=np.concatenate(tets),
        name="cylinders",
        source="cylinder fixture",
    )


@pytest.fixture(scope="module")
def heart():
    return cylinder_heart()


@pytest.fixture(scope="module")
def system(heart):
    return PurkinjeSystem(heart, lv_spacing_mm=15.0, rv_spacing_mm=25.0)


def _unrolled(tree, local):
    """(x, z) in the unrolled plane (mm), x = R * azimuth."""
    return tree.graph.rt[local] * 2 * np.pi * R, tree.graph.ab[local] * L


def _circ(dx):
    dx = np.abs(dx) % (2 * np.pi * R)
    return np.minimum(dx, 2 * np.pi * R - dx)


def test_bundle_is_the_straight_meridian(system):
    for tree in system.trees.values():
        b = tree.bundle
        assert b.length_mm == pytest.approx(L, abs=1e-9)
        assert np.ptp(tree.graph.rt[b.path]) == 0.0  # one rt all the way down
        assert tree.graph.ab[b.his] == 1.0 and tree.graph.ab[b.apex] == 0.0
        assert abs(tree.graph.rt[b.his] - 0.85) <= 0.5 / N_PHI


def test_row_reached_nodes_have_exact_lengths(system):
    """RV rib cage and LV apex: His offset (L - z) plus n circumferential chords, exactly."""
    names = DEFAULT_RULES.names
    checked = 0
    for code, rule in ((1, "rv_ribcage"), (0, "lv_apical_septal")):
        tree = system.trees[code]
        sel = np.flatnonzero((tree.rule == names.index(rule)) & (tree.kind == BRANCH))
        if rule == "lv_apical_septal":
            sel = sel[tree.graph.ab[sel] < 0.4]
        x, z = _unrolled(tree, sel)
        xb = tree.graph.rt[tree.bundle.his] * 2 * np.pi * R
        steps = np.rint(_circ(x - xb) / (2 * np.pi * R / N_PHI))
        expect = (L - z) + steps * CHORD
        np.testing.assert_allclose(tree.distance_mm[sel], expect, rtol=0, atol=1e-9)
        checked += sel.size
    assert checked > 1000


@pytest.mark.parametrize(
    "rule, code, via, bundle_top",
    [
        ("lv_apical_septal", 0, None, 0.4),
        ("rv_septal_paraseptal", 1, None, 0.2),
        ("lv_paraseptal_anterior", 0, (0.4, 0.6), 0.4),
        ("lv_paraseptal_posterior", 0, (0.4, 0.1), 0.4),
        ("lv_freewall", 0, (0.4, 0.35), 0.4),
    ],
)
def test_routed_lengths_match_unrolled_geodesics(system, rule, code, via, bundle_top):
    _check_unrolled_lengths(system.trees[code], rule, via, bundle_top)


def _check_unrolled_lengths(tree, rule, via, bundle_top):
    """Branch lengths of ``rule`` against the straight lines of the unrolled cylinder, leaving the
    bundle at ab ``bundle_top`` (the lowest bundle node the rule may use) or from waypoint ``via``."""
    sel = np.flatnonzero((tree.rule == DEFAULT_RULES.names.index(rule)) & (tree.kind == BRANCH))
    sel = sel[tree.graph.ab[sel] >= bundle_top + 0.05]
    assert sel.size > 50
    x, z = _unrolled(tree, sel)
    xb = tree.graph.rt[tree.bundle.his] * 2 * np.pi * R
    ztop = bundle_top * L
    if via is None:  # straight line from the top of the allowed bundle part
        offset, eu = L - ztop, np.hypot(_circ(x - xb), z - ztop)
    else:  # bundle down to ztop, along the row to the waypoint, then straight
        w = tree.graph.nearest(*via)
        xw, zw = _unrolled(tree, w)
        offset = (L - zw) + np.rint(_circ(xw - xb) / (2 * np.pi * R / N_PHI)) * CHORD
        eu = np.hypot(_circ(x - xw), z - zw)
    got = tree.distance_mm[sel]
    assert np.all(got >= offset + eu * np.cos(np.pi / N_PHI) - 1e-9)  # chords are shorter than arcs
    assert np.all(got <= offset + eu * METRICATION + 1e-9)
    assert np.median((got - offset) / eu) < 1.10


def test_trunk_nodes_take_their_trunk_length(system):
    for tree in system.trees.values():
        on = np.flatnonzero(tree.kind == TRUNK)
        for local in on:
            path = tree.path(local)
            seg = np.linalg.norm(np.diff(tree.graph.xyz[path], axis=0), axis=1).sum()
            assert tree.distance_mm[local] == pytest.approx(seg, abs=1e-9)


def test_every_eligible_node_has_a_simple_path(system):
    for tree in system.trees.values():
        assert tree.unreachable.sum() == 0
        assert np.isfinite(tree.distance_mm[tree.eligible]).all()
        bundle = set(tree.bundle.path.tolist())
        rng = np.random.default_rng(1)
        for local in rng.choice(np.flatnonzero(tree.eligible), 200, replace=False):
            path = tree.path(local)
            assert path[0] == tree.bundle.his and path[-1] == local
            assert len(set(path.tolist())) == len(path)  # no node twice: no U-turn
            steps = np.linalg.norm(np.diff(tree.graph.xyz[path], axis=0), axis=1)
            assert tree.distance_mm[local] == pytest.approx(steps.sum(), abs=1e-9)
            adj = tree.graph.csr[path[:-1], path[1:]]
            assert np.all(np.asarray(adj).ravel() > 0)  # consecutive = mesh edges
            # after leaving the bundle a path never comes back to it
            on_b = np.array([p in bundle for p in path])
            first_off = np.argmin(on_b) if not on_b.all() else len(path)
            assert not on_b[first_off:].any()


def test_candidates_are_a_maximal_poisson_disk_sample(system, heart):
    for code, name, spacing in ((0, "lv", 15.0), (1, "rv", 25.0)):
        tree = system.trees[code]
        nodes = system.candidates[system.candidate_ventricle == code]
        assert nodes.size >= 3
        mask = heart.lv_endocardium if name == "lv" else heart.rv_endocardium
        assert mask[nodes].all() and (heart.ab[nodes] <= 0.8).all()
        local = np.searchsorted(tree.graph.nodes, nodes)
        d = csgraph.dijkstra(tree.graph.csr, directed=False, indices=local)
        pair = d[:, local][~np.eye(local.size, dtype=bool)]
        assert pair.min() >= spacing  # disk condition
        cover = d.min(axis=0)[tree.eligible]
        assert cover.max() < spacing  # maximal: nothing left out


def test_candidates_are_deterministic(heart, system):
    again = PurkinjeSystem(heart, lv_spacing_mm=15.0, rv_spacing_mm=25.0)
    np.testing.assert_array_equal(again.candidates, system.candidates)
    np.testing.assert_array_equal(again.path_length_mm, system.path_length_mm)


def test_root_times_for_each_configuration(system):
    d = system.path_length_mm
    for cfg, want in (
        (ConductionConfig(purkinje_speed=2.0), d / 2.0),
        (ConductionConfig(purkinje_speed=4.0), d / 4.0),
        (ConductionConfig(mode="simultaneous"), np.zeros_like(d)),
    ):
        np.testing.assert_allclose(system.root_times(cfg), want, rtol=1e-12)
    order = np.argsort(d)
    assert np.all(np.diff(system.root_times(ConductionConfig())[order]) >= 0)
    batch = system.root_times_for_speeds([2.0, 4.0])
    assert batch.shape == (2, system.n_candidates)
    np.testing.assert_allclose(batch[1], d / 4.0)


def test_neighbours_are_nearby_same_ventricle_candidates(system):
    nb = system.candidate_neighbours
    assert len(nb) == system.n_candidates
    for i, js in enumerate(nb):
        assert js.size >= 1 and i not in js
        assert np.all(system.candidate_ventricle[js] == system.candidate_ventricle[i])
        d = system.candidate_distance_mm[i, js]
        assert np.all(np.diff(d) >= 0) and np.isfinite(d).all()


def _check_network(system, net, roots, config):
    m = net.n_nodes
    # a tree: M - 1 edges, connected, every node reachable from the junction exactly once
    assert net.edges.shape == (m - 1, 2)
    g = sp.coo_matrix((np.ones(m - 1), (net.edges[:, 0], net.edges[:, 1])), shape=(m, m))
    ncomp, _ = csgraph.connected_components(g, directed=False)
    assert ncomp == 1
    order = csgraph.breadth_first_order(g, 0, directed=True, return_predecessors=False)
    assert order.size == m  # rooted at the junction
    und = {tuple(sorted(e)) for e in net.edges.tolist()}
    assert len(und) == m - 1  # no edge twice
    assert net.ventricle[0] == 2 and net.heart_node[0] == -1
    assert set(net.heart_node[net.is_pmj].tolist()) == set(np.asarray(roots).tolist())
    # per root: length along the network / speed equals its time
    for i in net.pmj_nodes:
        node = int(net.heart_node[i])
        want = system.node_path_length_mm[node]
        got = length_from_his(net, i)
        assert got == pytest.approx(want, rel=1e-9)
        if not config.simultaneous:
            assert net.lat[i] == pytest.approx(want / config.purkinje_speed, rel=0.01)
    assert system.root_time_error_ms(net) < 1.0
    # no U-turns: along each root's network path, heart nodes never repeat
    for i in net.pmj_nodes:
        seen, node = [], int(i)
        while node > 0:
            seen.append(int(net.heart_node[node]))
            node = int(net.parent[node])
        assert len(seen) == len(set(seen))


@pytest.mark.parametrize(
    "config",
    [ConductionConfig(), ConductionConfig(name="pk400", purkinje_speed=4.0), ConductionConfig(name="sim", mode="simultaneous")],
)
def test_minimal_network_is_a_tree_honouring_root_times(system, config):
    roots = [0, 2, 5, system.n_lv, system.n_candidates - 1]
    net = system.minimal_network(roots, config)
    _check_network(system, net, system.candidates[roots], config)
    if config.simultaneous:
        assert np.all(net.lat == 0)
    else:
        # times increase away from the His: each node is later than its parent
        assert np.all(net.lat[net.edges[:, 1]] > net.lat[net.edges[:, 0]])


def test_network_of_all_candidates_and_of_arbitrary_nodes(system, heart):
    net = system.minimal_network(np.arange(system.n_candidates))
    _check_network(system, net, system.candidates, net.config)
    tree = system.trees[0]
    extra = tree.graph.nodes[np.flatnonzero(tree.eligible)[::97]]
    net2 = system.network_for_nodes(extra)
    _check_network(system, net2, extra, net2.config)


def test_network_rejects_bad_roots(system, heart):
    with pytest.raises(ConfigError, match="out of range"):
        system.minimal_network([system.n_candidates])
    with pytest.raises(ConfigError, match="at least one"):
        system.minimal_network([])
    top = int(np.flatnonzero(heart.lv_endocardium & (heart.ab > 0.9))[0])
    with pytest.raises(ConfigError, match="no Purkinje path"):
        system.network_for_nodes([top])


def test_rule_regions_cover_the_endocardium_without_undeclared_overlaps(system):
    ab, rt = np.meshgrid(np.linspace(0, 0.8, 161), np.linspace(0, 1, 401, endpoint=False))
    ab, rt = ab.ravel(), rt.ravel()
    for v in ("lv", "rv"):
        DEFAULT_RULES.check_coverage(v, ab, rt)  # raises on gaps / undeclared overlap
        member = DEFAULT_RULES.membership(v, ab, rt)
        assert member.any(axis=0).all()
        assert (DEFAULT_RULES.assign(v, ab, rt) >= 0).all()
    # the only overlap in the default table is the declared one (RV apex: rib cage vs septal)
    m = DEFAULT_RULES.membership("rv", ab, rt)
    both = m.sum(axis=0) > 1
    assert both.any() and (ab[both] < 0.2).all()
    for tree in system.trees.values():
        assert (tree.rule[tree.eligible] >= 0).all()


def test_rule_table_validation_names_the_problem():
    gap = RuleTable(rules=(Rule("lv_low", "lv", (Box(ab=(0.0, 0.4)),)),), source="gap.toml")
    with pytest.raises(ConfigError, match="gap.toml.*served by no rule"):
        gap.check_coverage("lv", np.array([0.1, 0.6]), np.array([0.0, 0.0]))
    overlap = RuleTable(rules=(Rule("a", "lv", (Box(),)), Rule("b", "lv", (Box(ab=(0.0, 0.5)),))), source="o.toml")
    with pytest.raises(ConfigError, match="'b' overlaps 'a'"):
        overlap.check_coverage("lv", np.array([0.1]), np.array([0.3]))
    with pytest.raises(ConfigError, match="yields_to"):
        RuleTable(rules=(Rule("a", "lv", (Box(),), yields_to=("z",)),))
    with pytest.raises(ConfigError, match="attach"):
        RuleTable(rules=(Rule("a", "lv", (Box(),), attach="closest"),))


def test_rules_apply_as_written_where_nothing_is_empty(system):
    assert system.adaptations == ()
    assert all(tree.adaptations == [] for tree in system.trees.values())


@pytest.fixture(scope="module")
def cut_heart(heart):
    """The cylinders with the endocardium cut at mid-height (kept where ab >= 0.5), as a surface
    that stops short of the apex: no bundle node below ab 0.5, no node near the ab 0.4 waypoints."""
    keep = heart.ab >= 0.5
    return heart.replace(lv_endocardium=heart.lv_endocardium & keep, rv_endocardium=heart.rv_endocardium & keep)


@pytest.fixture(scope="module")
def cut_system(cut_heart):
    return PurkinjeSystem(cut_heart, lv_spacing_mm=15.0, rv_spacing_mm=25.0)


def test_a_cut_endocardium_adapts_each_empty_bundle_part_and_waypoint(cut_system):
    """Each rule whose bundle part lies below ab 0.5 leaves from the bundle's lowest node (ab 0.5);
    each ab 0.4 waypoint snaps to the rim node of nearest rt (the mesh has rt = k / 96)."""
    rim = 0.5
    expected = [
        ("lv_apical_septal", "lv", "bundle_ab", (0.0, 0.4), (rim, rim)),
        ("lv_paraseptal_anterior", "lv", "bundle_ab", (0.0, 0.4), (rim, rim)),
        ("lv_paraseptal_anterior", "lv", "via[0]", (0.4, 0.6), (rim, 58 / 96)),
        ("lv_paraseptal_posterior", "lv", "bundle_ab", (0.0, 0.4), (rim, rim)),
        ("lv_paraseptal_posterior", "lv", "via[0]", (0.4, 0.1), (rim, 10 / 96)),
        ("lv_freewall", "lv", "bundle_ab", (0.0, 0.4), (rim, rim)),
        ("lv_freewall", "lv", "via[0]", (0.4, 0.35), (rim, 34 / 96)),
        ("rv_septal_paraseptal", "rv", "bundle_ab", (0.0, 0.2), (rim, rim)),
    ]
    got = cut_system.adaptations
    assert [(a.rule, a.ventricle, a.field, a.requested) for a in got] == [e[:4] for e in expected]
    for a, e in zip(got, expected):
        assert a.used == pytest.approx(e[4], abs=1e-9)
    assert "bundle spans ab [0.500, 1.000]" in got[0].reason
    assert cut_system.unreachable == {"lv": 0, "rv": 0}
    for tree in cut_system.trees.values():
        assert tree.graph.ab[tree.bundle.apex] == rim
        assert np.isfinite(tree.distance_mm[tree.eligible]).all()
    rv = cut_system.trees[1]
    served = (rv.rule == DEFAULT_RULES.names.index("rv_septal_paraseptal")) & (rv.kind == BRANCH)
    assert served.sum() > 100 and np.all(rv.origin[served] == rv.bundle.apex)


@pytest.mark.parametrize(
    "rule, code, via",
    [
        ("lv_apical_septal", 0, None),
        ("rv_septal_paraseptal", 1, None),
        ("lv_paraseptal_anterior", 0, (0.4, 0.6)),
        ("lv_paraseptal_posterior", 0, (0.4, 0.1)),
        ("lv_freewall", 0, (0.4, 0.35)),
    ],
)
def test_adapted_rules_route_along_unrolled_geodesics(cut_system, rule, code, via):
    """On the cut cylinder the branches leave the bundle at the rim (ab 0.5), the waypoint legs run
    along the rim row: the same closed forms as on the whole cylinder, with the bundle ending at 0.5."""
    _check_unrolled_lengths(cut_system.trees[code], rule, via, 0.5)


def test_an_empty_region_serves_no_node_and_changes_nothing(heart, system):
    cap = Rule("lv_basal_cap", "lv", (Box(ab=(0.85, 1.0)),), bundle_ab=(0.9, 1.0))  # above max_ab 0.8
    table = RuleTable(rules=(cap, *DEFAULT_RULES.rules), source="cap.toml")
    s = PurkinjeSystem(heart, rules=table, lv_spacing_mm=15.0, rv_spacing_mm=25.0)
    (a,) = s.adaptations
    assert (a.rule, a.ventricle, a.field, a.requested, a.used) == (
        "lv_basal_cap",
        "lv",
        "region",
        (((0.85, 1.0), (0.0, 1.0)),),
        None,
    )
    np.testing.assert_array_equal(s.candidates, system.candidates)
    np.testing.assert_array_equal(s.node_path_length_mm, system.node_path_length_mm)
    assert json.loads(json.dumps(a.as_dict()))["requested"] == [[[0.85, 1.0], [0.0, 1.0]]]
    assert str(a).startswith(
        "rule 'lv_basal_cap' (LV): field 'region': requested [[[0.850, 1.000], [0.000, 1.000]]], "
        "used nothing: no eligible LV endocardial node"
    )


def test_bundle_part_falls_back_to_the_nearest_bundle_nodes():
    bab = np.array([1.0, 0.7, 0.45, 0.3, 0.3])
    inside, none = bundle_part(Rule("a", "lv", (Box(),), bundle_ab=(0.0, 0.5)), bab)
    assert none is None and inside.tolist() == [False, False, True, True, True]
    low, a = bundle_part(Rule("a", "rv", (Box(),), bundle_ab=(0.0, 0.2)), bab)
    assert low.tolist() == [False, False, False, True, True]
    assert (a.field, a.ventricle, a.requested, a.used) == ("bundle_ab", "rv", (0.0, 0.2), (0.3, 0.3))
    gap, b = bundle_part(Rule("a", "lv", (Box(),), bundle_ab=(0.5, 0.6)), bab)
    assert gap.tolist() == [False, False, True, False, False] and b.used == (0.45, 0.45)  # 0.05 below vs 0.1 above


def test_a_ventricle_without_a_bundle_stops_with_the_file_and_field(heart):
    with pytest.raises(ConfigError, match="t.toml: field 'landmarks': the His point and the apex point coincide"):
        rules_from_dict(
            {"landmarks": {"his": [0.5, 0.85], "apex": [0.5, 0.85]}, "rules": [{"name": "all", "ventricle": "lv", "region": {}}]},
            source="t.toml",
        )
    ring = heart.ab == 0.5  # one row of nodes: both landmarks snap to the same node
    flat = heart.replace(lv_endocardium=heart.lv_endocardium & ring)
    with pytest.raises(GeometryError, match="cylinder fixture: field 'lv_endocardium': the His point .* same node"):
        PurkinjeSystem(flat)
    lv_only = RuleTable(rules=tuple(r for r in DEFAULT_RULES.rules if r.ventricle == "lv"), source="lv.toml")
    with pytest.raises(ConfigError, match="lv.toml on cylinder fixture: field 'rules': .* RV endocardial nodes"):
        PurkinjeSystem(heart, rules=lv_only)


def test_a_changed_rule_changes_the_tree(heart):
    """Users can re-route without code: send the LV free wall through a different waypoint."""
    rules = list(DEFAULT_RULES.rules)
    i = DEFAULT_RULES.names.index("lv_freewall")
    rules[i] = Rule("lv_freewall", "lv", rules[i].region, bundle_ab=(0.0, 0.4), via=((0.6, 0.35),))
    alt = RuleTable(rules=tuple(rules))
    a = PurkinjeSystem(heart, rules=alt)
    tree = a.trees[0]
    sel = np.flatnonzero((tree.rule == i) & (tree.kind == BRANCH))
    w = tree.graph.nearest(0.6, 0.35)
    for local in sel[::50]:
        assert w in tree.path(local)


def test_node_cloud_falls_back_to_knn_graph(heart):
    cloud = heart.replace(tetrahedra=None)
    g = ventricle_graph(cloud, "lv")
    assert not g.from_mesh and g.main.all()
    s = PurkinjeSystem(cloud)
    assert s.n_lv >= 3 and s.n_rv >= 1


@pytest.mark.parametrize("tol_ms", [0.0, 2.0, 1e9])
def test_touching_paths_join_only_within_the_tolerance(system, heart, tol_ms):
    from purkinfer.conduction.network import build_network

    roots = [
        (int(c), int(np.searchsorted(system.trees[int(c)].graph.nodes, n)))
        for c, n in zip(system.candidate_ventricle, system.candidates)
    ]
    cfg = ConductionConfig()
    net = build_network(system.trees, heart.nodes, roots, cfg, merge_tolerance_ms=tol_ms, merge_tolerance_rel=1.0)
    _check_network_shape(net)
    err = system.root_time_error_ms(net)
    assert err <= tol_ms + 1e-9
    for i in net.pmj_nodes:  # node times stay consistent with the cable geometry
        assert net.lat[i] == pytest.approx(length_from_his(net, i) / cfg.purkinje_speed, abs=1e-9)
    exact = system.minimal_network(np.arange(system.n_candidates), cfg, merge_tolerance_ms=0.0)
    assert exact.crossings >= net.crossings
    if tol_ms == 0.0:
        assert err < 1e-9
    if tol_ms == 1e9:
        assert net.crossings == 0 and err > 1.0  # joining everything costs time: the tolerance matters


def _check_network_shape(net):
    m = net.n_nodes
    g = sp.coo_matrix((np.ones(m - 1), (net.edges[:, 0], net.edges[:, 1])), shape=(m, m))
    assert csgraph.connected_components(g, directed=False)[0] == 1
    assert csgraph.breadth_first_order(g, 0, directed=True, return_predecessors=False).size == m
    for i in net.pmj_nodes:
        seen, node = [], int(i)
        while node > 0:
            seen.append(int(net.heart_node[node]))
            node = int(net.parent[node])
        assert len(seen) == len(set(seen))


def test_neighbour_matrix_matches_a_brute_force_ranking(system):
    k = 4
    nb = system.neighbour_matrix(k)
    assert nb.shape == (system.n_candidates, k)
    for i in range(system.n_candidates):
        tree = system.trees[int(system.candidate_ventricle[i])]
        same = np.flatnonzero(
            (system.candidate_ventricle == system.candidate_ventricle[i]) & (np.arange(system.n_candidates) != i)
        )
        loc = np.searchsorted(tree.graph.nodes, system.candidates)
        d = csgraph.dijkstra(tree.graph.csr, directed=False, indices=loc[i])[loc[same]]
        want = same[np.argsort(d, kind="stable")][:k]
        got = nb[i][nb[i] >= 0]
        np.testing.assert_allclose(np.sort(d)[: got.size], system.candidate_distance_mm[i, got])
        assert set(got.tolist()) <= set(same.tolist()) and got.size <= want.size


def test_from_config_uses_its_spacings(heart):
    cfg = ConductionConfig(lv_spacing_mm=20.0, rv_spacing_mm=30.0)
    s = PurkinjeSystem.from_config(heart, cfg)
    assert s.spacing_mm == {"lv": 20.0, "rv": 30.0}
