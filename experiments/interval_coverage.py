"""Are the posterior intervals calibrated? Empirical coverage of the 50 % and 90 % intervals.

N truths are drawn from the recipe's prior on the synthetic heart (speeds from the box prior, a
root set from the root-count prior, each root at its Purkinje time); each truth's simulated QRS is
inferred with every recipe given; for each inferred speed the weighted 50 % and 90 % central
intervals are checked against the truth, and for the roots the posterior mass within r mm of each
true root (the weight of particles with a root that close) is averaged. Coverage is reported
against nominal with its binomial standard error, as a table and a figure.

    python experiments/interval_coverage.py [--truths 20] [--recipes quick smc-abc] [--spacing 4]
        [--radius 5 10] [--out runs/coverage]

(Not named ``coverage.py``, as the issue asks: a script of that name beside numba shadows the
``coverage`` package numba imports.)

Resumable: each (truth, recipe) inference is an ordinary inference folder under OUT (a finished
one is read back, an interrupted one resumes from its checkpoint). Writes ``OUT/coverage.csv``
(one row per truth × recipe × speed), ``OUT/coverage.md`` and ``OUT/coverage.png``; the last
stdout line is the summary as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

LEVELS = (0.5, 0.9)


def interval_hits(samples: np.ndarray, weights: np.ndarray, truth: float) -> dict:
    """Whether ``truth`` lies in the weighted central 50 % and 90 % intervals of ``samples``, and
    their widths (same units as ``samples``)."""
    from purkinfer.pipeline.predict import weighted_quantiles

    out = {}
    for level in LEVELS:
        lo, hi = weighted_quantiles(samples[:, None], [(1 - level) / 2, (1 + level) / 2], weights)[:, 0]
        out[f"in_{int(level * 100)}"] = bool(lo <= truth <= hi)
        out[f"width_{int(level * 100)}"] = float(hi - lo)
    return out


def root_mass(post, heart, true_nodes, radius_mm: float) -> float:
    """Mean over the true roots of the posterior weight of particles with a root within ``radius_mm``."""
    w = post.weights.numpy().astype(np.float64)
    w = w / w.sum()
    xyz = np.asarray(heart.nodes)
    truth = xyz[np.asarray(true_nodes)]
    mass = np.zeros(len(truth))
    for i in range(post.n_particles):
        found = xyz[np.asarray(post.root_nodes_of(i))]
        d = np.linalg.norm(truth[:, None, :] - found[None, :, :], axis=2).min(axis=1)
        mass += w[i] * (d <= radius_mm)
    return float(mass.mean())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truths", type=int, default=20)
    ap.add_argument("--recipes", nargs="+", default=["quick", "smc-abc"])
    ap.add_argument("--conduction", default="pk200")
    ap.add_argument("--spacing", type=float, default=4.0, help="synthetic mesh spacing, mm")
    ap.add_argument("--radius", type=float, nargs="+", default=[5.0, 10.0], help="root radii, mm")
    ap.add_argument("--seed", type=int, default=0, help="seed of the truths (inference seeds are 1 + truth index)")
    ap.add_argument("--out", default="runs/coverage")
    args = ap.parse_args(argv)
    import torch

    from purkinfer.geometry.synthetic import synthetic_biventricle
    from purkinfer.infer import Posterior
    from purkinfer.pipeline import infer, load_conduction, load_recipe
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.pipeline.virtual_cohort import prior_truth

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    heart = synthetic_biventricle(args.spacing)
    conduction = load_conduction(args.conduction)
    rows, roots = [], []
    for name in args.recipes:
        recipe = load_recipe(name)
        gen = torch.Generator().manual_seed(args.seed)  # the same truths for every recipe
        for t in range(args.truths):
            truth = prior_truth(heart, recipe, conduction, gen)
            folder = out / f"{Path(name).stem}" / f"truth-{t:03d}"
            if (folder / "summary.json").is_file():
                post = Posterior.load(folder)
            else:
                target = simulated_qrs(heart, truth)
                post = infer(
                    heart, recipe, conduction, target=target, seed=1 + t, out=folder, resume=True, progress="off"
                ).posterior
            w = post.weights.numpy().astype(np.float64)
            for j, speed in enumerate(post.layout.continuous):
                if speed not in truth.speeds:
                    continue
                x = post.continuous[:, j].numpy().astype(np.float64)
                rows.append(
                    {
                        "recipe": name,
                        "truth": t,
                        "speed": speed,
                        "true": truth.speeds[speed],
                        "mean": float(np.sum(w * x) / w.sum()),
                        **interval_hits(x, w, truth.speeds[speed]),
                    }
                )
            run = json.loads((folder / "summary.json").read_text())
            mass = {f"mass_{r:g}mm": root_mass(post, heart, truth.root_nodes, r) for r in args.radius}
            roots.append(
                {
                    "recipe": name,
                    "truth": t,
                    "final_tolerance": float(run["final_tolerance"]),
                    "simulations": int(run["simulations"]),
                    **mass,
                }
            )
            print(f"{name} truth {t}: done", file=sys.stderr, flush=True)
    summary = write_tables(rows, roots, args.radius, out)
    print(json.dumps(summary))
    return 0


def write_tables(rows, roots, radii, out: Path) -> dict:
    import pandas as pd
    from matplotlib.figure import Figure

    table = pd.DataFrame(rows)
    table.to_csv(out / "coverage.csv", index=False)
    rt = pd.DataFrame(roots)
    rt.to_csv(out / "root_mass.csv", index=False)
    summary = {}
    lines = ["| recipe | speed | N | 50 % coverage | 90 % coverage | mean 90 % width |", "|---|---|---|---|---|---|"]
    for (recipe, speed), g in table.groupby(["recipe", "speed"]):
        n = len(g)
        cov = {lv: float(g[f"in_{int(lv * 100)}"].mean()) for lv in LEVELS}
        se = {lv: float(np.sqrt(lv * (1 - lv) / n)) for lv in LEVELS}
        width = float(g["width_90"].mean())
        summary.setdefault(recipe, {})[speed] = {
            "n": n,
            **{f"coverage_{int(lv * 100)}": cov[lv] for lv in LEVELS},
            **{f"nominal_se_{int(lv * 100)}": se[lv] for lv in LEVELS},
            "width_90": width,
        }
        lines.append(
            f"| {recipe} | {speed} | {n} | {cov[0.5]:.2f} (nominal 0.50 ± {se[0.5]:.2f}) | "
            f"{cov[0.9]:.2f} (nominal 0.90 ± {se[0.9]:.2f}) | {width:.3f} mm/ms |"
        )
    lines += [
        "",
        "| recipe | final ABC tolerance (median) | simulations (median) | "
        + " | ".join(f"root mass within {r:g} mm" for r in radii)
        + " |",
        "|---|---|---|" + "---|" * len(radii),
    ]
    for recipe, g in rt.groupby("recipe"):
        vals = [float(g[f"mass_{r:g}mm"].mean()) for r in radii]
        tol, sims = float(g["final_tolerance"].median()), int(g["simulations"].median())
        summary.setdefault(recipe, {})["roots"] = {f"mass_{r:g}mm": v for r, v in zip(radii, vals)}
        summary[recipe]["final_tolerance_median"] = tol
        lines.append(f"| {recipe} | {tol:.3f} | {sims} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    (out / "coverage.md").write_text("\n".join(lines) + "\n")
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for (recipe, speed), g in table.groupby(["recipe", "speed"]):
        ax.plot([0.5, 0.9], [g["in_50"].mean(), g["in_90"].mean()], "o-", label=f"{recipe}: {speed}")
    ax.plot([0, 1], [0, 1], color="0.5", ls="--", lw=0.8)
    ax.set_xlabel("nominal coverage")
    ax.set_ylabel("empirical coverage")
    ax.set_xlim(0.3, 1.0)
    ax.set_ylim(0.0, 1.05)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "coverage.png", dpi=110)
    return summary


if __name__ == "__main__":
    sys.exit(main())
