"""Synthetic recovery: infer a hidden ground truth (the demo's roots and speeds) on the synthetic
biventricle under each conduction configuration, and report how close the inference comes.

Criteria (issue 6): mean distance from each true root to the nearest root of the best particle
< 10 mm; the true speeds inside the posterior's 90 % intervals; best-particle PCC > 0.95.

    python experiments/synthetic_recovery.py --recipe inference/quick.toml --out out/recovery
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def main():
    from purkinfer.pipeline import load_conduction
    from purkinfer.pipeline.demo import run_demo
    from purkinfer.pipeline.recipes import Recipe

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipe", default="inference/quick.toml")
    p.add_argument("--conductions", nargs="+", default=["pk200", "pk400", "simultaneous"])
    p.add_argument("--budget", type=int, default=None, help="override max_simulations")
    p.add_argument("--spacing", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", default="out/recovery")
    args = p.parse_args()
    rows = []
    for name in args.conductions:
        recipe = Recipe.from_toml(args.recipe)
        if args.budget:
            recipe.stop["max_simulations"] = args.budget
            recipe.stop.pop("max_time_s", None)
        conduction = load_conduction(name, recipe)
        s = run_demo(recipe, conduction, Path(args.out) / name, seed=args.seed, progress="log", spacing_mm=args.spacing)
        rows.append(
            {
                "conduction": name,
                "simulations": s["simulations"],
                "wall_time_s": s["wall_time_s"],
                "root_error_mm": s["root_error_mm"],
                "roots_true": s["root_count_true"],
                "roots_best": s["root_count_best"],
                "speed_error_best": s["speed_error_best"],
                "truth_in_90pct": s["truth_in_90pct_interval"],
                "best_pcc": s["best_pcc"],
                "population_pcc_mean": s["population_pcc_mean"],
                "population_pcc_std": s["population_pcc_std"],
                "pass": bool(s["root_error_mm"] < 10 and all(s["truth_in_90pct_interval"].values()) and s["best_pcc"] > 0.95),
            }
        )
    lines = [
        (
            "| conduction | sims | wall s | root err mm | roots true/best | speed err (best) "
            "sheet / dense / sparse | truth in 90% | best PCC | pop PCC | pass |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        e = r["speed_error_best"]
        lines.append(
            f"| {r['conduction']} | {r['simulations']} | {r['wall_time_s']:.0f} | "
            f"{r['root_error_mm']:.1f} | {r['roots_true']}/{r['roots_best']} | "
            f"{e['sheet']:+.3f} / {e['endo_dense']:+.3f} / {e['endo_sparse']:+.3f} | "
            f"{sum(r['truth_in_90pct'].values())}/3 | {r['best_pcc']:.3f} | "
            f"{r['population_pcc_mean']:.3f} ± {r['population_pcc_std']:.3f} | {r['pass']} |"
        )
    table = "\n".join(lines)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"config": vars(args), "rows": rows, "load": os.getloadavg()}, indent=2))
    (out / "table.md").write_text(table + "\n")
    print(table)
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
