"""The digital twin (``purkinfer.pipeline.twin``): the endocardial-factor search against an analytic
QRS(k), the grid clean-up, and — on the synthetic heart at a coarse dx with a cheap cell model —
the known-truth round trip (Eikonal target -> monodomain twin), the ordering of the conduction
systems, resume and the calibration cache."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from purkinfer.errors import ConfigError
from purkinfer.pipeline.twin import TwinOptions, balanced_factor_search, endo_factor_search, largest_component


def _qrs(k):
    """A QRS duration that falls with the endocardial speed (∝ √k), as a whole heart's does."""
    return 60.0 + 90.0 / math.sqrt(k)


@pytest.mark.parametrize("target", [80.0, 100.0, 125.0])
def test_endo_factor_search_reaches_the_requested_duration(target):
    calls = []

    def simulate(k):
        calls.append(k)
        return {"qrs_duration_ms": _qrs(k)}

    runs, best = endo_factor_search(simulate, target, 3.0, (1.0, 60.0), 1.0, 8)
    assert abs(best["qrs_duration_ms"] - target) <= 1.0
    assert len(runs) == len(calls) <= 6
    k_true = (90.0 / (target - 60.0)) ** 2
    assert abs(math.log(best["factor"]) - math.log(k_true)) < 0.1


def test_endo_factor_search_stops_at_an_unreachable_target():
    runs, best = endo_factor_search(lambda k: {"qrs_duration_ms": _qrs(k), "factor": k}, 40.0, 3.0, (1.0, 60.0), 1.0, 8)
    assert best["factor"] == pytest.approx(60.0)  # the upper bound: as short as this wall allows
    assert best["qrs_duration_ms"] > 40.0 + 1.0
    assert len(runs) < 8  # gave up at the bound instead of burning runs


def test_endo_factor_search_treats_incomplete_activation_as_too_slow():
    def simulate(k):
        return {"factor": k, "qrs_duration_ms": math.inf if k < 2.0 else _qrs(k)}

    runs, best = endo_factor_search(simulate, 110.0, 1.0, (1.0, 60.0), 1.0, 8)
    assert abs(best["qrs_duration_ms"] - 110.0) <= 1.0
    assert math.isinf(runs[0]["qrs_duration_ms"])


def _analytic_heart(balance: bool, k_lv: float = 3.0, k_rv: float = 6.0, grip: float = 0.7):
    """The balanced search on an analytic heart: the LV's endocardium activates on average at
    30·√(k_lv / factor) ms against the Eikonal's 30 ms, the RV's at 30·(grip·√(k_rv / (r·factor))
    + (1 − grip)·√(k_lv / factor)) (partly driven from the LV), so the RV layer's ratio
    r = k_rv / k_lv balances them; the QRS duration falls with the factor as :func:`_qrs`. Returns
    (search: () -> (runs, best), calls (k, r)); a start factor of 2, a 100 ms target within 2 ms,
    at most 8 runs."""
    calls = []

    def simulate(k, r):
        calls.append((k, r))
        lv = 30.0 * math.sqrt(k_lv / k)
        rv = 30.0 * (grip * math.sqrt(k_rv / (r * k)) + (1.0 - grip) * math.sqrt(k_lv / k))
        return {"factor": k, "rv_ratio": r, "qrs_duration_ms": _qrs(k), "lags": {"lv": lv - 30, "rv": rv - 30, "rv_lat": rv}}

    def search():
        return balanced_factor_search(
            simulate, 100.0, 2.0, (1.0, 60.0), 2.0, 8, lags=(lambda run: run["lags"]) if balance else None
        )

    return search, calls


def test_the_ventricle_balance_gives_each_layer_the_factor_that_matches_the_eikonal():
    search, calls = _analytic_heart(True)
    runs, best = search()
    assert abs(best["qrs_duration_ms"] - 100.0) <= 2.0
    assert abs(best["lags"]["rv"] - best["lags"]["lv"]) <= 1.0
    assert best["rv_ratio"] == pytest.approx(2.0, rel=0.15)  # k_rv / k_lv
    assert len(calls) == len(set(calls)) == len(runs) <= 8  # no run twice
    assert [r["run"] for r in runs] == list(range(1, len(runs) + 1))


def test_a_balance_without_grip_keeps_the_one_factor_result():
    """When the RV layer's factor hardly moves the RV's timing (a layer that does not conduct as
    one), no update is kept: the result is the plain factor search's, at r = 1."""
    search, calls = _analytic_heart(True, k_rv=30.0, grip=0.05)
    runs, best = search()
    plain, _ = _analytic_heart(False, k_rv=30.0, grip=0.05)
    _, ref = plain()
    assert best["rv_ratio"] == 1.0 and best["factor"] == ref["factor"]
    assert len(runs) > len([c for c in calls if c[1] == 1.0])  # an update was tried, and dropped


def test_without_the_balance_the_search_is_the_factor_search_alone():
    search, calls = _analytic_heart(False)
    runs, best = search()
    ref, ref_best = endo_factor_search(lambda k: {"qrs_duration_ms": _qrs(k)}, 100.0, 2.0, (1.0, 60.0), 2.0, 8)
    assert {r for _, r in calls} == {1.0} and len(runs) == len(ref)
    assert [k for k, _ in calls] == [r["factor"] for r in ref]
    assert best["factor"] == ref_best["factor"]


@pytest.mark.parametrize("model", ["bueno_orovio", "tt06", "tor_ord"])
def test_a_family_runs_as_the_endocardial_cell_it_was_calibrated_with_unless_transmural(model):
    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.monodomain import TransmuralCellModel, VoxelGrid, get_cell_model
    from purkinfer.pipeline.twin import calibration_cell_model
    from purkinfer.pipeline.twin.assembly import tissue_cell_model
    from purkinfer.pipeline.twin.options import tissue_model_spec

    grid = VoxelGrid.from_heart(synthetic_biventricle(4.0), 3.0)
    options = TwinOptions(cell_model=model)
    calibrated = calibration_cell_model(options)
    assert calibrated.endswith(":endo") and tissue_model_spec(options) == calibrated
    assert tissue_cell_model(options, grid).name == get_cell_model(calibrated).name
    assert get_cell_model(calibrated).celltype == "endo"
    options = TwinOptions(cell_model=model, transmural=True)
    assert tissue_model_spec(options) == model and calibration_cell_model(options) == calibrated
    assert isinstance(tissue_cell_model(options, grid), TransmuralCellModel)
    options = TwinOptions(cell_model=f"{model}:epi", transmural=True)  # a named cell type is kept
    assert tissue_model_spec(options) == calibration_cell_model(options) and tissue_model_spec(options).endswith(":epi")


def test_cell_family_names_the_family_of_a_typed_model():
    from purkinfer.monodomain.cells import cell_family

    assert cell_family("tt06") == cell_family("TenTusscher:epi") == "tentusscher2006"
    assert cell_family("bo") == "bueno_orovio" and cell_family("tomek2019") == "tor_ord"
    assert cell_family("ms") is None and cell_family("trovato2020") is None
    with pytest.raises(ConfigError, match="cell model"):
        cell_family("nosuchmodel")


def test_the_rv_layer_is_the_rv_side_of_the_fast_layer():
    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.monodomain import VoxelGrid
    from purkinfer.pipeline.twin import eikonal_fast_layer, rv_layer_cells

    heart = synthetic_biventricle(3.0)
    grid = eikonal_fast_layer(largest_component(VoxelGrid.from_heart(heart, 1.5, endo_thickness=3.0)), heart, 1.5, 1.0)
    rv = rv_layer_cells(grid, heart)
    assert rv.any() and not rv[~grid.endocardium].any() and (grid.endocardium & ~rv).any()
    # the voxeliser's interpolated ventricle coordinate (tv: 0 LV, 1 RV) agrees cube for cube
    tv = grid.coords["tv"]
    assert np.mean(tv[rv] > 0.5) > 0.95 and np.mean(tv[grid.endocardium & ~rv] < 0.5) > 0.95


def test_largest_component_drops_islands():
    from purkinfer.monodomain import VoxelGrid

    g = VoxelGrid.box((4.0, 2.0, 2.0), 1.0)
    ijk = np.concatenate([g.ijk, [[9, 9, 9]]])
    n = len(ijk)
    grid = VoxelGrid(
        shape=(10, 10, 10),
        dx=1.0,
        origin=np.zeros(3),
        ijk=ijk,
        fibre=np.tile([1.0, 0, 0], (n, 1)),
        sheet=np.tile([0, 1.0, 0], (n, 1)),
        normal=np.tile([0, 0, 1.0], (n, 1)),
        endocardium=np.zeros(n, bool),
        coords={"tm": np.arange(n, dtype=float)},
    )
    clean = largest_component(grid)
    assert clean.n_cells == g.n_cells
    assert np.array_equal(clean.coords["tm"], np.arange(g.n_cells, dtype=float))


def test_select_cells_cuts_every_per_cell_field_alike():
    import dataclasses

    from purkinfer.errors import GeometryError
    from purkinfer.monodomain import VoxelGrid
    from purkinfer.monodomain.regions import select_cells

    g = VoxelGrid.box((3.0, 2.0, 1.0), 1.0)
    n = g.n_cells
    g = dataclasses.replace(
        g, endocardium=np.arange(n) % 2 == 0, endo_scale=1.0 + np.arange(n), coords={"tm": np.linspace(0, 1, n)}
    )
    keep = np.array([0, 2, 5])
    for sel in (keep, np.isin(np.arange(n), keep)):
        sub = select_cells(g, sel)
        assert sub.n_cells == 3 and sub.shape == g.shape and sub.dx == g.dx and sub.name == g.name
        np.testing.assert_array_equal(sub.ijk, g.ijk[keep])
        np.testing.assert_array_equal(sub.centres, g.centres[keep])
        np.testing.assert_array_equal(sub.endocardium, [True, True, False])
        np.testing.assert_array_equal(sub.endo_scale, [1.0, 3.0, 6.0])
        np.testing.assert_array_equal(sub.coords["tm"], g.coords["tm"][keep])
    with pytest.raises(GeometryError, match="keep"):
        select_cells(g, np.array([2, 1]))


def test_run_twin_checks_its_inputs(tmp_path):
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.twin import run_twin

    params = tmp_path / "params.json"
    Activation({"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}, [10], [0.0]).write(params)
    with pytest.raises(ConfigError, match="--particles"):
        run_twin("synthetic:4", params=params, particles=3, out=tmp_path / "out")


def test_options_are_checked():
    with pytest.raises(ConfigError, match="dx"):
        TwinOptions(dx=0.0)
    with pytest.raises(ConfigError, match="cell model"):
        TwinOptions(cell_model="nosuchmodel")
    with pytest.raises(ConfigError, match="frame_ms"):
        TwinOptions(dt=0.5, frame_ms=0.25)


# ---------------------------------------------------------------------- the synthetic heart
@pytest.fixture(scope="module")
def synthetic_twin(tmp_path_factory):
    """A known truth on the synthetic heart (4 LV + 2 RV roots, pk200 times, known speeds), its
    Eikonal QRS as the 'clinical' target, and the twin of the same parameters at dx 2 mm
    (Mitchell–Schaeffer tissue and Purkinje: a cheap model family; dt 0.05 ms)."""
    from purkinfer.conduction import PurkinjeSystem
    from purkinfer.forward.activation import Activation
    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.pipeline.recipes import load_conduction
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.pipeline.twin import Twin

    heart = synthetic_biventricle(4.0)
    cond = load_conduction("pk200")
    ps = PurkinjeSystem.from_config(heart, cond)
    times = ps.root_times(cond)
    lv = np.flatnonzero(ps.candidate_ventricle == 0)
    rv = np.flatnonzero(ps.candidate_ventricle == 1)
    pick = np.concatenate(
        [lv[np.linspace(0, len(lv) - 1, 4).round().astype(int)], rv[np.linspace(0, len(rv) - 1, 2).round().astype(int)]]
    )
    act = Activation(
        {"fibre": 0.65, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}, ps.candidates[pick], times[pick]
    )
    target = simulated_qrs(heart, act)
    out = tmp_path_factory.mktemp("twin")
    options = TwinOptions(
        cell_model="ms",
        purkinje_model="ms",
        dx=2.0,
        dt=0.05,
        purkinje_dx=0.2,
        endo_layer_cubes=1,
        qrs_tolerance_ms=2.0,
        max_runs=6,
    )
    cache = out / "cache"
    twin = Twin(heart, act, target, cond, options, out=out / "run", cache=cache, system=ps)
    summary = twin.run_all(("roots", "minimal", "full"))
    return twin, summary, (heart, act, target, cond, options, out, cache, ps)


@pytest.mark.slow
def test_known_truth_twin_matches_the_qrs_duration_and_activation(synthetic_twin):
    _, summary, _ = synthetic_twin
    for name, c in summary["configurations"].items():
        assert abs(c["qrs_duration_ms"] - c["qrs_duration_clinical_ms"]) <= 5.0, (name, c)
        assert c["monodomain_runs"] <= 6
        assert c["lat_pearson"] > 0.8, (name, c["lat_pearson"])


@pytest.mark.slow
def test_known_truth_twin_reproduces_the_target_shape(synthetic_twin):
    _, summary, _ = synthetic_twin
    roots = summary["configurations"]["roots"]
    assert roots["pcc_clinical"] >= 0.9, roots
    assert roots["pcc_eikonal"] >= 0.9, roots


@pytest.mark.slow
def test_three_configurations_are_distinct_and_ordered(synthetic_twin):
    twin, summary, _ = synthetic_twin
    confs = summary["configurations"]
    assert set(confs) == {"roots", "minimal", "full"}
    ecgs = [twin.results[n].ecg.data[0] for n in ("roots", "minimal", "full")]
    for a in range(3):
        for b in range(a + 1, 3):
            n = min(ecgs[a].shape[-1], ecgs[b].shape[-1])
            assert np.abs(np.asarray(ecgs[a][:, :n]) - np.asarray(ecgs[b][:, :n])).max() > 1e-3
    # the paper's observation: at the same endocardial factor the full network (more PMJs) does
    # not give a longer QRS than the minimal one
    k = confs["minimal"]["endo_scaling_factor"]
    q_min = twin._simulate("minimal", k, twin.network("minimal"))["qrs_duration_ms"]
    q_full = twin._simulate("full", k, twin.network("full"))["qrs_duration_ms"]
    assert q_full <= q_min + 1.0, (q_full, q_min)
    for name in ("minimal", "full"):
        assert confs[name]["pmjs"] >= 6 and confs[name]["pmj_coupling"] == "one-way"  # dx 2 mm > 0.5 mm
    assert confs["full"]["pmjs"] > confs["minimal"]["pmjs"]


@pytest.mark.slow
def test_outputs_resume_and_cache(synthetic_twin, monkeypatch):
    from purkinfer.pipeline.twin import Twin

    _, _, (heart, act, target, cond, options, out, cache, ps) = synthetic_twin
    run = out / "run"
    for name in (
        "summary.json",
        "ecg_overlay.png",
        "lat_maps.png",
        "pcc_qrs.png",
        "ecg_clinical.csv",
        "ecg_eikonal.csv",
        "activation_roots.vtu",
        "network_minimal.vtp",
        "network_full.vtp",
        "roots/ecg.csv",
        "minimal/lat.npz",
        "full/result.json",
    ):
        assert (run / name).is_file(), name
    written = json.loads((run / "summary.json").read_text())
    for field in (
        "pcc_clinical",
        "pcc_clinical_per_lead",
        "qrs_duration_ms",
        "qrs_duration_clinical_ms",
        "pcc_eikonal",
        "lat_mae_ms",
        "lat_pearson",
        "endo_scaling_factor",
        "monodomain_runs",
        "wall_time_s",
        "conductivities",
    ):
        assert field in written["configurations"]["minimal"], field
    # resume: nothing is simulated again, the results are those written
    again = Twin(heart, act, target, cond, options, out=run, cache=cache, system=ps, resume=True)
    monkeypatch.setattr(again, "_simulate", lambda *a: pytest.fail("a finished configuration was rerun"))
    s2 = again.run_all(("roots", "minimal", "full"))
    assert s2["configurations"]["full"]["pcc_clinical"] == pytest.approx(written["configurations"]["full"]["pcc_clinical"])
    assert s2["calibration"]["cached"] is True
    assert s2["calibration"]["conductivity"] == written["calibration"]["conductivity"]


@pytest.mark.slow
def test_an_interrupted_search_resumes_without_repeating_runs(synthetic_twin, tmp_path):
    from purkinfer.pipeline.twin import Twin

    _, summary, (heart, act, target, cond, options, _, cache, ps) = synthetic_twin
    folder = tmp_path / "interrupted"
    first = Twin(heart, act, target, cond, options, out=folder, cache=cache, system=ps)
    done, real = [], first._simulate_now

    def one_run_then_stop(configuration, factor, network, *rest):
        if done:
            raise KeyboardInterrupt
        done.append((factor, *rest))
        return real(configuration, factor, network, *rest)

    first._simulate_now = one_run_then_stop
    with pytest.raises(KeyboardInterrupt):
        first.run("roots")
    assert len(list((folder / "roots" / "search").glob("k*.npz"))) == 1
    again = Twin(heart, act, target, cond, options, out=folder, cache=cache, system=ps, resume=True)
    seen, real2 = [], again._simulate_now
    again._simulate_now = lambda c, k, n, *rest: (seen.append((k, *rest)), real2(c, k, n, *rest))[1]
    result = again.run("roots")
    reference = summary["configurations"]["roots"]
    assert done[0] not in seen and len(seen) == reference["monodomain_runs"] - 1
    assert result.metrics["monodomain_runs"] == reference["monodomain_runs"]
    assert result.metrics["endo_scaling_factor"] == pytest.approx(reference["endo_scaling_factor"], rel=1e-9)
    assert result.metrics["pcc_clinical"] == pytest.approx(reference["pcc_clinical"], abs=1e-4)  # float32 frames
    assert not (folder / "roots" / "search").exists()


def test_cli_inputs_are_checked(tmp_path, capsys):
    from purkinfer.cli import main
    from purkinfer.forward.activation import Activation

    with pytest.raises(SystemExit):
        main(["twin", "synthetic:4", "--out", str(tmp_path / "a")])  # no activation source
    params = tmp_path / "params.json"
    Activation({"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}, [10], [0.0]).write(params)
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.subjects import load_subject

    target = tmp_path / "qrs.csv"
    simulated_qrs(load_subject("synthetic:4").heart, Activation.read(params)).to_csv(target)
    code = main(
        [
            "twin",
            "synthetic:4",
            "--params",
            str(params),
            "--conduction",
            "simultaneous",
            "--target-ecg",
            str(target),
            "--conduction-system",
            "minimal",
            "--out",
            str(tmp_path / "b"),
        ]
    )
    assert code == 2
    assert "simultaneous" in capsys.readouterr().err
    code = main(["twin", "synthetic:4", "--params", str(params), "--dx", "-1", "--out", str(tmp_path / "c")])
    assert code == 2
    assert "dx" in capsys.readouterr().err


def test_the_transmural_axis_is_the_one_along_the_gradient_of_tm():
    import dataclasses

    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.pipeline.twin import transmural_axis

    heart = synthetic_biventricle(4.0)
    axis = transmural_axis(heart)
    other = {"sheet": "normal", "normal": "sheet"}[axis]
    swapped = dataclasses.replace(heart, sheet=heart.normal, normal=heart.sheet)
    assert transmural_axis(swapped) == other


def test_the_fast_layer_stays_whole_on_a_grid_finer_than_the_mesh():
    """Cubes of 1 mm on a 3 mm mesh lie up to ~1.5 mm from any node: the layer is the endocardial
    cubes whose nearest endocardial node is a fast-layer node, one face-connected sheet per
    ventricle (a distance cut tied to dx broke it into islands), and nothing above ab 0.9."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    from purkinfer.geometry.fast_endocardium import fast_layer
    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.monodomain import VoxelGrid
    from purkinfer.pipeline.twin import eikonal_fast_layer

    heart = synthetic_biventricle(3.0)
    grid = largest_component(VoxelGrid.from_heart(heart, 1.0, endo_thickness=2.0))
    layer = eikonal_fast_layer(grid, heart, 1.5, 1.0)
    occupied = np.zeros(grid.shape, bool)
    occupied[tuple(grid.ijk[layer.endocardium].T)] = True
    sizes = np.bincount(ndimage.label(occupied)[0].ravel())[1:]
    assert len(sizes) <= 3 and np.sort(sizes)[-2:].sum() >= 0.99 * layer.endocardium.sum()
    lv, rv, _ = fast_layer(heart)
    endo_nodes = np.flatnonzero(heart.endocardium)
    nearest = endo_nodes[cKDTree(heart.nodes[endo_nodes]).query(grid.centres[grid.endocardium])[1]]
    np.testing.assert_array_equal(layer.endocardium[grid.endocardium], (lv | rv)[nearest])
    assert layer.endocardium.sum() > 0.5 * grid.endocardium.sum()
    sparse = layer.endo_scale[layer.endocardium] < 1.0
    assert 0 < sparse.sum() < sparse.size and np.allclose(layer.endo_scale[layer.endocardium][sparse], (1.0 / 1.5) ** 2)
