"""Figures that fit: every figure the toolkit writes, rendered from small inputs, keeps each of its
texts (titles, labels, ticks, legends, annotations) inside the saved canvas.

The check hooks ``Figure.savefig``: at the moment of saving it draws the figure at the save's dpi
and compares each visible text's window extent with the canvas (the tight bounding box when the
figure is saved with ``bbox_inches="tight"``)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.text import Text

from purkinfer.signals.ecg import ECG

LEADS = ("I", "II", "III", "aVR", "aVL", "aVF", "V1", "V2", "V3", "V4", "V5", "V6")


def outside(fig: Figure, dpi: float, bbox_inches=None) -> list[str]:
    """Texts of ``fig`` whose window extent leaves the canvas (1 px tolerance), as 'text' [x0 y0 x1 y1]."""
    if not hasattr(fig.canvas, "get_renderer"):
        FigureCanvasAgg(fig)  # a bare Figure(): savefig draws a PNG with Agg too
    fig.set_dpi(dpi)
    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    w, h = fig.canvas.get_width_height()
    x0, y0, x1, y1 = 0.0, 0.0, float(w), float(h)
    if bbox_inches == "tight":
        tight = fig.get_tightbbox(renderer)
        x0, y0, x1, y1 = (v * dpi for v in (tight.x0, tight.y0, tight.x1, tight.y1))
    # an axis keeps tick labels for ticks beyond its view that it does not draw: only the labels
    # of the drawn ticks count
    ticks, drawn = set(), set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                ticks.update((id(tick.label1), id(tick.label2)))
            for tick in axis._update_ticks():  # the ticks Axis.draw draws (those within the view)
                drawn.update((id(tick.label1), id(tick.label2)))
    bad = []
    for t in fig.findobj(Text):
        if not t.get_visible() or not t.get_text().strip() or (id(t) in ticks and id(t) not in drawn):
            continue
        if t.axes is not None and not t.axes.get_visible():
            continue
        e = t.get_window_extent(renderer)
        if e.x0 < x0 - 1 or e.y0 < y0 - 1 or e.x1 > x1 + 1 or e.y1 > y1 + 1:
            box = f"[{e.x0:.0f} {e.y0:.0f} {e.x1:.0f} {e.y1:.0f}]"
            bad.append(f"{t.get_text()!r} {box} outside [{x0:.0f} {y0:.0f} {x1:.0f} {y1:.0f}]")
    return bad


@pytest.fixture
def saved(monkeypatch):
    """Every figure saved meanwhile: a list of (file name, texts outside its canvas)."""
    seen = []
    save = Figure.savefig

    def checked(self, fname, *args, **kwargs):
        dpi = kwargs.get("dpi") or self.get_dpi()
        seen.append((str(fname), outside(self, dpi, kwargs.get("bbox_inches"))))
        return save(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", checked)
    return seen


def _ecg(seed=0, t=120):
    rng = np.random.default_rng(seed)
    return ECG(np.cumsum(rng.normal(size=(1, 12, t)), axis=2) / 10.0, LEADS, 1000.0)


def _heart(n=200, seed=1):
    rng = np.random.default_rng(seed)
    lv = np.zeros(n, bool)
    lv[: n // 2] = True
    return SimpleNamespace(rt=rng.uniform(0, 1, n), ab=rng.uniform(0, 1, n), lv_endocardium=lv, rv_endocardium=~lv)


def _assert_fit(saved, expected: int):
    assert len(saved) == expected, [name for name, _ in saved]
    problems = {name: bad for name, bad in saved if bad}
    assert not problems, problems


def test_ecg_and_bullseye_figures_fit(saved, tmp_path):
    from purkinfer.plotting import plot_bullseyes, plot_ecgs

    plot_ecgs([_ecg(0), _ecg(1)], ["target", "best particle (PCC 0.93)"], tmp_path / "e.png", title="DTI004: best against target")
    plot_bullseyes({"lv": np.linspace(0, 1, 17), "rv": np.linspace(1, 0, 17)}, tmp_path / "b.png")
    _assert_fit(saved, 2)


def test_cohort_figure_fits(saved, tmp_path):
    """One subject and two configurations: the narrowest cohort figure, whose title was clipped."""
    from purkinfer.pipeline.cohort.figures import plot_cohort

    table = pd.DataFrame(
        {
            "subject": ["DTI004"] * 4,
            "configuration": ["roots", "roots", "minimal", "minimal"],
            "status": ["done"] * 4,
            "population_pcc_mean": [0.8, 0.82, 0.9, 0.91],
        }
    )
    plot_cohort(table, tmp_path / "cohort.png")
    _assert_fit(saved, 1)


def test_twin_figures_fit(saved, tmp_path):
    from purkinfer.pipeline.twin.figures import write_figures

    heart = _heart()
    results = {
        name: SimpleNamespace(
            ecg=_ecg(k + 2),
            pcc=0.8 + 0.05 * k,
            lat=np.linspace(0, 90, 200),
            qrs_duration_ms=95.0 + k,
            qrs_duration_clinical_ms=98.0,
        )
        for k, name in enumerate(("roots", "minimal", "full"))
    }
    name = "DTI004 whole-heart twin of a long subject label"
    write_figures(tmp_path, name, heart, _ecg(0), _ecg(1), np.linspace(0, 80, 200), results)
    _assert_fit(saved, 3)


def test_predict_figures_fit(saved, tmp_path):
    from purkinfer.pipeline.predict import _plot_band, _plot_endocardial, _plot_speeds

    q = np.sort(np.random.default_rng(0).normal(size=(3, 12, 100)), axis=0)
    _plot_band(tmp_path / "band.png", {"leads": list(LEADS), "ecg_quantiles": q, "sampling_hz": 1000.0, "target": _ecg(3, 100)})
    _plot_endocardial(tmp_path / "lat.png", _heart(), np.linspace(0, 1, 200), "posterior LAT std (ms)")
    names = ["endo_dense", "endo_sparse", "fibre", "sheet_normal"]
    rng = np.random.default_rng(2)
    post = SimpleNamespace(
        layout=SimpleNamespace(continuous=names),
        continuous=SimpleNamespace(numpy=lambda: rng.uniform(0.1, 0.2, (50, 4))),
        weights=SimpleNamespace(numpy=lambda: np.full(50, 1 / 50)),
        ess=lambda: 42.0,
        n_particles=50,
    )
    _plot_speeds(tmp_path / "speeds.png", post)
    _assert_fit(saved, 3)


def test_model_choice_and_median_beat_figures_fit(saved, tmp_path):
    from purkinfer.pipeline.model_choice import plot_probabilities
    from purkinfer.signals.prepare import plot_median_beat

    summary = {
        "subject": "DTI004 (UK Biobank style long subject label)",
        "epsilon": 0.12345,
        "configurations": ["roots", "minimal"],
        "probabilities": {"roots": 0.3, "minimal": 0.7},
        "mc_error": {"roots": 0.05, "minimal": 0.05},
        "best_pcc": {"roots": 0.88, "minimal": 0.93},
        "seeds": {"roots": [0, 1], "minimal": [0, 1]},
    }
    plot_probabilities(summary, tmp_path / "p.png")
    beat = np.random.default_rng(0).normal(size=(12, 400))
    plot_median_beat(beat, LEADS, 1000.0, 200, (150.0, 260.0), tmp_path / "m.png", title="DTI004 median beat")
    _assert_fit(saved, 2)
