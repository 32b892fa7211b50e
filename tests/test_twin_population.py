"""Twins over the posterior (``purkinfer twin --particles K [--select]``): the monodomain ECG band
and LAT mean/std over the K twins against numpy over the particles' own files, the selection
against the argmax of the particles' PCCs, and bad options as one error line.

The end-to-end fixture twins two particles of a small posterior on the synthetic heart at cheap
settings (Mitchell–Schaeffer cells, dx 2 mm, one run per configuration, roots only, no transmural
calibration), three draws
so that one particle counts twice; the calibration is computed once and reused from the cache by
the second particle (same speeds)."""

from __future__ import annotations

import csv
import json

import meshio
import numpy as np
import pytest
import torch

from purkinfer.errors import ConfigError
from purkinfer.signals import ECG

SPEEDS = (0.65, 0.4, 0.3, 1.5, 1.0)  # fibre, sheet, normal, endo_dense, endo_sparse (mm/ms)


def _read_band(path):
    """configuration -> (header columns, (T, columns) array) of an ``ecg_band.csv``."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, out = rows[0], {}
    for row in rows[1:]:
        out.setdefault(row[0], []).append([float(v) for v in row[1:]])
    return header, {k: np.array(v) for k, v in out.items()}


def _expected_band(ecgs):
    """(T, 1 + 4 L): time and per lead median, q05, q95, mean of ``ecgs`` (L, T_k) arrays, each
    held at its last value up to the longest — written out here without the package's helpers."""
    n_t = max(e.shape[1] for e in ecgs)
    held = np.zeros((len(ecgs), ecgs[0].shape[0], n_t))
    for k, e in enumerate(ecgs):
        held[k, :, : e.shape[1]] = e
        held[k, :, e.shape[1] :] = e[:, -1:]
    cols = [np.arange(n_t, dtype=float)]
    for lead in range(held.shape[1]):
        x = held[:, lead, :]
        cols += [np.median(x, 0), np.quantile(x, 0.05, 0), np.quantile(x, 0.95, 0), x.mean(0)]
    return np.stack(cols, 1)


# ---------------------------------------------------------------------- the statistics alone
def test_the_band_and_lat_statistics_of_two_configurations_match_numpy(tmp_path, synthetic_heart):
    """write_population on records of two configurations with QRS of unequal lengths, a repeated
    draw and a node one draw did not activate: the CSV rows per configuration and the VTU fields
    equal numpy over the draws (the non-activated draw left out at that node, counted in
    ``lat_draws``)."""
    from purkinfer.pipeline.twin import ConfigurationResult
    from purkinfer.pipeline.twin.population import write_population

    rng = np.random.default_rng(3)
    heart = synthetic_heart
    n, leads = heart.n_nodes, ("I", "II", "V1")
    records, raw = {}, {}
    for i, length in ((4, 40), (7, 55), (9, 47)):
        results = {}
        for name in ("roots", "minimal"):
            data = rng.normal(size=(len(leads), length))
            lat = rng.uniform(0.0, 90.0, n)
            if i == 7 and name == "minimal":
                lat[5] = np.nan
            raw[i, name] = (data, lat)
            results[name] = ConfigurationResult(
                name, {"pcc_clinical": rng.uniform()}, ECG(torch.tensor(data[None]), leads, 1000.0), lat
            )
        records[i] = {"folder": None, "eikonal_lat": rng.uniform(0, 80, n), "eikonal_pcc_clinical": 0.9, "results": results}
    draws = [4, 7, 7, 9]
    summary = write_population(tmp_path, heart, records, draws)
    assert summary["draws"] == 4 and summary["particles"] == {"4": 1, "7": 2, "9": 1}
    header, band = _read_band(tmp_path / "ecg_band.csv")
    assert header[:2] == ["configuration", "time_ms"]
    assert header[2:6] == ["I_median", "I_q05", "I_q95", "I_mean"] and len(header) == 2 + 4 * len(leads)
    assert set(band) == {"roots", "minimal"}
    for name in ("roots", "minimal"):
        np.testing.assert_allclose(band[name], _expected_band([raw[i, name][0] for i in draws]), rtol=1e-7, atol=1e-8)
    mesh = meshio.read(tmp_path / "lat_uncertainty.vtu")
    for name in ("roots", "minimal"):
        lat = np.stack([raw[i, name][1] for i in draws])
        mean, std = np.nanmean(lat, 0), np.nanstd(lat, 0)
        np.testing.assert_allclose(mesh.point_data[f"lat_mean_{name}"], mean, rtol=1e-10)
        np.testing.assert_allclose(mesh.point_data[f"lat_std_{name}"], std, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(mesh.point_data[f"lat_q95_{name}"], np.nanquantile(lat, 0.95, 0), rtol=1e-10)
        np.testing.assert_array_equal(mesh.point_data[f"lat_draws_{name}"], np.isfinite(lat).sum(0))
    assert mesh.point_data["lat_draws_minimal"][5] == 2  # the two draws of particle 7 did not activate node 5
    eik = np.stack([records[i]["eikonal_lat"] for i in draws])
    np.testing.assert_allclose(mesh.point_data["lat_eikonal_std"], eik.std(0), rtol=1e-8, atol=1e-9)
    assert all(np.isfinite(v).all() for v in mesh.point_data.values())


def test_select_takes_the_highest_score_and_never_a_nan(tmp_path):
    from purkinfer.pipeline.twin import ConfigurationResult
    from purkinfer.pipeline.twin.population import select_particle

    ecg = ECG(torch.zeros(1, 1, 3), ("I",), 1000.0)

    def record(roots, minimal):
        pairs = (("roots", roots), ("minimal", minimal))
        results = {n: ConfigurationResult(n, {"pcc_clinical": v}, ecg, np.zeros(2)) for n, v in pairs}
        return {"folder": None, "eikonal_lat": np.zeros(2), "eikonal_pcc_clinical": 0.5, "results": results}

    records = {0: record(0.9, 0.5), 1: record(0.6, 0.85), 2: record(float("nan"), 0.99), 3: record(0.6, 0.85)}
    by_mean = select_particle(tmp_path, records, "mean", draws=[0, 1, 2, 3], eikonal_best=0)
    assert by_mean["selected"]["particle"] == 1  # 0.725 ties with particle 3's: the first drawn wins; 2 is NaN
    assert by_mean["eikonal_best"]["particle"] == 0 and by_mean["eikonal_best"]["score"] == pytest.approx(0.7)
    assert by_mean["gain_over_eikonal_best"] == pytest.approx(0.025)
    assert select_particle(tmp_path, records, "roots", draws=[0, 1, 2, 3], eikonal_best=0)["selected"]["particle"] == 0
    assert select_particle(tmp_path, records, "minimal", draws=[0, 1, 2, 3], eikonal_best=3)["selected"]["particle"] == 2
    with pytest.raises(ConfigError, match="--select"):
        select_particle(tmp_path, records, "full", draws=[0, 1, 2, 3], eikonal_best=0)


# ---------------------------------------------------------------------- the twins themselves
@pytest.fixture(scope="module")
def population(tmp_path_factory, synthetic_subject):
    """``run_twin --particles 3 --select roots`` on a posterior of three root sets (same speeds;
    weights 0.6 / 0.4 / 0, so particle 0 is drawn twice or particle 1 is), the 'clinical' QRS the
    Eikonal QRS of a fourth root set; roots configuration only, one monodomain run each."""
    from purkinfer.conduction import PurkinjeSystem
    from purkinfer.forward.activation import Activation
    from purkinfer.infer import ParameterLayout, Posterior
    from purkinfer.pipeline.recipes import load_conduction
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.pipeline.twin import TwinOptions, run_twin

    heart = synthetic_subject.heart
    cond = load_conduction("pk200")
    ps = PurkinjeSystem.from_config(heart, cond)
    times = ps.root_times(cond)
    lv = np.flatnonzero(ps.candidate_ventricle == 0)
    rv = np.flatnonzero(ps.candidate_ventricle == 1)
    pick = np.concatenate([lv[np.linspace(0, len(lv) - 1, 4).round().astype(int)], rv[[0, len(rv) - 1]]])
    masks = [[1, 1, 1, 1, 1, 1], [1, 0, 0, 1, 0, 1], [0, 1, 1, 0, 1, 0]]
    layout = ParameterLayout(("fibre", "sheet", "normal", "endo_dense", "endo_sparse"), len(pick))
    post = Posterior(
        layout=layout,
        theta=torch.tensor([[*SPEEDS, *m] for m in masks], dtype=torch.float64),
        discrepancy=torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64),
        weights=torch.tensor([0.6, 0.4, 0.0], dtype=torch.float64),
        candidate_nodes=ps.candidates[pick],
        candidate_times=times[pick],
    )
    root = tmp_path_factory.mktemp("population")
    post.save(root / "inference")
    speeds = dict(zip(layout.continuous, SPEEDS))
    clinical = Activation(speeds, ps.candidates[pick[[0, 2, 4]]], times[pick[[0, 2, 4]]])
    simulated_qrs(heart, clinical).to_csv(root / "inference" / "target.csv")
    options = TwinOptions(
        cell_model="ms",
        purkinje_model="ms",
        dx=2.0,
        purkinje_dx=0.2,
        endo_layer_cubes=1,
        max_runs=1,
        balance_ventricles=False,
        transmural_calibration=False,
    )
    out = root / "twins"
    digest = run_twin(
        synthetic_subject,
        posterior=root / "inference",
        particles=3,
        select="roots",
        conduction_system="roots",
        conduction=cond,
        options=options,
        calibration_cache=root / "cache",
        out=out,
    )
    return digest, out, post


def _draws(out):
    counts = json.loads((out / "population.json").read_text())["particles"]
    return [int(i) for i, m in counts.items() for _ in range(m)]


def test_the_twins_band_is_numpy_over_the_particles_ecg_files(population):
    digest, out, post = population
    from purkinfer.pipeline.predict import posterior_particles

    draws = _draws(out)
    assert sorted(draws) == sorted(posterior_particles(post, 3).tolist()) and len(set(draws)) == 2
    assert digest["population"]["draws"] == 3
    header, band = _read_band(out / "ecg_band.csv")
    ecgs = [np.asarray(ECG.from_csv(out / f"particle_{i}" / "roots" / "ecg.csv").data[0], dtype=float) for i in draws]
    assert list(band) == ["roots"] and len(header) == 2 + 4 * ecgs[0].shape[0]
    np.testing.assert_allclose(band["roots"], _expected_band(ecgs), rtol=1e-7, atol=1e-8)
    assert not np.allclose(band["roots"][:, 2], band["roots"][:, 3])  # the particles' QRS differ: a band, not a line


def test_the_twins_lat_std_is_numpy_over_the_particles_lat(population):
    _, out, _ = population
    draws = _draws(out)
    lat = []
    for i in draws:
        with np.load(out / f"particle_{i}" / "roots" / "lat.npz") as z:
            lat.append(z["lat"])
    lat = np.stack(lat)
    assert np.isfinite(lat).all()
    mesh = meshio.read(out / "lat_uncertainty.vtu")
    np.testing.assert_allclose(mesh.point_data["lat_mean_roots"], lat.mean(0), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(mesh.point_data["lat_std_roots"], lat.std(0), rtol=1e-8, atol=1e-9)
    assert mesh.point_data["lat_std_roots"].max() > 1.0  # different roots: the twins disagree somewhere (ms)
    eik = []
    for i in draws:
        e = meshio.read(out / f"particle_{i}" / "activation_roots.vtu").point_data["lat_eikonal"]
        eik.append(e - e.min())
    np.testing.assert_allclose(mesh.point_data["lat_eikonal_std"], np.std(eik, 0), rtol=1e-6, atol=1e-6)


def test_the_population_report_shows_the_band_and_the_lat_spread(population):
    from report_runs import report_data

    from purkinfer.pipeline.report import folder_kind

    _, out, _ = population
    assert folder_kind(out) == "twin_particles"
    data = report_data(out / "report.html")
    assert {"lat_mean_roots", "lat_std_roots"} <= {f["key"] for f in data["heart"]["fields"]}
    names = {t.get("name") for t in data["ecg"]["data"]}
    assert "twin population median, roots" in names and "5-95 % band" in names


def test_select_keeps_the_particle_with_the_highest_twin_pcc(population):
    digest, out, post = population
    sel = json.loads((out / "selected.json").read_text())
    pcc = {}
    for folder in out.glob("particle_*"):
        pcc[int(folder.name.split("_")[1])] = json.loads((folder / "roots" / "result.json").read_text())["pcc_clinical"]
    assert set(pcc) == set(_draws(out))  # the Eikonal's best (particle 0) is among the draws: no extra twin
    best = max(pcc, key=pcc.get)
    assert sel["selected"]["particle"] == best == digest["selected"]["particle"]
    assert sel["selected"]["pcc_clinical"]["roots"] == pytest.approx(pcc[best])
    assert sel["eikonal_best"]["particle"] == post.best_index() == digest["selected"]["eikonal_best_particle"]
    assert sel["eikonal_best"]["pcc_clinical"]["roots"] == pytest.approx(pcc[post.best_index()])
    assert digest["selected"]["metric"] == sel["metric"] == "pcc_clinical of roots"
    for row in sel["particles"]:
        assert -1.0 <= row["eikonal_pcc_clinical"] <= 1.0
        assert row["discrepancy"] == pytest.approx(float(post.discrepancy[row["particle"]]))


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--params", "{params}", "--select"], "--select"),  # no population to choose from
        (["--posterior", "{inference}", "--particles", "0"], "--particles"),
        (["--posterior", "{inference}", "--particles", "2", "--conduction-system", "roots", "--select", "full"], "--select"),
    ],
)
def test_bad_population_options_are_one_error_line(tmp_path, capsys, extra, needle):
    from purkinfer.cli import main
    from purkinfer.forward.activation import Activation

    params = tmp_path / "params.json"
    Activation(dict(zip(("fibre", "sheet", "normal", "endo_dense", "endo_sparse"), SPEEDS)), [10], [0.0]).write(params)
    args = [a.format(params=params, inference=tmp_path / "no-inference") for a in extra]
    code = main(["twin", "synthetic:4", *args, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("purkinfer twin: error:") and needle in err[0], err
    assert not (tmp_path / "out").exists()  # refused before any work


def test_select_names_a_configuration():
    from purkinfer.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["twin", "synthetic:4", "--posterior", "x", "--particles", "2", "--select", "best", "--out", "y"])
    assert exc.value.code == 2


# ---------------------------------------------------------------------- the translation bench's cases
def _bench():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "validation" / "translation.py"
    spec = importlib.util.spec_from_file_location("translation_bench", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_bench_draws_few_many_lbbb_and_prior_activations(synthetic_heart):
    """The bench's activations: the recipe's smallest and largest root counts, an LBBB case whose
    roots are all RV candidates left by the lbbb block at their lbbb times, prior draws inside the
    speed box with its ordering, reproducible from the seed and distinct between geometries."""
    from purkinfer.pipeline.heart_problem import conduction_system
    from purkinfer.pipeline.recipes import load_conduction, load_recipe

    bench = _bench()
    heart = synthetic_heart
    cases = bench.draw_activations(heart, 5, 7, recipe_name="smc-abc", conduction_name="pk200", label="synthetic-4")
    assert [c["kind"] for c in cases] == ["few", "many", "lbbb", "prior", "prior"]
    recipe = load_recipe("smc-abc")
    assert len(cases[0]["activation"].root_nodes) == recipe.roots["count_min"]
    assert len(cases[1]["activation"].root_nodes) == recipe.roots["count_max"]
    lbbb = cases[2]["activation"]
    assert cases[2]["conduction"] == "lbbb" and (np.asarray(heart.tv)[lbbb.root_nodes] > 0.5).all()
    ps = conduction_system(heart, load_conduction("lbbb"))
    times = dict(zip(np.asarray(ps.candidates).tolist(), np.asarray(ps.root_times(load_conduction("lbbb"))).tolist()))
    np.testing.assert_allclose(lbbb.root_times, [times[n] for n in lbbb.root_nodes.tolist()])
    for c in cases:
        sp = c["activation"].speeds
        assert sp["endo_dense"] >= sp["endo_sparse"] and 0.25 <= sp["sheet"] <= 0.6, sp
    again = bench.draw_activations(heart, 5, 7, recipe_name="smc-abc", conduction_name="pk200", label="synthetic-4")
    other = bench.draw_activations(heart, 5, 7, recipe_name="smc-abc", conduction_name="pk200", label="synthetic-3")
    assert all(np.array_equal(a["activation"].root_nodes, b["activation"].root_nodes) for a, b in zip(cases, again))
    assert not all(np.array_equal(a["activation"].root_nodes, b["activation"].root_nodes) for a, b in zip(cases, other))


def test_the_bench_regions_and_their_lat_agreement(synthetic_heart):
    bench = _bench()
    masks = bench.regions(synthetic_heart)
    named = [masks[g] for g in ("lv_endo", "rv_endo", "septum", "epi")]
    assert all(m.any() for m in named) and not np.any(np.sum(named, axis=0) > 1)  # disjoint, none empty
    rng = np.random.default_rng(0)
    eik = rng.uniform(5.0, 90.0, synthetic_heart.n_nodes)
    mono = eik - eik.min() + rng.normal(0.0, 2.0, eik.size)
    mono[0] = np.nan
    got = bench.lat_by_region(mono, eik, masks)
    m = masks["septum"] & np.isfinite(mono)
    assert got["lat_mae_septum_ms"] == pytest.approx(np.abs(mono[m] - (eik[m] - eik.min())).mean())
    assert got["lat_pearson_all"] == pytest.approx(np.corrcoef(mono[1:], eik[1:])[0, 1])
