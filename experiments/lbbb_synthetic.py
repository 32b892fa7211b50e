"""Synthetic LBBB and normal truths on the built-in heart, each inferred under normal (pk200),
lbbb and rbbb conduction: which hypothesis each comparison prefers, the recovered LV-RV delay
against the truth's, the PCC under each configuration and the root-location error (for each true
root the distance to the nearest root of the configuration's best particle, mm; mean and max).

    python experiments/lbbb_synthetic.py [--spacing 4] [--budget 4000] [--truths lbbb normal] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv=None):
    from purkinfer.conduction import PurkinjeSystem
    from purkinfer.forward import Activation, Simulator
    from purkinfer.forward.activation import batch
    from purkinfer.pipeline import load_conduction, load_recipe
    from purkinfer.pipeline.disease import compare_conduction
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.pipeline.summaries import activation_statistics
    from purkinfer.subjects import load_subject

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spacing", type=float, default=4.0, help="synthetic heart spacing, mm")
    ap.add_argument("--budget", type=int, default=4000, help="simulations per inference")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--truths", nargs="+", choices=("lbbb", "normal"), default=["lbbb", "normal"])
    ap.add_argument("--configurations", nargs="+", default=["pk200", "lbbb", "rbbb"])
    ap.add_argument("--recipe", default="lbbb", help="recipe name or TOML (default: the shipped lbbb)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    heart = load_subject(f"synthetic:{args.spacing:g}").heart
    pk200 = load_conduction("pk200")
    system = PurkinjeSystem.from_config(heart, pk200)
    times = system.root_times(pk200)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    normal_speeds = {"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}
    # LBBB with a slowly conducting myocardium (as in the cardiomyopathy LBBB often comes with): a
    # QRS >= 150 ms on this small heart; inside the lbbb recipe's speed prior.
    lbbb_speeds = {"fibre": 0.5, "sheet": 0.3, "normal": 0.22, "endo_dense": 1.2, "endo_sparse": 0.8}
    truths = {
        "lbbb": ([rv[len(rv) // 3], rv[2 * len(rv) // 3]], lbbb_speeds),
        "normal": ([lv[len(lv) // 3], lv[2 * len(lv) // 3], rv[len(rv) // 2]], normal_speeds),
    }
    recipe = load_recipe(args.recipe)
    out = {
        "config": {
            "spacing_mm": args.spacing,
            "budget": args.budget,
            "seed": args.seed,
            "recipe": args.recipe,
            "nodes": heart.n_nodes,
        },
        "truths": {},
    }
    x = np.asarray(heart.nodes)
    for name in args.truths:
        pick, speeds = truths[name]
        truth = Activation(speeds, system.candidates[pick], times[pick])
        lat = Simulator(heart, normalise=False).simulate(*batch([truth])).lat
        true_delay = float(activation_statistics(heart, lat)["lv_rv_delay_ms"][0])
        target = simulated_qrs(heart, truth)
        t0 = time.perf_counter()
        res = compare_conduction(
            heart,
            args.configurations,
            recipe,
            target=target,
            seed=args.seed,
            stop={"max_simulations": args.budget},
            progress="off",
        )
        for row in res["configurations"].values():
            miss = np.linalg.norm(x[truth.root_nodes][:, None] - x[row["best_roots"]][None], axis=-1).min(1)
            row["root_error_mean_mm"], row["root_error_max_mm"] = float(miss.mean()), float(miss.max())
            vent = np.asarray(heart.rv_endocardium)[row["best_roots"]]
            row["best_roots_lv_rv"] = [int((~vent).sum()), int(vent.sum())]
        out["truths"][name] = {
            "qrs_ms": float(target.duration_ms),
            "true_lv_rv_delay_ms": true_delay,
            "speeds": speeds,
            "preferred": res["preferred"],
            "wall_time_s": time.perf_counter() - t0,
            "configurations": {
                k: {
                    m: v[m]
                    for m in (
                        "median_discrepancy",
                        "best_pcc",
                        "best_lv_rv_delay_ms",
                        "lv_rv_delay_ms",
                        "lv_rv_delay_std_ms",
                        "root_error_mean_mm",
                        "root_error_max_mm",
                        "best_roots_lv_rv",
                    )
                }
                for k, v in res["configurations"].items()
            },
        }
    if args.json:
        print(json.dumps(out))
        return out
    for name, r in out["truths"].items():
        print(
            f"{name} truth: QRS {r['qrs_ms']:.0f} ms, LV-RV delay {r['true_lv_rv_delay_ms']:.1f} ms; "
            f"preferred {r['preferred']} ({r['wall_time_s']:.0f} s)"
        )
        for k, v in r["configurations"].items():
            print(
                f"  {k:>6}: median D {v['median_discrepancy']:.4f}, best PCC {v['best_pcc']:.3f}, LV-RV delay "
                f"best {v['best_lv_rv_delay_ms']:.1f}, posterior {v['lv_rv_delay_ms']:.1f} ± "
                f"{v['lv_rv_delay_std_ms']:.1f} ms; root error mean {v['root_error_mean_mm']:.1f}, max "
                f"{v['root_error_max_mm']:.1f} mm; best roots LV/RV {v['best_roots_lv_rv']}"
            )
    return out


if __name__ == "__main__":
    main()
