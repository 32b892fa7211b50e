"""Compare the samplers on the same target with the same simulation budget.

Heart mode (default): the synthetic biventricle (coarse mesh), a hidden ground truth (the demo's),
one discrepancy for every sampler (default soft-DTW divergence, which the gradient sampler needs),
population P and budget S simulations each. Table: root error (mm), speed errors, best and
population PCC, simulations to reach a common tolerance, wall time; figure: tolerance and best
discrepancy against simulations.

Toy mode (``--toy``): the 2-D Gaussian-mean problem with a known posterior; W1 distance between
each sampler's population and the analytic posterior against simulations.

    python experiments/compare_samplers.py --budget 2000 --particles 48 --out out/compare_samplers
    python experiments/compare_samplers.py --toy --budget 60000 --out out/compare_samplers_toy
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

SAMPLERS = ("smc-abc", "abc-pmc", "rejection", "smc-mala")


def sampler_options(name, particles):
    if name in ("smc-abc", "smc-mala"):
        return {"particles": particles, "keep_fraction": 0.75, "max_mcmc_steps": 10}
    if name == "abc-pmc":
        return {"particles": particles, "quantile": 0.5}
    return {"particles": particles, "batch_size": 4 * particles}


def sims_to_reach(history, tol):
    for h in history:
        if h.get("tolerance", math.inf) <= tol:
            return int(h["simulations"])
    return None


# ----------------------------------------------------------------------------------- heart
def heart_mode(args):
    from purkinfer.infer.posterior import Posterior
    from purkinfer.pipeline import load_conduction
    from purkinfer.pipeline.demo import run_demo
    from purkinfer.pipeline.recipes import Recipe

    out = Path(args.out)
    rows, histories = [], {}
    for name in args.samplers:
        recipe = Recipe.from_dict(
            {
                "seed": args.seed,
                "sampler": {"name": name, **sampler_options(name, args.particles)},
                "stop": {"max_simulations": args.budget},
                "discrepancy": {"name": args.discrepancy, **({"gamma": args.gamma} if "soft" in args.discrepancy else {})},
                "simulator": {"batch_size": 64},
                "demo": {"spacing_mm": args.spacing},
            },
            f"compare_samplers[{name}]",
        )
        conduction = load_conduction(args.conduction, recipe)
        t0 = time.perf_counter()
        s = run_demo(recipe, conduction, out / name, progress="log")
        post = Posterior.load(out / name)
        histories[name] = post.history
        rows.append(
            {
                "sampler": name,
                "simulations": s["simulations"],
                "iterations": s["iterations"],
                "wall_time_s": s["wall_time_s"],
                "final_tolerance": s["final_tolerance"],
                "best_discrepancy": s["best_discrepancy"],
                "root_error_mm": s["root_error_mm"],
                "speed_abs_error_best": float(np.mean(np.abs(list(s["speed_error_best"].values())))),
                "speed_abs_error_mean": float(np.mean(np.abs(list(s["speed_error_mean"].values())))),
                "speed_error_best": s["speed_error_best"],
                "truth_in_90pct": s["truth_in_90pct_interval"],
                "best_pcc": s["best_pcc"],
                "population_pcc_mean": s["population_pcc_mean"],
                "population_pcc_std": s["population_pcc_std"],
                "total_s": time.perf_counter() - t0,
            }
        )
    common = max(r["final_tolerance"] for r in rows if r["final_tolerance"] is not None)
    for r in rows:
        r["tolerance_reference"] = common
        r["simulations_to_reference"] = sims_to_reach(histories[r["sampler"]], common)
    header = (
        "| sampler | sims | wall s | final tol | best D | root err mm | speed err (best) | "
        f"speed err (mean) | best PCC | pop PCC | sims to tol {common:.3g} |"
    )
    lines = [header, "|" + "---|" * 11]
    for r in rows:
        lines.append(
            f"| {r['sampler']} | {r['simulations']} | {r['wall_time_s']:.0f} | "
            f"{r['final_tolerance']:.4g} | {r['best_discrepancy']:.4g} | "
            f"{r['root_error_mm']:.1f} | {r['speed_abs_error_best']:.3f} | "
            f"{r['speed_abs_error_mean']:.3f} | {r['best_pcc']:.3f} | "
            f"{r['population_pcc_mean']:.3f} ± {r['population_pcc_std']:.3f} | "
            f"{r['simulations_to_reference']} |"
        )
    table = "\n".join(lines)
    _figure(
        histories,
        out / "compare_samplers.png",
        "tolerance",
        "best_discrepancy",
        f"synthetic heart, {args.discrepancy}, budget {args.budget}",
    )
    return rows, table


# ----------------------------------------------------------------------------------- toy
def toy_mode(args):
    from scipy.stats import wasserstein_distance

    from purkinfer.infer import BoxPrior, JointPrior, ParameterLayout, Problem, make_sampler, run

    y = torch.tensor([0.3, -0.5], dtype=torch.float64)
    s = 1 / math.sqrt(10)
    analytic = y.numpy() + s * np.random.default_rng(0).standard_normal((200000, 2))
    rows, histories = [], {}
    for name in args.samplers:
        layout = ParameterLayout(("a", "b"))
        problem = Problem(
            JointPrior(layout, BoxPrior([-5, -5], [5, 5])),
            lambda th, generator=None: th + s * torch.randn(th.shape, dtype=torch.float64, generator=generator),
            lambda x: (x - y).norm(dim=1),
            differentiable=True,
        )
        trace, spent = [], [0.0]

        def record(state, trace=trace, spent=spent):
            t = time.perf_counter()
            w = state.get("weights")
            w = None if w is None else (w / w.sum()).numpy()
            x = state["theta"].numpy()
            trace.append(
                {
                    "simulations": int(state["simulations"]),
                    "tolerance": float(state["history"][-1]["tolerance"]),
                    "w1": float(np.mean([wasserstein_distance(x[:, j], analytic[:, j], u_weights=w) for j in range(2)])),
                }
            )
            spent[0] += time.perf_counter() - t

        opts = sampler_options(name, args.particles)
        if name == "rejection":
            opts["batch_size"] = 2000
        t0 = time.perf_counter()
        post = run(
            problem,
            make_sampler(name, {**opts, "stop": {"max_simulations": args.budget}}),
            seed=args.seed,
            progress="off",
            callback=record,
        )
        histories[name] = trace
        wall = time.perf_counter() - t0 - spent[0]  # without the W1 bookkeeping
        rows.append(
            {
                "sampler": name,
                "simulations": post.simulations,
                "final_tolerance": post.tolerance,
                "w1_final": trace[-1]["w1"],
                "wall_time_s": wall,
                "us_per_sim": 1e6 * wall / post.simulations,
            }
        )
    lines = [
        "| sampler | sims | final tol | W1 to analytic | wall s | µs / sim (engine + toy sim) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['sampler']} | {r['simulations']} | {r['final_tolerance']:.4f} | "
            f"{r['w1_final']:.4f} | {r['wall_time_s']:.1f} | "
            f"{r['us_per_sim']:.1f} |"
        )
    _figure(
        histories, Path(args.out) / "compare_samplers_toy.png", "tolerance", "w1", "2-D Gaussian mean: ABC vs analytic posterior"
    )
    return rows, "\n".join(lines)


def _figure(histories, path, left, right, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, hist in histories.items():
        sims = [h["simulations"] for h in hist]
        axes[0].plot(sims, [h[left] for h in hist], marker=".", label=name)
        axes[1].plot(sims, [h[right] for h in hist], marker=".", label=name)
    for ax, key in zip(axes, (left, right)):
        ax.set_xlabel("simulations")
        ax.set_ylabel(key.replace("_", " "))
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0].legend()
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--toy", action="store_true")
    p.add_argument("--samplers", nargs="+", default=list(SAMPLERS))
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--particles", type=int, default=48)
    p.add_argument("--discrepancy", default="soft-dtw-divergence")
    p.add_argument("--gamma", type=float, default=0.1)
    p.add_argument("--conduction", default="pk200")
    p.add_argument("--spacing", type=float, default=3.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/compare_samplers")
    args = p.parse_args()
    rows, table = toy_mode(args) if args.toy else heart_mode(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"config": vars(args), "rows": rows, "load": os.getloadavg()}, indent=2))
    (out / "table.md").write_text(table + "\n")
    print(table)
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
