"""Conduction disease: the comparison of conduction hypotheses (normal, LBBB, RBBB, ...) for one
target, judged by the discrepancy and read by the activation statistics clinicians read a
bundle-branch block by (:func:`~.summaries.activation_statistics`)."""

from __future__ import annotations

__all__ = ["compare_conduction", "compare_conduction_to_folder"]


def compare_conduction(
    subject, configurations, recipe=None, *, target=None, seed=None, out=None, stop: dict | None = None, progress: str = "auto"
) -> dict:
    """Infer ``target`` under each conduction configuration (names or TOMLs, e.g. ``["pk200",
    "lbbb", "rbbb"]``) with the same recipe and seed, and say which explains it best.

    The criterion is the median discrepancy of each final ABC population (the same discrepancy
    and target for every configuration, so the values are comparable; the median of the
    population is less noisy than its best particle). This is a discrepancy comparison, not a
    Bayes factor. Returns {"configurations": {name: {best_discrepancy, median_discrepancy,
    best_pcc, lv_rv_delay_ms, ...}}, "preferred": name}.
    """
    from pathlib import Path

    from .inference import infer

    rows = {}
    for spec in configurations:
        folder = None if out is None else Path(out) / str(Path(str(spec)).stem)
        result = infer(subject, recipe, spec, target=target, seed=seed, out=folder, stop=stop, progress=progress)
        s = result.summary
        rows[s["conduction"]] = {
            "best_discrepancy": s["best_discrepancy"],
            "median_discrepancy": float(result.posterior.discrepancy.median()),
            "best_pcc": s["best_pcc"],
            "population_pcc_mean": s["population_pcc_mean"],
            "lv_rv_delay_ms": s["activation"]["posterior_mean"]["lv_rv_delay_ms"],
            "lv_rv_delay_std_ms": s["activation"]["posterior_std"]["lv_rv_delay_ms"],
            "best_lv_rv_delay_ms": s["activation"]["best"]["lv_rv_delay_ms"],
            "septal_breakthrough_ms": s["activation"]["best"]["septal_breakthrough_ms"],
            "best_roots": s["best_roots"],
        }
    preferred = min(rows, key=lambda k: rows[k]["median_discrepancy"])
    return {"configurations": rows, "preferred": preferred, "criterion": "lowest median discrepancy of the final population"}


def compare_conduction_to_folder(
    subject, configurations, out, *, recipe="lbbb", target_ecg=None, seed: int | None = None, progress: str = "auto"
) -> dict:
    """The ``purkinfer compare-conduction`` job: every input (recipe, configurations, target CSV,
    output folder) checked before the subject loads; one inference folder per configuration and
    ``comparison.json`` in ``out`` (:func:`compare_conduction`'s result). Returns the preferred
    configuration and, per configuration, the median discrepancy and the LV-RV delay (ms)."""
    from ..signals import ECG
    from ..subjects import load_subject
    from .outputs import output_folder, write_json
    from .recipes import load_conduction, load_recipe

    recipe = load_recipe(recipe)
    for spec in configurations:
        load_conduction(spec, recipe)
    target = ECG.from_csv(target_ecg) if target_ecg else None
    out = output_folder(out, finished="comparison.json")
    result = compare_conduction(
        load_subject(subject), configurations, recipe, target=target, seed=seed, out=out, progress=progress
    )
    write_json(out / "comparison.json", result)
    return {
        "preferred": result["preferred"],
        "median_discrepancy": {k: v["median_discrepancy"] for k, v in result["configurations"].items()},
        "lv_rv_delay_ms": {k: v["lv_rv_delay_ms"] for k, v in result["configurations"].items()},
    }
