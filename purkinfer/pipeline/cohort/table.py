"""The cohort's table: one row per job (:func:`result_row`), the tidy DataFrame
(:func:`cohort_table`), the paper's Table 1 layout (:func:`pcc_summary`,
:func:`cohort_markdown`) and the table files."""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "INTERVAL",
    "SEGMENTS",
    "base_row",
    "cohort_markdown",
    "cohort_summary",
    "cohort_table",
    "pcc_summary",
    "result_row",
    "write_table",
]

#: Bull's-eye segments per ventricle (AHA 17).
SEGMENTS = 17
#: The quantiles of the posterior interval reported per inferred speed (a 90 % interval).
INTERVAL = (0.05, 0.95)


def base_row(job) -> dict:
    """The row of a :class:`~.schema.Job` before (or without) a result: its labels,
    ``status = "failed"`` and ``reused = False`` (True marks a finished job whose earlier result
    a later run of the cohort took over instead of running it again)."""
    return {
        "job": job.id,
        "subject": job.subject,
        "configuration": job.configuration,
        "seed": int(job.seed),
        "recipe": Path(job.recipe).stem,
        "target": job.target,
        "status": "failed",
        "reused": False,
        "error": None,
    }


def result_row(job, result) -> dict:
    """The table row of a finished job from its :class:`InferenceResult`: counts, timings, PCCs,
    posterior mean and 90 % interval of each inferred speed (mm/ms), the best particle's root
    count and its roots per bull's-eye segment (``roots_lv_01`` .. ``roots_rv_17``)."""
    import numpy as np

    from ...conduction import bullseye_segments

    s, post = result.summary, result.posterior
    row = base_row(job)
    row.update(
        {
            k: s[k]
            for k in (
                "simulations",
                "iterations",
                "wall_time_s",
                "best_pcc",
                "population_pcc_mean",
                "population_pcc_std",
                "best_discrepancy",
                "stop_reason",
                "time_capped",
                "particles",
            )
        }
    )
    row["status"] = "done"
    mean = post.mean()
    q = post.quantiles(INTERVAL)
    for name in post.layout.continuous:
        row[f"{name}_mean"] = float(mean[name])
        row[f"{name}_q05"] = float(q[name][0])
        row[f"{name}_q95"] = float(q[name][1])
    heart, system = result.problem.heart, result.problem.system
    roots = np.asarray(s["best_roots"], dtype=np.int64)
    vent = dict(zip(np.asarray(system.candidates).tolist(), np.asarray(system.candidate_ventricle).tolist()))
    seg = bullseye_segments(np.asarray(heart.ab)[roots], np.asarray(heart.rt)[roots])
    row["roots_best"] = len(roots)
    for code, name in ((0, "lv"), (1, "rv")):
        for k in range(1, SEGMENTS + 1):
            row[f"roots_{name}_{k:02d}"] = int(sum(1 for n, g in zip(roots.tolist(), seg.tolist()) if g == k and vent[n] == code))
    return row


def cohort_table(rows):
    """A tidy DataFrame from job rows (columns in a fixed order; missing values NaN/None)."""
    import pandas as pd

    first = [
        "job",
        "subject",
        "configuration",
        "seed",
        "recipe",
        "status",
        "error",
        "attempts",
        "resumed_from_iteration",
        "simulations",
        "iterations",
        "wall_time_s",
        "job_time_s",
        "best_pcc",
        "population_pcc_mean",
        "population_pcc_std",
        "best_discrepancy",
        "particles",
        "stop_reason",
        "time_capped",
        "roots_best",
    ]
    df = pd.DataFrame(list(rows))
    for col in first:
        if col not in df:
            df[col] = None
    speeds = sorted(c for c in df.columns if c.endswith(("_mean", "_q05", "_q95")) and c not in first)
    segs = sorted(c for c in df.columns if c.startswith(("roots_lv_", "roots_rv_")))
    rest = [c for c in df.columns if c not in first + speeds + segs]
    return df[first + speeds + segs + rest]


def write_table(table, out) -> None:
    """``cohort.parquet``, ``cohort.csv`` and ``cohort.md`` into ``out`` (each written to a
    temporary name and renamed)."""
    from ..outputs import atomic, write_text

    out = Path(out)
    with atomic(out / "cohort.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    with atomic(out / "cohort.csv") as tmp:
        table.to_csv(tmp, index=False)
    write_text(out / "cohort.md", cohort_markdown(table))


def cohort_summary(table, out) -> dict:
    """What ``purkinfer cohort`` prints: job counts (done in this run, skipped because an earlier
    run finished them, failed), the simulations of all jobs and the paths of the table and its
    markdown summary in ``out``."""
    done = table["status"] == "done"
    reused = table["reused"].eq(True) if "reused" in table else done & False
    counts = {
        "done": int((done & ~reused).sum()),
        "skipped": int(reused.sum()),
        "failed": int((table["status"] == "failed").sum()),
    }
    out = Path(out)
    return {
        "jobs": len(table),
        **counts,
        "simulations": int(table["simulations"].fillna(0).sum()),
        "table": str(out / "cohort.parquet"),
        "summary": str(out / "cohort.md"),
    }


def pcc_summary(table, column: str = "population_pcc_mean"):
    """(configurations, subjects, mean, std, n): ``column`` over the seeds of each finished
    (subject, configuration); mean/std are (C, S) arrays, std the corrected one (NaN for n < 2)."""
    import numpy as np

    ok = table[table["status"] == "done"]
    configs = list(dict.fromkeys(table["configuration"]))
    subjects = list(dict.fromkeys(table["subject"]))
    mean = np.full((len(configs), len(subjects)), np.nan)
    std, n = mean.copy(), np.zeros(mean.shape, dtype=int)
    for i, c in enumerate(configs):
        for j, s in enumerate(subjects):
            v = ok.loc[(ok["configuration"] == c) & (ok["subject"] == s), column].astype(float)
            v = v[np.isfinite(v)]
            n[i, j] = len(v)
            if len(v):
                mean[i, j] = float(v.mean())
                std[i, j] = float(v.std(ddof=1)) if len(v) > 1 else np.nan
    return configs, subjects, mean, std, n


def cohort_markdown(table) -> str:
    """Markdown tables like the paper's Table 1: PCC mean (± corrected std over seeds) per
    configuration (rows) × subject (columns), for the population-mean and the best PCC, plus
    the job counts."""
    parts = []
    for column, what in (("population_pcc_mean", "population-mean PCC"), ("best_pcc", "best-particle PCC")):
        configs, subjects, mean, std, n = pcc_summary(table, column)
        lines = [f"| {what}, mean (± std) over seeds | " + " | ".join(subjects) + " |", "|---|" + "---|" * len(subjects)]
        for i, c in enumerate(configs):
            cells = []
            for j in range(len(subjects)):
                if n[i, j] == 0:
                    cells.append("—")
                elif n[i, j] == 1:
                    cells.append(f"{mean[i, j]:.2f} (n = 1)")
                else:
                    cells.append(f"{mean[i, j]:.2f} (±{std[i, j]:.2f})")
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    counts = table["status"].value_counts().to_dict()
    failed = table[table["status"] == "failed"]
    text = "\n\n".join(parts) + (
        "\n\nPCC between the target and the simulated 12-lead QRS; std is the corrected "
        "standard deviation over seeds. Jobs: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + ".\n"
    )
    capped = table[table["time_capped"].eq(True)]  # None (unknown) counts as not capped
    if len(capped):
        text += (
            "\nStopped by the recipe's time cap (results depend on machine speed, not "
            "reproducible): " + ", ".join(f"`{j}`" for j in capped["job"]) + ".\n"
        )
    if len(failed):
        text += "\nFailed jobs:\n\n" + "\n".join(f"- `{r.job}`: {r.error}" for r in failed.itertuples()) + "\n"
    return text
