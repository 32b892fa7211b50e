"""Virtual cohorts: synthetic subjects of varied shape, each with a hidden truth drawn from a
recipe's prior and its simulated 12-lead QRS, written as ordinary subject folders that
``purkinfer cohort`` reads; and the recovery statistics of a finished cohort against the truths.

A subject folder ``OUT/<name>/`` holds ``heart.vtu`` (nodes in mm, tetrahedra and every node
field: fibre frame, ``ab rt tm tv``), ``lv_endocardium.vtx`` / ``rv_endocardium.vtx`` (0-based
node lists), ``electrodes.json`` (mm), ``qrs.csv`` (the simulated raw pseudo-ECG cut at the end of
its QRS, 1 kHz), ``subject.toml`` (format ``"vtk"``, its ``[ecg]`` the ``qrs.csv``),
``truth.json`` (the hidden activation, the :class:`~purkinfer.forward.Activation` JSON) and
``shape.json`` (the :class:`~purkinfer.geometry._biv_shape.BiventricleShape`, mm). The truth is
drawn, and the target simulated, on the heart *as loaded back* from these files, so the
inference sees exactly the heart the target came from.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np

from ..errors import GeometryError
from .outputs import write_json, write_text

__all__ = ["make_virtual_cohort", "prior_truth", "random_heart", "recovery_summary", "recovery_table", "write_virtual_subject"]


def random_heart(rng: np.random.Generator, spread: float = 0.1, spacing_mm: float = 4.0):
    """A synthetic heart of random shape: every dimension of the adult default
    :class:`BiventricleShape` scaled by an independent factor uniform in [1 - spread,
    1 + spread]; shapes the synthetic mesher refuses (e.g. an RV that no longer wraps the septum)
    are drawn again. Returns (shape, Heart at ``spacing_mm`` mm)."""
    from ..geometry._biv_shape import BiventricleShape
    from ..geometry.synthetic import synthetic_biventricle

    base = BiventricleShape()
    for _ in range(100):
        kw = {
            f.name: float(getattr(base, f.name) * rng.uniform(1 - spread, 1 + spread))
            for f in fields(base)
            if f.name != "rv_endo_axes"
        }
        kw["rv_endo_axes"] = tuple(float(a * rng.uniform(1 - spread, 1 + spread)) for a in base.rv_endo_axes)
        shape = BiventricleShape(**kw)
        try:
            return shape, synthetic_biventricle(spacing_mm=spacing_mm, shape=shape)
        except GeometryError:
            continue
    raise GeometryError(f"random_heart: field 'spread': no valid shape in 100 draws with spread {spread}; use a smaller spread")


def prior_truth(heart, recipe, conduction, generator, system=None):
    """A hidden truth drawn from ``recipe``'s prior on ``heart``: inferred speeds from the box
    prior (with its orderings), fixed speeds as the recipe fixes them, a root set from the
    root-count prior over the conduction system's candidates, each root at its Purkinje time.
    Returns an :class:`~purkinfer.forward.Activation` (mm/ms, mesh nodes, ms)."""
    import torch

    from ..forward.activation import Activation
    from ..infer import BoxPrior, JointPrior, ParameterLayout
    from ..infer.priors import parse_ordering
    from .heart_problem import conduction_system
    from .root_prior import root_set_prior

    system = system if system is not None else conduction_system(heart, conduction)
    cands = np.asarray(system.candidates, dtype=np.int64)
    times = np.asarray(system.root_times(conduction), dtype=np.float64)
    names = recipe.inferred
    layout = ParameterLayout(names, len(cands))
    box = BoxPrior(
        [recipe.speeds[n][0] for n in names],
        [recipe.speeds[n][1] for n in names],
        [parse_ordering(t, list(names), recipe.source) for t in recipe.orderings],
        names,
    )
    prior = JointPrior(layout, box, root_set_prior(recipe.roots, system.candidate_ventricle, recipe.source, heart.name))
    theta = prior.sample((1,), generator=generator)[0].to(torch.float64)
    speeds = dict(recipe.fixed)
    speeds.update({n: float(v) for n, v in zip(names, layout.continuous_part(theta[None])[0])})
    chosen = layout.roots_part(theta[None])[0].numpy().astype(bool)
    return Activation(speeds, cands[chosen], times[chosen])


def _write_vtx(path: Path, mask) -> None:
    idx = np.flatnonzero(np.asarray(mask))
    write_text(path, f"{len(idx)}\nintra\n" + "".join(f"{i}\n" for i in idx))


def _subject_toml(name: str, folder: Path, with_ecg: bool, description: str) -> str:
    text = (
        f'name = "{name}"\ndescription = "{description}"\nformat = "vtk"\n'
        f'data = "{folder.resolve().as_posix()}"\nunits = "mm"\n\n[files]\nmesh = "heart.vtu"\n'
        'lv_endocardium = "lv_endocardium.vtx"\nrv_endocardium = "rv_endocardium.vtx"\n'
        'electrodes = "electrodes.json"\n'
    )
    if with_ecg:
        text += '\n[ecg]\nfile = "qrs.csv"\nlayout = "table"\ntime_column = "time_ms"\n'
    return text


def write_virtual_subject(folder, name: str, shape, heart, recipe, conduction, generator) -> Path:
    """Write ``heart`` (the synthetic biventricle of ``shape``) as a subject folder, load it
    back, draw its truth (:func:`prior_truth`) and simulate its target; returns
    the ``subject.toml`` path (see the module docstring for the files)."""
    from ..geometry.io import write_heart_vtu
    from ..subjects import load_subject_toml
    from .heart_problem import conduction_system
    from .simulate import simulated_qrs

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_heart_vtu(heart, folder / "heart.vtu")
    _write_vtx(folder / "lv_endocardium.vtx", heart.lv_endocardium)
    _write_vtx(folder / "rv_endocardium.vtx", heart.rv_endocardium)
    write_json(folder / "electrodes.json", {k: [float(x) for x in v] for k, v in heart.electrodes.items()}, indent=1)
    write_json(folder / "shape.json", asdict(shape), indent=1)
    toml = folder / "subject.toml"
    desc = "virtual subject: synthetic biventricle of a random shape (shape.json, mm)"
    write_text(toml, _subject_toml(name, folder, False, desc))
    loaded = load_subject_toml(toml).heart
    truth = prior_truth(loaded, recipe, conduction, generator, system=conduction_system(loaded, conduction))
    target = simulated_qrs(loaded, truth, **{k: v for k, v in recipe.simulator.items() if k != "batch_size"})
    target.to_csv(folder / "qrs.csv")
    truth.write(folder / "truth.json")
    write_text(toml, _subject_toml(name, folder, True, desc))  # the target last: a finished folder
    return toml


def make_virtual_cohort(
    n_subjects: int,
    out,
    *,
    recipe="quick",
    conduction="pk200",
    seeds=(1,),
    spacing_mm: float = 4.0,
    spread: float = 0.1,
    seed: int = 0,
) -> Path:
    """Write ``n_subjects`` virtual subjects ``OUT/virtual-001 ...`` and ``OUT/cohort.toml``
    (every subject × ``conduction`` × ``seeds`` with ``recipe``, the recipe and configuration the
    truths were drawn under). Deterministic in ``seed``; a subject folder that already holds its
    ``truth.json`` is kept. Returns the cohort TOML path."""
    import torch

    from ..config import number
    from .recipes import load_conduction, load_recipe

    n = number(n_subjects, "virtual cohort", "subjects", integer=True, low=1)
    rec = load_recipe(recipe)
    cond = load_conduction(conduction, rec)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = []
    for k in range(n):
        name = f"virtual-{k + 1:03d}"
        names.append(name)
        if (out / name / "truth.json").is_file() and (out / name / "qrs.csv").is_file():
            continue
        rng = np.random.default_rng([seed, k])
        generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
        shape, heart = random_heart(rng, spread, spacing_mm)
        write_virtual_subject(out / name, name, shape, heart, rec, cond, generator)
    recipe_spec = str(Path(rec.source).resolve()) if Path(str(recipe)).is_file() else str(recipe)
    cond_spec = str(Path(conduction).resolve()) if Path(str(conduction)).is_file() else str(conduction)
    text = (
        f'description = "virtual cohort: {n} synthetic subjects, truths from the prior of '
        f'{Path(rec.source).stem}"\nrecipe = "{recipe_spec}"\nconductions = ["{cond_spec}"]\n'
        f"seeds = {[int(s) for s in seeds]}\n"
        + "".join(f'\n[[subjects]]\nsubject = "{name}/subject.toml"\nname = "{name}"\n' for name in names)
    )
    return write_text(out / "cohort.toml", text)


def recovery_table(cohort_toml, runs):
    """Recovery statistics of a finished virtual cohort: one row per done job with, per inferred
    speed, the truth, the posterior mean, its error (mm/ms) and whether the truth lies in the 90 %
    interval; root-location errors of the best particle both ways (mm: ``root_true_to_found``,
    misses; ``root_found_to_true``, extra roots); true and best root counts. Returns a DataFrame."""
    import pandas as pd

    from ..forward.activation import Activation
    from ..infer import Posterior
    from ..subjects import load_subject_toml
    from .cohort.study import read_cohort
    from .cohort.table import INTERVAL
    from .demo import root_errors_mm

    cohort = read_cohort(cohort_toml)
    rows, hearts = [], {}
    for job in cohort.jobs:
        folder = Path(runs) / job.id
        row_file = folder / "row.json"
        if not row_file.is_file():
            continue
        truth = Activation.read(Path(job.subject_spec).parent / "truth.json")
        if job.subject_spec not in hearts:
            hearts[job.subject_spec] = load_subject_toml(job.subject_spec).heart
        heart = hearts[job.subject_spec]
        post = Posterior.load(folder)
        summary = json.loads((folder / "summary.json").read_text())
        q, mean = post.quantiles(INTERVAL), post.mean()
        row = {
            "job": job.id,
            "subject": job.subject,
            "configuration": job.configuration,
            "seed": job.seed,
            "best_pcc": summary["best_pcc"],
        }
        for name in post.layout.continuous:
            t = float(truth.speeds[name])
            row[f"{name}_true"] = t
            row[f"{name}_mean"] = float(mean[name])
            row[f"{name}_error"] = float(mean[name]) - t
            row[f"{name}_covered"] = bool(q[name][0] <= t <= q[name][1])
        err = root_errors_mm(heart, np.asarray(truth.root_nodes), summary["best_roots"])
        row.update(
            root_true_to_found=err["true_to_found"],
            root_found_to_true=err["found_to_true"],
            roots_true=len(truth.root_nodes),
            roots_best=len(summary["best_roots"]),
        )
        rows.append(row)
    return pd.DataFrame(rows)


def recovery_summary(table) -> dict:
    """Cohort-level recovery: per speed the 90 %-interval coverage (fraction of jobs), the mean
    and RMS error (mm/ms); the median root errors (mm) and the mean |true - best| root count."""
    out = {"jobs": len(table)}
    if not len(table):
        return out
    for col in [c for c in table.columns if c.endswith("_covered")]:
        name = col[: -len("_covered")]
        e = table[f"{name}_error"].astype(float)
        out[name] = {
            "coverage_90": float(table[col].mean()),
            "mean_error": float(e.mean()),
            "rms_error": float(np.sqrt((e**2).mean())),
        }
    out["root_true_to_found_median_mm"] = float(table["root_true_to_found"].median())
    out["root_found_to_true_median_mm"] = float(table["root_found_to_true"].median())
    out["root_count_abs_error_mean"] = float((table["roots_best"] - table["roots_true"]).abs().mean())
    out["best_pcc_mean"] = float(table["best_pcc"].mean())
    return out
