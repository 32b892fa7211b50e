"""Synthetic LBBB and normal truths on the built-in heart, each inferred under normal (pk200),
lbbb and rbbb conduction: which hypothesis each comparison prefers, the recovered LV-RV delay
against the truth's, and the PCC under each configuration.

    python experiments/lbbb_synthetic.py [--spacing 4] [--budget 4000] [--json]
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
    from purkinfer.pipeline.disease import activation_statistics, compare_conduction
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.subjects import load_subject

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spacing", type=float, default=4.0, help="synthetic heart spacing, mm")
    ap.add_argument("--budget", type=int, default=4000, help="simulations per inference")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    heart = load_subject(f"synthetic:{args.spacing:g}").heart
    pk200 = load_conduction("pk200")
    system = PurkinjeSystem.from_config(heart, pk200)
    times = system.root_times(pk200)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    speeds = {"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}
    truths = {
        "lbbb": [rv[len(rv) // 3], rv[2 * len(rv) // 3]],
        "normal": [lv[len(lv) // 3], lv[2 * len(lv) // 3], rv[len(rv) // 2]],
    }
    recipe = load_recipe("lbbb")
    out = {"config": {"spacing_mm": args.spacing, "budget": args.budget, "seed": args.seed, "recipe": "lbbb",
                      "nodes": heart.n_nodes}, "truths": {}}
    for name, pick in truths.items():
        truth = Activation(speeds, system.candidates[pick], times[pick])
        lat = Simulator(heart, normalise=False).simulate(*batch([truth])).lat
        true_delay = float(activation_statistics(heart, lat)["lv_rv_delay_ms"][0])
        target = simulated_qrs(heart, truth)
        t0 = time.perf_counter()
        res = compare_conduction(heart, ["pk200", "lbbb", "rbbb"], recipe, target=target, seed=args.seed,
                                 stop={"max_simulations": args.budget}, progress="off")
        out["truths"][name] = {
            "qrs_ms": float(target.duration_ms), "true_lv_rv_delay_ms": true_delay, "preferred": res["preferred"],
            "wall_time_s": time.perf_counter() - t0,
            "configurations": {k: {m: v[m] for m in ("median_discrepancy", "best_pcc", "best_lv_rv_delay_ms",
                                                      "lv_rv_delay_ms", "lv_rv_delay_std_ms")}
                               for k, v in res["configurations"].items()},
        }
    if args.json:
        print(json.dumps(out))
        return out
    for name, r in out["truths"].items():
        print(f"{name} truth: QRS {r['qrs_ms']:.0f} ms, LV-RV delay {r['true_lv_rv_delay_ms']:.1f} ms; "
              f"preferred {r['preferred']} ({r['wall_time_s']:.0f} s)")
        for k, v in r["configurations"].items():
            print(f"  {k:>6}: median D {v['median_discrepancy']:.4f}, best PCC {v['best_pcc']:.3f}, LV-RV delay "
                  f"best {v['best_lv_rv_delay_ms']:.1f}, posterior {v['lv_rv_delay_ms']:.1f} ± "
                  f"{v['lv_rv_delay_std_ms']:.1f} ms")
    return out


if __name__ == "__main__":
    main()
