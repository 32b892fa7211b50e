"""`purkinfer demo` and `purkinfer infer` end to end on a coarse synthetic heart with a tiny
population: files, summary fields, and the reported best PCC re-derived independently."""

import csv
import json

import numpy as np
import pytest
import torch

from purkinfer import subjects
from purkinfer.cli import main
from purkinfer.signals import ECG

SUMMARY_KEYS = {
    "sampler",
    "simulations",
    "iterations",
    "wall_time_s",
    "final_tolerance",
    "best_pcc",
    "population_pcc_mean",
    "population_pcc_std",
}


def edge_pad(a, n):
    return np.concatenate([a, np.repeat(a[:, -1:], n - a.shape[1], 1)], 1)


def numpy_mean_pcc(x, y):
    n = max(x.shape[1], y.shape[1])
    x, y = edge_pad(x, n), edge_pad(y, n)
    return float(np.mean([np.corrcoef(a, b)[0, 1] for a, b in zip(x, y)]))


@pytest.fixture(scope="module")
def runs(tmp_path_factory, tiny_recipe):
    root = tmp_path_factory.mktemp("cli")
    recipe = root / "tiny.toml"
    recipe.write_text(tiny_recipe(30, extra="[demo]\nspacing_mm = 4.0\n"))
    demo = root / "demo"
    assert main(["demo", "--recipe", str(recipe), "--out", str(demo), "--progress", "off"]) == 0
    return root, recipe, demo


def test_demo_writes_everything(runs, capsys, synthetic_heart):
    _, _, demo = runs
    for name in (
        "posterior.csv",
        "posterior.npz",
        "summary.json",
        "best_ecg.png",
        "roots.png",
        "checkpoint.pt",
        "target_ecg.csv",
    ):
        assert (demo / name).is_file(), name
    s = json.loads((demo / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(s)
    assert s["sampler"] == "smc-abc" and s["simulations"] >= 30 and s["particles"] == 8
    assert s["truth_pcc"] == pytest.approx(1.0, abs=1e-6)
    assert set(s["speed_error_best"]) == {"sheet", "endo_dense", "endo_sparse"}
    # root errors both ways, recomputed from the node coordinates with scipy
    from scipy.spatial.distance import cdist

    x = synthetic_heart.nodes
    d = cdist(x[s["truth"]["roots"]], x[s["best_roots"]])
    assert s["root_error_mm"] == pytest.approx(d.min(1).mean(), rel=1e-9)
    assert s["root_error_found_to_true_mm"] == pytest.approx(d.min(0).mean(), rel=1e-9)
    assert s["root_count_best"] == len(s["best_roots"])


def test_infer_cli_with_target_csv_and_resume(runs, monkeypatch, capsys, synthetic_heart):
    root, recipe, demo = runs
    heart = synthetic_heart
    monkeypatch.setattr(subjects, "load_subject", lambda spec: subjects.Subject("synthetic", heart, None, "test"))
    out = root / "infer"
    args = [
        "infer",
        "synthetic",
        "--recipe",
        str(recipe),
        "--target-ecg",
        str(demo / "target_ecg.csv"),
        "--conduction",
        "simultaneous",
        "--out",
        str(out),
        "--progress",
        "off",
        "--seed",
        "3",
    ]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(printed) == SUMMARY_KEYS
    s = json.loads((out / "summary.json").read_text())
    assert s["conduction"] == "simultaneous" and s["seed"] == 3
    with open(out / "posterior.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8
    assert list(rows[0]) == ["discrepancy", "sheet", "endo_dense", "endo_sparse", "roots", "root_times_ms", "weight"]
    best = min(rows, key=lambda r: float(r["discrepancy"]))
    nodes = [int(n) for n in best["roots"].split()]
    times = [float(t) for t in best["root_times_ms"].split()]
    assert 3 <= len(nodes) <= 9 and times == [0.0] * len(nodes)  # simultaneous activation
    endo = heart.lv_endocardium | heart.rv_endocardium
    assert all(endo[n] for n in nodes)
    # Re-derive the best particle's PCC with an independent (numpy) Pearson correlation.
    from purkinfer.forward import Simulator

    target = ECG.from_csv(demo / "target_ecg.csv")
    sim = Simulator(heart, target.leads, target)
    speeds = torch.tensor([[0.65, float(best["sheet"]), 0.48, float(best["endo_dense"]), float(best["endo_sparse"])]])
    run = sim.simulate(speeds, torch.tensor([nodes]), torch.zeros(1, len(nodes)))
    n = int(min(round(float(run.qrs_duration_ms[0])) + 1, run.ecg.samples))
    x = run.ecg.data[0, :, :n].double().numpy()
    y = np.asarray(sim.target.data[0], dtype=float)
    assert s["best_pcc"] == pytest.approx(numpy_mean_pcc(x, y), abs=1e-4)
    before = (out / "posterior.csv").read_text()
    assert main([*args, "--resume"]) == 0  # resuming a finished run reproduces it
    assert (out / "posterior.csv").read_text() == before
