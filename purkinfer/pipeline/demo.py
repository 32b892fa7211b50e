"""``purkinfer demo``: a quick inference on the synthetic heart against a hidden ground truth,
with the errors of what it found (roots both ways, speeds, interval coverage, PCC)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError, where
from ..forward.activation import Activation
from .heart_problem import conduction_system
from .inference import run_inference
from .recipes import Recipe
from .simulate import simulated_qrs

DEMO_TRUTH = {
    "speeds": {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05},
    # (ab, rt) of the true roots, nearest candidate taken: LV mid-septal, LV anterior, LV
    # posterior (inferior), RV mid free wall.
    "roots_lv": [[0.45, 0.85], [0.55, 0.55], [0.35, 0.1]],
    "roots_rv": [[0.4, 0.35]],
}


def demo_truth(heart, system, recipe: Recipe, demo: dict):
    """The hidden ground truth: speeds (all five, mm/ms) and root nodes (the candidates nearest
    the given (ab, rt) points, per ventricle). Returns (speeds dict, root node list)."""
    speeds = dict(DEMO_TRUTH["speeds"])
    speeds.update(demo.get("speeds", {}))
    for name, value in recipe.fixed.items():
        if abs(value - speeds[name]) > 1e-12:
            raise ConfigError(
                f"{where(recipe.source, 'demo.speeds.' + name)}: the truth must use the recipe's fixed value {value}"
            )
    cands = np.asarray(system.candidates)
    vent = np.asarray(system.candidate_ventricle)
    ab, rt = np.asarray(heart.ab)[cands], np.asarray(heart.rt)[cands]
    taken = np.zeros(len(cands), dtype=bool)
    for code, key in ((0, "roots_lv"), (1, "roots_rv")):
        for a, r in demo.get(key, DEMO_TRUTH[key]):
            drt = np.abs((rt - r + 0.5) % 1.0 - 0.5)  # rt is periodic
            cost = np.where((vent == code) & ~taken, (ab - a) ** 2 + drt**2, np.inf)
            taken[int(np.argmin(cost))] = True
    return speeds, [int(c) for c in cands[taken]]


def root_errors_mm(heart, true_nodes, found_nodes) -> dict:
    """Root-location errors both ways (mm): ``true_to_found`` (mean over true roots of the
    distance to the nearest found root: misses), ``found_to_true`` (mean over found roots of the
    distance to the nearest true root: extra roots) and their mean, ``symmetric``."""
    x = np.asarray(heart.nodes)
    t, f = x[np.asarray(true_nodes)], x[np.asarray(found_nodes)]
    d = np.linalg.norm(t[:, None] - f[None], axis=-1)
    a, b = float(d.min(1).mean()), float(d.min(0).mean())
    return {"true_to_found": a, "found_to_true": b, "symmetric": 0.5 * (a + b)}


def run_demo(recipe: Recipe, conduction, out, *, seed=None, progress="auto", resume=False, spacing_mm: float | None = None):
    """Synthetic subject, hidden ground truth, quick inference, errors. Returns the summary."""
    from ..geometry.synthetic import synthetic_biventricle
    from .outputs import write_json

    t0 = time.perf_counter()
    spacing = float(spacing_mm or recipe.demo.get("spacing_mm", 3.0))
    heart = synthetic_biventricle(spacing_mm=spacing)
    system = conduction_system(heart, conduction)
    true_speeds, true_roots = demo_truth(heart, system, recipe, recipe.demo)
    times = system.root_times(conduction)
    index = [int(np.flatnonzero(np.asarray(system.candidates) == c)[0]) for c in true_roots]
    truth_activation = Activation(true_speeds, true_roots, np.asarray(times)[index])
    target = simulated_qrs(heart, truth_activation, **{k: v for k, v in recipe.simulator.items() if k != "batch_size"})
    setup = time.perf_counter() - t0
    Path(out).mkdir(parents=True, exist_ok=True)
    target.to_csv(Path(out) / "target_ecg.csv")
    result = run_inference(
        heart,
        target,
        recipe,
        conduction,
        out,
        seed=seed,
        resume=resume,
        progress=progress,
        subject_name="synthetic",
        system=system,
    )
    post, problem, summary = result.posterior, result.problem, result.summary
    truth_theta = problem.theta_from(true_speeds, true_roots)
    truth = {
        "speeds": {k: true_speeds[k] for k in problem.layout.continuous},
        "roots": true_roots,
        "root_times_ms": [float(times[i]) for i in index],
    }
    best = post.best_index()
    found = post.root_nodes_of(best)
    errors = root_errors_mm(heart, truth["roots"], found)
    q = post.quantiles([0.05, 0.95])
    speed_err = {
        name: float(post.continuous[best, j]) - truth["speeds"][name] for j, name in enumerate(problem.layout.continuous)
    }
    mean = post.mean()
    summary.update(
        {
            "mesh_spacing_mm": spacing,
            "nodes": int(heart.n_nodes),
            "truth": truth,
            "root_error_mm": errors["true_to_found"],
            "root_error_found_to_true_mm": errors["found_to_true"],
            "root_error_symmetric_mm": errors["symmetric"],
            "root_count_true": len(truth["roots"]),
            "root_count_best": len(found),
            "speed_error_best": speed_err,
            "speed_error_mean": {k: mean[k] - truth["speeds"][k] for k in mean},
            "truth_in_90pct_interval": {k: bool(q[k][0] <= truth["speeds"][k] <= q[k][1]) for k in q},
            "truth_pcc": float(problem.mean_pcc(truth_theta)[0]),
            "demo_total_time_s": time.perf_counter() - t0,
            "demo_setup_time_s": setup,
        }
    )
    write_json(Path(out) / "summary.json", summary)
    from .report import report_after_job

    report_after_job(out, problem=problem)  # results are written; a report error is a warning
    return summary


def demo_report(s: dict, out) -> str:
    """The lines ``purkinfer demo`` prints."""
    lines = [
        (
            f"synthetic heart: {s['nodes']} nodes ({s['mesh_spacing_mm']} mm), "
            f"{s['candidate_roots']} candidate roots, conduction {s['conduction']}"
        ),
        (
            f"sampler {s['sampler']}: {s['particles']} particles, {s['iterations']} iterations, "
            f"{s['simulations']} simulations, {s['wall_time_s']:.0f} s ({s['stop_reason']})"
        ),
        (
            f"roots: {s['root_count_true']} true, {s['root_count_best']} in the best particle; "
            f"true->found {s['root_error_mm']:.1f} mm (misses), found->true "
            f"{s['root_error_found_to_true_mm']:.1f} mm (extra roots)"
        ),
    ]
    for name, err in s["speed_error_best"].items():
        inside = "inside" if s["truth_in_90pct_interval"][name] else "OUTSIDE"
        lines.append(
            f"{name:>12}: true {s['truth']['speeds'][name]:.3f} mm/ms, best "
            f"{s['best_speeds'][name]:.3f} (error {err:+.3f}), posterior mean "
            f"{s['posterior_mean_speeds'][name]:.3f}; truth {inside} the 90% interval"
        )
    lines.append(f"PCC: best {s['best_pcc']:.3f}, population {s['population_pcc_mean']:.3f} ± {s['population_pcc_std']:.3f}")
    lines.append(f"total {s['demo_total_time_s']:.0f} s; files in {out}")
    return "\n".join(lines)


def demo_to_folder(
    out,
    *,
    recipe=None,
    conduction=None,
    seed: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: str = "auto",
    spacing_mm: float | None = None,
) -> dict:
    """The ``purkinfer demo`` job: recipe, conduction and the output folder checked first (a
    finished one is refused unless ``resume`` or ``overwrite``), a line on stderr saying fresh
    or resumed, then :func:`run_demo`. Returns its summary (:func:`demo_report` prints it)."""
    from .inference import announce
    from .outputs import output_folder
    from .recipes import load_conduction, load_recipe

    recipe = load_recipe(recipe)
    conduction = load_conduction(conduction, recipe)
    out = output_folder(out, finished="summary.json", overwrite=overwrite, resume=resume)
    announce(out, resume, overwrite)
    return run_demo(recipe, conduction, out, seed=seed, progress=progress, resume=resume, spacing_mm=spacing_mm)
