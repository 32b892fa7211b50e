"""report.html of a run folder without a browser: written by the jobs, self-contained, escaped, the
numbers of summary.json, the display surface, the cohort table's links, clear errors."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from report_runs import PLANTED, demo_run, planted_copy, report_data

from purkinfer.cli import main
from purkinfer.errors import InputFileError
from purkinfer.geometry.coordinates import boundary_faces
from purkinfer.pipeline.report import display_surface, folder_kind, write_report
from purkinfer.pipeline.report.page import flatten


@pytest.fixture(scope="module")
def demo(tmp_path_factory, tiny_recipe):
    return demo_run(tmp_path_factory, tiny_recipe)[0]


def test_the_demo_job_writes_a_self_contained_report_with_its_command(demo):
    page = demo / "report.html"
    text = page.read_text()
    argv = json.loads((demo / "command.json").read_text())["argv"]
    assert argv[:2] == ["purkinfer", "demo"] and "--recipe" in argv
    assert "purkinfer demo --recipe" in text
    # nothing fetched at view time: no script, style, image or frame from the network
    assert not re.findall(r"<(?:script|link|img|iframe)\b[^>]*\b(?:src|href)\s*=\s*[\"']?(?:https?:)?//", text, re.IGNORECASE)
    assert "<script src" not in text and "@import" not in text
    from plotly.offline import get_plotlyjs

    assert get_plotlyjs()[-2000:] in text  # the bundle is embedded
    assert len(text) > 3_000_000  # plotly.js itself is ~4.5 MB
    data = report_data(page)
    keys = [f["key"] for f in data["heart"]["fields"]]
    assert keys == ["lat_best", "lat_mean", "lat_std"]
    assert len(data["ecg"]["data"]) >= 24  # target and best particle in 12 leads


def test_the_report_shows_the_numbers_of_summary_json(demo):
    text = (demo / "report.html").read_text()
    summary = json.loads((demo / "summary.json").read_text())
    rows = dict(re.findall(r'<tr data-key="([^"]+)"><th>[^<]*</th><td[^>]*data-value="([^"]*)"', text))
    flat = dict(flatten(summary))
    numbers = {k: v for k, v in flat.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert len(numbers) > 30
    for key, value in numbers.items():
        assert float(rows[key]) == value, key


def test_the_rebuilt_report_has_the_jobs_maps(demo, tmp_path):
    """The job draws the maps with its HeartProblem; `purkinfer report` rebuilds them from the files
    (posterior.npz, the demo's heart): the same LAT on every node."""
    copy = tmp_path / "copy"
    shutil.copytree(demo, copy)
    (copy / "report.html").unlink()
    assert main(["report", str(copy)]) == 0
    a, b = report_data(demo / "report.html")["heart"], report_data(copy / "report.html")["heart"]
    assert a["nodes"] == b["nodes"]
    for fa, fb in zip(a["fields"], b["fields"]):
        np.testing.assert_allclose(fa["values"], fb["values"], atol=2e-3)
    lat = np.asarray(a["fields"][0]["values"])
    assert np.ptp(lat) > 20.0 and np.all(np.isfinite(lat))


def test_folder_text_is_escaped(demo, tmp_path):
    text = (planted_copy(demo, tmp_path / "planted") / "report.html").read_text()
    assert "__planted" in text  # shown ...
    assert "<script>window.__planted" not in text and "<img src=x" not in text  # ... never as markup
    assert "&lt;script&gt;window.__planted" in text


def test_a_cohort_table_links_each_job_and_escapes_it(demo, tmp_path):
    cohort = tmp_path / "cohort"
    cohort.mkdir()
    shutil.copytree(demo, cohort / "a")
    (cohort / "cohort.csv").write_text(f"job,status,population_pcc_mean\na,done,0.5\nb{PLANTED.replace(',', ' ')},failed,\n")
    assert folder_kind(cohort) == "cohort"
    text = write_report(cohort).read_text()
    assert '<a href="a/report.html">a</a>' in text
    assert 'class="sortable"' in text and "<script>window.__planted" not in text
    assert "b&lt;script&gt;" in text and 'href="b' not in text  # a job without results gets no link


def test_the_drawn_boundary_of_two_tetrahedra_points_outwards():
    x = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    tri = boundary_faces(x, tets)  # what display_surface draws
    assert len(tri) == 6  # 8 faces, the shared one (1, 2, 3) is inside
    assert not any(set(t) == {1, 2, 3} for t in tri.tolist())
    centre = x.mean(0)
    n = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    assert np.all(np.einsum("ij,ij->i", n, x[tri].mean(1) - centre) > 0)


def test_a_decimated_surface_fits_its_budget_and_shows_node_values(synthetic_heart):
    h = synthetic_heart
    full = display_surface(h.nodes, h.tetrahedra)
    assert not full.decimated and len(full.triangles) == full.boundary_triangles
    small = display_surface(h.nodes, h.tetrahedra, max_triangles=len(full.triangles) // 4)
    assert small.decimated and 0 < len(small.triangles) <= len(full.triangles) // 4
    np.testing.assert_array_equal(small.points, np.asarray(h.nodes)[small.nodes])
    values = np.arange(h.n_nodes, dtype=float) * 0.5
    np.testing.assert_array_equal(small.carry(values), values[small.nodes])
    assert set(small.nodes.tolist()) <= set(np.unique(full.nodes).tolist())
    assert "decimated" in small.describe()


def test_not_a_run_folder_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(InputFileError, match="not a purkinfer run folder"):
        folder_kind(tmp_path)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("purkinfer report: error:")


def test_a_failing_report_is_a_warning_not_a_lost_run(tmp_path, capsys):
    from purkinfer.pipeline.report import report_after_job

    (tmp_path / "summary.json").write_text("{}")
    assert report_after_job(tmp_path) is None
    assert "warning" in capsys.readouterr().err and (tmp_path / "summary.json").is_file()


@pytest.mark.slow
def test_predict_writes_its_report(demo, tmp_path):
    out = tmp_path / "pred"
    assert main(["predict", "synthetic:4", "--posterior", str(demo), "--out", str(out)]) == 0
    data = report_data(out / "report.html")
    assert [f["key"] for f in data["heart"]["fields"]] == ["lat_mean", "lat_std", "lat_q05", "lat_q95"]
    assert any(t["name"] == "5-95 % band" for t in data["ecg"]["data"])


@pytest.mark.slow
def test_the_dti004_report_fits_20_mb(tmp_path, tiny_recipe):
    """An inference on DTI004 (a tiny budget) and its report: at most 20 MB."""
    pytest.importorskip("purkinfer.subjects").load_subject("dti004")
    recipe = tmp_path / "tiny.toml"
    recipe.write_text(tiny_recipe(16))
    out = tmp_path / "dti004"
    assert main(["infer", "dti004", "--recipe", str(recipe), "--out", str(out), "--progress", "off"]) == 0
    size = (out / "report.html").stat().st_size
    assert size <= 20e6, size
