"""Twin export to MonoAlg3D and openCARP (purkinfer.monodomain.export), parsed back independently.

Independent checks: the .ini is read with configparser, the MonoAlg3D mesh / fibre / stimulus /
legacy-VTK files with small parsers written here from MonoAlg3D's formats, the openCARP files
with purkinfer's openCARP reader (geometry.loaders_opencarp, written before and apart from the
exporter); expected values come from the VoxelGrid, the network and the Conductivity directly.
"""

from __future__ import annotations

import configparser

import numpy as np
import pytest

from purkinfer.conduction import ConductionConfig, PurkinjeSystem
from purkinfer.errors import ConfigError
from purkinfer.geometry.loaders_opencarp import read_elem, read_lon, read_pts, read_vtx
from purkinfer.geometry.synthetic import synthetic_biventricle
from purkinfer.monodomain import Conductivity, Stimulus, VoxelGrid, spheres, transmural_labels
from purkinfer.monodomain.export import write_monoalg3d, write_opencarp

SIGMA = Conductivity(0.31, 0.12, 0.08, endo_factor=2.5)  # S/m
SIGMA_PK = 1.9  # S/m


@pytest.fixture(scope="module")
def twin():
    heart = synthetic_biventricle(4.0)
    grid = VoxelGrid.from_heart(heart, 3.0)
    system = PurkinjeSystem(heart)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    network = system.minimal_network(np.r_[lv[[0, len(lv) // 2]], rv[[0]]], ConductionConfig())
    pmj_points = network.points[network.pmj_nodes]
    stimuli = spheres(grid, pmj_points, network.lat[network.pmj_nodes], radius=4.0)
    his = Stimulus(np.arange(25), 0.0, 4.0, 40.0, "his")
    return grid, network, stimuli, his


def _legacy_vtk(path):
    """{'points': (M, 3), 'lines'/'vertices': lists, field name -> values} of an ASCII legacy VTK."""
    tok = path.read_text().split("\n")
    out, i = {}, 0
    while i < len(tok):
        words = tok[i].split()
        if words and words[0] == "POINTS":
            m = int(words[1])
            out["points"] = np.array([[float(v) for v in tok[i + 1 + k].split()] for k in range(m)])
            i += m
        elif words and words[0] in ("LINES", "VERTICES"):
            m = int(words[1])
            out[words[0].lower()] = [[int(v) for v in tok[i + 1 + k].split()] for k in range(m)]
            i += m
        elif len(words) == 4 and words[1] == "1" and words[0] in ("Rpmj", "Nmin_pmj"):
            m = int(words[2])
            out[words[0]] = np.array([float(tok[i + 1 + k]) for k in range(m)])
            i += m
        i += 1
    return out


# ------------------------------------------------------------------------------------------ MonoAlg3D
def test_monoalg3d_input_set_parses_back_in_micrometres(twin, tmp_path):
    grid, network, stimuli, his = twin
    paths = write_monoalg3d(
        tmp_path / "ma3d",
        grid,
        SIGMA,
        network=network,
        purkinje_sigma=SIGMA_PK,
        r_pmj=500.0,
        n_pmj=20,
        stimuli=stimuli,
        his=his,
        tissue_model="bueno_orovio",
        purkinje_model="trovato2020",
        dt=0.02,
        t_end=150.0,
    )
    ini = configparser.ConfigParser(interpolation=None)
    ini.read(paths["ini"])
    for section in (
        "main",
        "save_result",
        "update_monodomain",
        "assembly_matrix",
        "linear_system_solver",
        "domain",
        "ode_solver",
        "purkinje",
        "purkinje_ode_solver",
        "purkinje_stim_his",
    ):
        assert ini.has_section(section), section
    # every file the .ini names exists
    named = [ini[s][k] for s in ini.sections() for k in ini[s] if k.endswith("_file") and k != "library_file"]
    assert len(named) == 4 + len(stimuli)  # mesh, fibres, network, PMJs, one stimulus file each
    assert all(__import__("pathlib").Path(p).is_file() for p in named), named
    # units: mS/um = S/m x 1e-3; um; ms; beta 0.14 1/um
    a = ini["assembly_matrix"]
    assert float(a["sigma_l"]) == pytest.approx(0.31e-3) and float(a["sigma_t"]) == pytest.approx(0.12e-3)
    assert float(a["sigma_n"]) == pytest.approx(0.08e-3) and float(a["sigma_purkinje"]) == pytest.approx(1.9e-3)
    assert float(a["fast_endo_layer_scale"]) == pytest.approx(2.5)
    assert "fast_endocardium" in a["main_function"]
    assert float(ini["main"]["dt_pde"]) == 0.02 and float(ini["main"]["simulation_time"]) == 150.0
    assert float(ini["main"]["beta"]) == pytest.approx(0.14) and float(ini["ode_solver"]["dt"]) == 0.02
    d = ini["domain"]
    assert float(d["start_discretization"]) == pytest.approx(3000.0) and int(d["number_of_points"]) == grid.n_cells
    assert ini["ode_solver"]["library_file"].endswith("libminimal_model.so")
    assert ini["purkinje_ode_solver"]["library_file"].endswith("libtrovato_2020.so")
    assert float(ini["purkinje"]["dx"]) == pytest.approx(100.0) and float(ini["purkinje"]["rpmj"]) == 500.0
    assert int(ini["purkinje"]["nmin_pmj"]) == 20
    assert int(ini["purkinje_stim_his"]["id_limit"]) == 24 and float(ini["purkinje_stim_his"]["current"]) == -40.0

    # mesh: one line per cell, centres in um relative to the grid origin, on MonoAlg3D's lattice
    rows = np.array([[float(v) for v in line.split(",")] for line in paths["mesh"].read_text().splitlines()])
    assert rows.shape == (grid.n_cells, 6 + int(d["num_extra_fields"]))
    np.testing.assert_allclose(rows[:, :3], 1000.0 * (grid.centres - grid.origin), atol=1e-6)
    np.testing.assert_allclose((rows[:, :3] / 3000.0 - 0.5), np.round(rows[:, :3] / 3000.0 - 0.5), atol=1e-9)
    assert np.all(rows[:, 3:6] == 1500.0)
    labels = rows[:, 6].astype(int)
    assert np.array_equal(labels == 3, grid.endocardium) and grid.endocardium.sum() > 0
    expected = transmural_labels(grid.coords["tm"])
    assert np.array_equal(labels[~grid.endocardium], expected[~grid.endocardium])
    # fibres: f s n per mesh line, unit vectors
    fib = np.loadtxt(paths["fibres"])
    assert fib.shape == (grid.n_cells, 9)
    for k in range(3):
        np.testing.assert_allclose(np.linalg.norm(fib[:, 3 * k : 3 * k + 3], axis=1), 1.0, atol=1e-7)
    np.testing.assert_allclose(fib[:, :3], grid.fibre, atol=1e-8)
    # stimuli: count + exact cell centres, current negated
    for k, st in enumerate(stimuli):
        sec = ini[f"stim_{k}"]
        assert float(sec["current"]) == -st.amplitude and float(sec["start"]) == pytest.approx(st.start)
        lines = __import__("pathlib").Path(sec["stim_file"]).read_text().splitlines()
        assert int(lines[0]) == len(lines) - 1 == np.unique(st.cells).size
        xyz = np.array([[float(v) for v in ln.split()] for ln in lines[1:]])
        np.testing.assert_allclose(xyz, 1000.0 * (grid.centres[np.unique(st.cells)] - grid.origin), atol=1e-6)
    # network and PMJs: um in the same shifted frame, every edge, R_PMJ / N_PMJ per PMJ
    net = _legacy_vtk(paths["network"])
    np.testing.assert_allclose(net["points"], 1000.0 * (network.points - grid.origin), rtol=1e-7, atol=1e-3)
    assert sorted(tuple(e[1:]) for e in net["lines"]) == sorted(map(tuple, network.edges.tolist()))
    pmj = _legacy_vtk(paths["pmjs"])
    assert len(pmj["points"]) == len(pmj["vertices"]) == network.pmj_nodes.size
    np.testing.assert_allclose(pmj["points"], 1000.0 * (network.points[network.pmj_nodes] - grid.origin), atol=1e-3)
    assert np.all(pmj["Rpmj"] == 500.0) and np.all(pmj["Nmin_pmj"] == 20)


def test_monoalg3d_roots_only_and_transmural_tor_ord(twin, tmp_path):
    grid, _, stimuli, _ = twin
    paths = write_monoalg3d(tmp_path, grid, SIGMA, stimuli=stimuli, tissue_model="tor_ord", dt=0.01, t_end=100)
    ini = configparser.ConfigParser(interpolation=None)
    ini.read(paths["ini"])
    assert not ini.has_section("purkinje") and "network" not in paths
    assert ini["assembly_matrix"]["main_function"] == "anisotropic_sigma_assembly_matrix_with_fast_endocardium_layer"
    assert ini["ode_solver"]["library_file"].endswith("libToRORd_fkatp_mixed_endo_mid_epi.so")
    assert ini["extra_data"]["main_function"] == "set_extra_data_mixed_torord_fkatp_epi_mid_endo"
    paths = write_monoalg3d(tmp_path, grid, SIGMA, stimuli=stimuli[:1], tissue_model="tor_ord:endo")
    ini = configparser.ConfigParser(interpolation=None)
    ini.read(paths["ini"])
    assert ini["ode_solver"]["library_file"].endswith("libToRORd_fkatp_endo.so") and not ini.has_section("extra_data")


def test_monoalg3d_centres_are_exact_on_its_lattice(tmp_path):
    """0.35 mm x 1000 is not 350 in floating point; MonoAlg3D matches centres exactly."""
    grid = VoxelGrid.box((1.4, 0.7, 0.35), 0.35, origin=(-3.0, 2.0, 1.0))
    paths = write_monoalg3d(tmp_path, grid, SIGMA, stimuli=[Stimulus(np.array([0]), 0.0, 2.0, 50.0)], tissue_model="ms")
    first = paths["mesh"].read_text().splitlines()[0].split(",")
    assert first[:6] == ["175", "175", "175", "175", "175", "175"]
    c = np.array([[float(v) for v in ln.split(",")[:3]] for ln in paths["mesh"].read_text().splitlines()])
    assert np.all(np.mod(c - 175.0, 350.0) == 0.0)


# ------------------------------------------------------------------------------------------ openCARP
def test_opencarp_files_parse_back(twin, tmp_path):
    grid, _, stimuli, _ = twin
    paths = write_opencarp(
        tmp_path / "carp", grid, SIGMA, stimuli=stimuli, tissue_model="tt06:endo", dt=0.01, t_end=120.0, stem="biv"
    )
    pts = read_pts(paths["pts"])
    blocks, tags, order = read_elem(paths["elem"])
    assert [b[0] for b in blocks] == ["hexahedron"] and np.array_equal(order, np.arange(grid.n_cells))
    hexes = blocks[0][1]
    assert hexes.shape == (grid.n_cells, 8)
    corners = {
        tuple(c)
        for c in (grid.ijk[:, None, :] + np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T).reshape(-1, 3).tolist()
    }
    assert len(pts) == len(corners)
    # um = 1000 x mm; node 0 is the cube's lower corner, 1/3/4 step +x/+y/+z (VTK hexahedron order)
    lower = 1000.0 * (grid.origin + grid.ijk * grid.dx)
    np.testing.assert_allclose(pts[hexes[:, 0]], lower, atol=1e-4)
    h = 1000.0 * grid.dx
    for node, step in ((1, (h, 0, 0)), (2, (h, h, 0)), (3, (0, h, 0)), (4, (0, 0, h)), (6, (h, h, h)), (7, (0, h, h))):
        np.testing.assert_allclose(pts[hexes[:, node]] - pts[hexes[:, 0]], np.broadcast_to(step, (grid.n_cells, 3)), atol=1e-4)
    assert np.array_equal(tags == 2, grid.endocardium) and set(np.unique(tags)) == {1, 2}
    f, s = read_lon(paths["lon"], grid.n_cells)
    assert paths["lon"].read_text().splitlines()[0] == "2"
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0, atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, atol=1e-7)
    np.testing.assert_allclose(s, grid.sheet, atol=1e-8)
    par = {}
    for line in paths["par"].read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            key, _, value = line.partition("=")
            par[key.strip()] = value.strip().strip('"')
    assert (tmp_path / "carp" / (par["meshname"].split("/")[-1] + ".pts")).is_file()
    assert float(par["dt"]) == pytest.approx(10.0) and float(par["tend"]) == 120.0  # us, ms
    assert float(par["gregion[0].g_il"]) == pytest.approx(0.31) and float(par["gregion[0].g_in"]) == pytest.approx(0.08)
    assert float(par["gregion[1].g_il"]) == pytest.approx(0.31 * 2.5) and float(par["gregion[1].g_it"]) == pytest.approx(0.3)
    assert par["gregion[1].ID[0]"] == "2" and par["bidomain"] == "0"
    assert par["imp_region[0].im"] == "tenTusscherPanfilov" and par["imp_region[0].im_param"] == "flags=ENDO"
    assert int(par["num_stim"]) == len(stimuli)
    for k, st in enumerate(stimuli):
        vtx = read_vtx(par[f"stimulus[{k}].vtx_file"] + ".vtx", len(pts))
        assert paths[f"vtx_{k}"].read_text().splitlines()[1] == "intra"
        cube_nodes = {
            tuple(c)
            for c in (grid.ijk[np.unique(st.cells)][:, None, :] + np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T)
            .reshape(-1, 3)
            .tolist()
        }
        assert vtx.size == len(cube_nodes) == np.unique(vtx).size
        got = {tuple(v) for v in np.round((pts[vtx] / 1000.0 - grid.origin) / grid.dx).astype(int).tolist()}
        assert got == cube_nodes
        assert float(par[f"stimulus[{k}].strength"]) == pytest.approx(st.amplitude)  # uA/uF x 1 uF/cm^2
        assert float(par[f"stimulus[{k}].duration"]) == pytest.approx(st.duration)


def test_opencarp_box_and_models_without_equivalent(tmp_path):
    grid = VoxelGrid.box((4.0, 2.0, 2.0), 1.0, fibre=(1.0, 1.0, 0.0))
    st = [Stimulus(np.array([0, 1]), 1.0, 2.0, 50.0, "corner")]
    paths = write_opencarp(tmp_path, grid, SIGMA, stimuli=st, tissue_model="bueno_orovio")
    assert len(read_pts(paths["pts"])) == 5 * 3 * 3
    text = paths["par"].read_text()
    assert "no openCARP equivalent" in text and "imp_region[0].im =" not in text
    assert set(read_elem(paths["elem"])[1].tolist()) == {1}  # no endocardial layer in a box


# ------------------------------------------------------------------------------------------ bad input
def test_bad_input_names_the_field(twin, tmp_path):
    grid, network, stimuli, his = twin
    with pytest.raises(ConfigError, match="purkinje_sigma"):
        write_monoalg3d(tmp_path, grid, SIGMA, network=network, stimuli=stimuli)
    with pytest.raises(ConfigError, match="'his'"):
        write_monoalg3d(tmp_path, grid, SIGMA, his=his)
    with pytest.raises(ConfigError, match="n_pmj"):
        write_monoalg3d(tmp_path, grid, SIGMA, network=network, purkinje_sigma=1.9, n_pmj=grid.n_cells, his=his)
    with pytest.raises(ConfigError, match="r_pmj"):
        write_monoalg3d(tmp_path, grid, SIGMA, network=network, purkinje_sigma=1.9, r_pmj=[1.0, 2.0], his=his)
    with pytest.raises(ConfigError, match="tissue_model"):
        write_opencarp(tmp_path, grid, SIGMA, stimuli=stimuli, tissue_model="hodgkin_huxley")
    with pytest.raises(ConfigError, match="tissue_model"):
        write_monoalg3d(tmp_path, grid, SIGMA, stimuli=stimuli, tissue_model="tor_ord:epi")
    with pytest.raises(ConfigError, match="'stimuli"):
        write_monoalg3d(tmp_path, grid, SIGMA)
    with pytest.raises(ConfigError, match="'dt'"):
        write_opencarp(tmp_path, grid, SIGMA, stimuli=stimuli, dt=0.0)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for writer in (write_monoalg3d, write_opencarp):
        with pytest.raises(ConfigError, match="'folder'"):
            writer(blocker / "sub", grid, SIGMA, stimuli=stimuli)


def test_per_cube_layer_factors_are_named_as_not_exported(twin, tmp_path):
    """Both formats take one factor for the fast layer: a grid whose layer has per-cube factors
    (the Eikonal's sparse region, the RV's own factor) says in the written header that they are
    not carried, with their range and count; a one-factor layer writes no such line."""
    import dataclasses

    grid, _, stimuli, _ = twin
    assert grid.endocardium.any()
    scale = np.where(np.arange(grid.n_cells) % 2 == 0, 1.0, 0.64)
    scaled = dataclasses.replace(grid, endo_scale=scale)
    n_other = int((grid.endocardium & (scale != 1.0)).sum())
    for write, key in ((write_monoalg3d, "ini"), (write_opencarp, "par")):
        text = write(tmp_path / write.__name__, scaled, SIGMA, stimuli=stimuli, tissue_model="ms")[key].read_text()
        assert "NOT EXPORTED" in text and f"on {n_other} of {int(grid.endocardium.sum())} cubes" in text
        assert "0.64-1" in text
        plain = write(tmp_path / (write.__name__ + "_plain"), grid, SIGMA, stimuli=stimuli, tissue_model="ms")
        assert "NOT EXPORTED" not in plain[key].read_text()
