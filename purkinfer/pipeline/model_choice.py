"""The model-choice job behind ``purkinfer compare-models``: posterior probabilities of conduction
configurations (pk200, pk400, simultaneous, lbbb, rbbb or any conduction TOML) for one target.

Each configuration is inferred by its own SMC-ABC run per seed (through
:func:`purkinfer.pipeline.disease.compare_conduction`, which runs one inference per
configuration); the ABC evidence of each at a common tolerance gives the probabilities
(:mod:`purkinfer.infer.model_choice` says how and why).

Files in the output folder: ``seed-S/<configuration>/`` (each run's inference folder, as
``purkinfer infer`` writes it), ``summary.json`` and ``probabilities.png`` (bar chart of the
probabilities with ± 1 Monte Carlo error bars). :func:`model_choice_from_folders` does the same
from inference folders that already exist (e.g. repeats run separately).
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

from ..config import number
from ..errors import ConfigError, SimulationError, where
from ..infer.model_choice import EVIDENCE_SAMPLERS, check_model_prior, model_probabilities
from .recipes import Recipe, load_conduction, load_recipe

SOURCE = "compare-models"


def _check_inputs(configurations, recipe: Recipe, seeds, epsilon) -> tuple[list, list, list]:
    """(specs, names, seeds) checked before any work."""
    if isinstance(configurations, (str, Path)) or not hasattr(configurations, "__iter__"):
        raise ConfigError(
            f"{where(SOURCE, 'conduction')}: expected a list of configurations (names or TOMLs), got {configurations!r}"
        )
    specs = list(configurations)
    if len(specs) < 2:
        raise ConfigError(
            f"{where(SOURCE, 'conduction')}: expected at least 2 configurations to "
            f"compare, got {len(specs)} ({[str(s) for s in specs]})"
        )
    names, stems = [], []
    for i, spec in enumerate(specs):
        if not isinstance(spec, (str, Path)):
            raise ConfigError(
                f"{where(SOURCE, f'conduction[{i}]')}: expected a shipped name or a TOML path, got {type(spec).__name__}"
            )
        names.append(load_conduction(spec, recipe).name)
        stems.append(Path(str(spec)).stem)
    for label, values in (("names", names), ("file names", stems)):
        if len(set(values)) != len(values):
            raise ConfigError(f"{where(SOURCE, 'conduction')}: configurations must have distinct {label}, got {values}")
    if recipe.sampler not in EVIDENCE_SAMPLERS:
        raise ConfigError(
            f"{where(recipe.source, 'sampler.name')}: model choice needs one of "
            f"{list(EVIDENCE_SAMPLERS)} (their history carries the evidence), got "
            f"{recipe.sampler!r}"
        )
    seeds = [recipe.seed] if seeds is None else list(seeds)
    if not seeds:
        raise ConfigError(f"{where(SOURCE, 'seeds')}: expected at least one seed")
    seeds = [number(s, SOURCE, "seeds", integer=True, low=0) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{where(SOURCE, 'seeds')}: expected distinct seeds, got {seeds}")
    if epsilon not in (None, "max", "min"):
        number(epsilon, SOURCE, "epsilon", positive=True)
    return specs, names, seeds


def compare_models(
    subject,
    configurations,
    recipe=None,
    *,
    target=None,
    seeds=None,
    out=None,
    epsilon=None,
    model_prior: dict | None = None,
    stop: dict | None = None,
    progress: str = "auto",
) -> dict:
    """Posterior probabilities of conduction configurations for one target.

    Args:
        subject: a Subject, a spec (``"dti004"``, ``"synthetic:4"``) or a Heart.
        configurations: two or more shipped names or conduction TOMLs.
        recipe: one recipe for every configuration (object, name or TOML; None: ``quick``); its
            sampler must be ``smc-abc`` or ``smc-mala``.
        target: the ECG to fit (None: the subject's).
        seeds: distinct seeds, one independent run per seed and configuration (None: the
            recipe's seed); with two or more the Monte Carlo error includes their spread.
        out: folder for the run folders, ``summary.json`` and ``probabilities.png`` (None: the
            runs go to a temporary folder and nothing is kept).
        epsilon: the common tolerance (discrepancy units), ``"max"`` (default) or ``"min"`` of
            the runs' final tolerances.
        model_prior: configuration name -> prior probability (default uniform).
        stop: a stop rule replacing the recipe's.
        progress: ``"auto"``, ``"bar"``, ``"log"`` or ``"off"``, for each run.

    Returns:
        the ``summary.json`` fields: ``probabilities`` and ``mc_error`` (name -> value),
        ``evidence``, ``final_tolerances``, ``epsilon``, ``best_pcc``, ``mean_pcc``,
        ``lv_rv_delay_ms`` and ``activation`` per configuration, ``preferred``.
    """
    from ..subjects import Subject, load_subject
    from .disease import compare_conduction

    recipe = recipe if isinstance(recipe, Recipe) else load_recipe(recipe)
    specs, names, seeds = _check_inputs(configurations, recipe, seeds, epsilon)
    check_model_prior(model_prior, names, SOURCE)
    if not isinstance(subject, Subject) and not hasattr(subject, "nodes"):
        subject = load_subject(subject)
    with tempfile.TemporaryDirectory(prefix="purkinfer-models-") as scratch:
        root = Path(scratch) if out is None else Path(out)
        for seed in seeds:
            compare_conduction(
                subject, specs, recipe, target=target, seed=seed, out=root / f"seed-{seed}", stop=stop, progress=progress
            )
        folders = {n: [root / f"seed-{seed}" / Path(str(spec)).stem for seed in seeds] for n, spec in zip(names, specs)}
        summary = model_choice_from_folders(folders, epsilon=epsilon, model_prior=model_prior, extra={"recipe": recipe.source})
        if out is None:
            summary["runs"] = {}
        else:
            summary["runs"] = {n: [str(f.relative_to(root)) for f in fs] for n, fs in folders.items()}
            write_outputs(summary, Path(out))
    return summary


def _mean(values) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(values)) if values else None


def model_choice_from_folders(folders, *, epsilon=None, model_prior: dict | None = None, extra: dict | None = None) -> dict:
    """Model choice from finished inference folders (as ``purkinfer infer`` or
    ``compare-conduction`` write them): ``folders`` maps a configuration name to its folders,
    one per independent repeat (seed). The runs must share the recipe (its sampler ``smc-abc``
    or ``smc-mala``: the discrepancy and the priors' form) and the target; subject, window and
    fitted leads are checked. Returns the ``summary.json`` fields (see :func:`compare_models`);
    ``extra`` is merged in."""
    from ..infer.posterior import Posterior

    if not hasattr(folders, "items") or len(folders) < 2:
        raise ConfigError(
            f"{where(SOURCE, 'conduction')}: expected at least 2 configurations to "
            f"compare, got {len(folders) if hasattr(folders, '__len__') else folders!r}"
        )
    names = [str(n) for n in folders]
    check_model_prior(model_prior, names, SOURCE)
    runs, summaries = {}, {}
    for name, paths in folders.items():
        paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
        runs[name] = [Posterior.load(p) for p in paths]
        summaries[name] = []
        for path, post in zip(paths, runs[name]):
            file = path / "summary.json"
            if not file.is_file():
                raise ConfigError(f"{where(str(file), 'summary')}: file not found; is {path} a finished inference folder?")
            summaries[name].append({**json.loads(file.read_text()), "median_discrepancy": float(post.discrepancy.median())})
    for key in ("subject", "window_ms", "leads_fitted"):
        values = {json.dumps(s.get(key)) for n in names for s in summaries[n]}
        if len(values) > 1:
            raise SimulationError(
                f"{where(SOURCE, key)}: the runs differ in {key} ({sorted(values)}), "
                "so their discrepancies (and evidence) are not comparable"
            )
    choice = model_probabilities(runs, epsilon=epsilon, prior=model_prior, source=SOURCE)
    return {**_summary(choice, summaries, names), **(extra or {})}


def _summary(choice, summaries, names) -> dict:
    first = summaries[names[0]][0]
    delay = {
        n: {
            k: _mean([s["activation"][k]["lv_rv_delay_ms"] for s in summaries[n]])
            for k in ("best", "posterior_mean", "posterior_std")
        }
        for n in names
    }
    return {
        "subject": first["subject"],
        "sampler": first["sampler"],
        "configurations": names,
        "seeds": {n: [s["seed"] for s in summaries[n]] for n in names},
        "probabilities": choice.probabilities,
        "mc_error": choice.mc_error,
        "mc_error_method": choice.mc_error_method,
        "mc_error_note": (
            "binomial: the within-run error of the surviving fractions, a lower bound (it ignores "
            "the correlation MCMC copies leave); repeats: the spread over seeds, which was the "
            "larger one on real hearts. Give two or more seeds when the error matters."
        ),
        "preferred": max(choice.probabilities, key=choice.probabilities.get),
        "model_prior": choice.prior,
        "epsilon": choice.epsilon,
        "epsilon_rule": choice.epsilon_rule,
        "evidence": {
            n: {
                "evidence": choice.evidence[n],
                "log_evidence": choice.log_evidence_mean[n],
                "mc_error": choice.evidence_mc_error[n],
                "log_evidence_per_seed": choice.to_dict()["log_evidence"][n],
            }
            for n in names
        },
        "final_tolerances": {n: [t if math.isfinite(t) else None for t in v] for n, v in choice.final_tolerances.items()},
        "best_pcc": {n: max(s["best_pcc"] for s in summaries[n]) for n in names},
        "mean_pcc": {n: _mean([s["population_pcc_mean"] for s in summaries[n]]) for n in names},
        "best_discrepancy": {n: min(s["best_discrepancy"] for s in summaries[n]) for n in names},
        "median_discrepancy": {n: _mean([s["median_discrepancy"] for s in summaries[n]]) for n in names},
        "lv_rv_delay_ms": delay,
        "activation": {n: [s["activation"] for s in summaries[n]] for n in names},
        "simulations": {n: [s["simulations"] for s in summaries[n]] for n in names},
        "window_ms": first["window_ms"],
        "method": "ABC evidence Z(eps) = P(D <= eps | configuration) from separate SMC-ABC runs "
        "(product of surviving fractions), at a common eps; probabilities ∝ prior × Z; "
        "Monte Carlo error by the delta method from the larger of the spread over seeds "
        "and the binomial error of the surviving fractions",
    }


def write_outputs(summary: dict, out: Path) -> None:
    """``summary.json`` and ``probabilities.png`` into ``out`` (atomically)."""
    from .outputs import atomic, write_json

    with atomic(out / "probabilities.png") as tmp:
        plot_probabilities(summary, tmp)
    write_json(out / "summary.json", summary)


def plot_probabilities(summary: dict, path) -> Path:
    """Bar chart of the posterior probability of each configuration, ± 1 Monte Carlo error, with
    each configuration's best PCC written above its bar."""
    from matplotlib.figure import Figure

    from ..plotting import wrap_title

    names = summary["configurations"]
    p = [summary["probabilities"][n] for n in names]
    err = [summary["mc_error"][n] for n in names]
    fig = Figure(figsize=(1.6 * len(names) + 2.0, 3.6))
    ax = fig.subplots()
    x = np.arange(len(names))
    ax.bar(x, p, yerr=err, capsize=6, color="tab:blue", alpha=0.8)
    for i, n in enumerate(names):
        ax.text(x[i], min(p[i] + err[i], 1.0) + 0.02, f"best PCC {summary['best_pcc'][n]:.2f}", ha="center", fontsize=8)
    ax.set_xticks(x, names)
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("posterior probability (± 1 MC error)")
    title = f"{summary['subject']}: ε = {summary['epsilon']:.4g}, {max(map(len, summary['seeds'].values()))} seed(s) each"
    ax.set_title(wrap_title(title, fig.get_figwidth(), 12))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return Path(path)


def _parse_prior(items) -> dict | None:
    """A model prior from ``NAME=PROBABILITY`` items (a dict is taken as it is)."""
    if not items:
        return None
    if isinstance(items, dict):
        return dict(items)
    out = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        try:
            out[name] = float(value) if sep else None
        except ValueError:
            out[name] = None
        if out[name] is None:
            raise ConfigError(f"{where(SOURCE, '--model-prior')}: expected NAME=PROBABILITY, got {item!r}")
    return out


def _parse_epsilon(value):
    """A tolerance from a number, a numeric string, ``"max"``, ``"min"`` or None."""
    if value is None or value in ("max", "min"):
        return value
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where(SOURCE, '--epsilon')}: expected a positive number, 'max' or 'min', got {value!r}") from None


def compare_models_to_folder(
    subject,
    configurations,
    out,
    *,
    recipe="quick",
    seeds=None,
    target_ecg=None,
    epsilon=None,
    model_prior=None,
    overwrite: bool = False,
    progress: str = "auto",
) -> dict:
    """The ``purkinfer compare-models`` job: every input checked before the subject loads, then
    :func:`compare_models` into ``out`` (``summary.json``, ``probabilities.png``; a finished
    folder is refused unless ``overwrite``).

    ``epsilon``: a number (or its text), ``"max"`` or ``"min"``; ``model_prior``: a dict or
    ``NAME=PROBABILITY`` items; ``target_ecg``: a QRS CSV or a raw record. Returns the
    probabilities, their errors, the preferred configuration, epsilon and the best PCCs."""
    from ..subjects import load_subject
    from .inference import load_target
    from .outputs import output_folder

    recipe = load_recipe(recipe)
    epsilon = _parse_epsilon(epsilon)
    prior = _parse_prior(model_prior)
    specs, names, seeds = _check_inputs(configurations, recipe, seeds, epsilon)
    check_model_prior(prior, names, SOURCE)
    target, _ = load_target(target_ecg) if target_ecg else (None, {})
    out = output_folder(out, finished="summary.json", overwrite=overwrite)
    summary = compare_models(
        load_subject(subject),
        specs,
        recipe,
        target=target,
        seeds=seeds,
        out=out,
        epsilon=epsilon,
        model_prior=prior,
        progress=progress,
    )
    return {k: summary[k] for k in ("probabilities", "mc_error", "preferred", "epsilon", "best_pcc")}
