"""The translation bench: does the monodomain twin reproduce the Eikonal activation it translates,
on every heart? For each geometry × activation the twin (``TwinOptions()`` defaults unless told
otherwise) is run with the Eikonal's own QRS as its target, for each conduction configuration, and
compared with that Eikonal.

    python experiments/validation/translation.py --out DIR [--geometries synthetic:2 synthetic:3
        dti004 crtdemo cobiveco-geo1] [--activations 6] [--dx 1.0] [--seed 0]
        [--configurations roots minimal full] [--cell-model bueno_orovio] [--max-runs 8] [--resume]

Activations per geometry (``--activations N``, drawn with ``--seed``), in this order: ``few`` — the
smallest root count of the recipe's prior (``--recipe``, default the paper's smc-abc: 3 roots),
a root set uniform given that count; ``many`` — its largest count (9); ``lbbb`` — the shipped
``lbbb`` conduction configuration (LV bundle blocked) with a root set and speeds from the shipped
``lbbb`` recipe's prior; then draws from the recipe's prior (speeds in its box with its orderings,
a root set from its count prior), under ``--conduction`` (default pk200). Root times are the
conduction configuration's (His to root along its bundles).

Per geometry × activation × configuration, one row of ``DIR/translation.csv``: ``pcc_eikonal``
(lead-averaged PCC of the monodomain QRS against the Eikonal QRS), the PCC per lead and the lowest
lead, the LAT mean |Δ| and Pearson against the Eikonal (both from their first activation) over all
nodes and per region, the QRS durations and their difference, the monodomain runs and the wall time;
``DIR/translation.md`` holds the table. A case that cannot be built or run is a row with its
``status`` and ``error`` (e.g. a conduction rule that does not apply to that heart), not a stop.

Regions: those ``purkinfer score`` scores by (:func:`purkinfer.pipeline.score.regions`), under
short names: ``lv_endo`` / ``rv_endo`` the endocardial masks, ``septum`` the septal wall, ``epi`` the
epicardial surface.

``--diagnose GEOMETRY/ACTIVATION`` (e.g. ``synthetic-3/a0-few``, a case folder of ``DIR``) looks at
where one case loses, per configuration (finished ones are read back, others run), into
``DIR/<case>/diagnosis.json``: the PCC against the Eikonal QRS of the monodomain's own QRS (from its
Vm) beside that of the Eikonal's step-upstroke pseudo-ECG computed from the monodomain's LAT
(waveform versus activation: where the second is near 1, the activation is right and the loss is in
the waveform); and, region by region, that step-upstroke PCC with the monodomain LAT of one region
replaced by the Eikonal's (``mid`` is the nodes in no other region; ``all`` replaces every node, a
check that must give 1): the region whose swap gains most costs the PCC most.

``--resume`` continues a bench in ``DIR``: each case's activation is read back from
``DIR/<geometry>/<activation>/activation.json`` and its twin continues in
``DIR/<geometry>/<activation>/twin`` (finished configurations are kept, an interrupted search
repeats no finished run). The table is rewritten from every case's files. The rabbit
(fisiocomp-rabbit-eikonal-personalisation) is a surface without tetrahedra, fibres or ventricular
coordinates, so it cannot be voxelised as a heart and is not a bench geometry.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
import warnings
import zlib
from pathlib import Path

import numpy as np

#: The bench's geometries: every voxelisable heart the data folder and the package know.
GEOMETRIES = ("synthetic:2", "synthetic:3", "dti004", "crtdemo", "cobiveco-geo1")
#: Activation kinds in the order they are drawn; further activations are prior draws.
KINDS = ("few", "many", "lbbb")
REGIONS = ("all", "lv_endo", "rv_endo", "septum", "epi")


def regions(heart) -> dict:
    """Region name -> (N,) bool node mask: ``all`` and the regions of
    :func:`purkinfer.pipeline.score.regions` under the bench's short names."""
    from purkinfer.pipeline.score import regions as scored

    r = scored(heart)
    return {
        "all": np.ones(heart.n_nodes, bool),
        "lv_endo": r["lv_endocardium"],
        "rv_endo": r["rv_endocardium"],
        "septum": r["septum"],
        "epi": r["epicardium"],
    }


def lat_by_region(mono: np.ndarray, eikonal: np.ndarray, masks: dict) -> dict:
    """``lat_mae_<region>_ms`` and ``lat_pearson_<region>`` of the monodomain LAT ``mono`` (N,) ms
    (from its onset) against the Eikonal's ``eikonal`` (N,) ms, shifted to its first activation,
    over each region's activated nodes (nan with fewer than 3)."""
    eik = eikonal - eikonal.min()
    out = {}
    for name, mask in masks.items():
        m = mask & np.isfinite(mono)
        if m.sum() < 3:
            out[f"lat_mae_{name}_ms"], out[f"lat_pearson_{name}"] = math.nan, math.nan
            continue
        out[f"lat_mae_{name}_ms"] = float(np.abs(mono[m] - eik[m]).mean())
        out[f"lat_pearson_{name}"] = float(np.corrcoef(mono[m], eik[m])[0, 1])
    return out


def _speed_prior(recipe):
    """The recipe's speed prior as a BoxPrior over its inferred speeds, and the fixed speeds."""
    from purkinfer.infer import BoxPrior
    from purkinfer.infer.priors import parse_ordering

    names = list(recipe.inferred)
    low = [recipe.speeds[n][0] for n in names]
    high = [recipe.speeds[n][1] for n in names]
    orderings = [parse_ordering(t, names, recipe.source) for t in recipe.orderings]
    return BoxPrior(low, high, orderings, names), names, recipe.fixed


def draw_speeds(recipe, generator) -> dict:
    """One draw of the five Eikonal speeds (mm/ms) from ``recipe``'s prior."""
    prior, names, fixed = _speed_prior(recipe)
    x = prior.sample(generator=generator).double().numpy().reshape(-1)
    return {**fixed, **dict(zip(names, x.tolist()))}


def draw_activations(heart, n: int, seed: int, *, recipe_name: str, conduction_name: str, label: str) -> list[dict]:
    """``n`` activations of ``heart`` (module docstring; ``label`` names the geometry in the
    seed, so two resolutions of one heart draw their own): dicts with ``id``, ``kind``,
    ``conduction`` (shipped name) and ``activation`` (an Activation). Raises PurkinferError when
    a conduction configuration does not build on the heart."""
    import torch

    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.heart_problem import conduction_system
    from purkinfer.pipeline.recipes import load_conduction, load_recipe
    from purkinfer.pipeline.root_prior import root_set_prior

    base = zlib.crc32(label.encode()) ^ int(seed)
    rng = np.random.default_rng([int(seed), base & 0xFFFFFFFF])
    gen = torch.Generator().manual_seed(int(base & 0x7FFFFFFF))
    recipe = load_recipe(recipe_name)
    out = []
    systems = {}

    def system(name):
        if name not in systems:
            cond = load_conduction(name)
            ps = conduction_system(heart, cond)
            cands = np.asarray(ps.candidates)
            vent = np.asarray(ps.candidate_ventricle)
            keep = ~cond.blocked_candidates(vent, np.asarray(heart.ab)[cands], np.asarray(heart.rt)[cands])
            systems[name] = (cond, cands[keep], vent[keep], np.asarray(ps.root_times(cond), float)[keep])
        return systems[name]

    for k in range(n):
        kind = KINDS[k] if k < len(KINDS) else "prior"
        if kind == "lbbb":
            rec, cname = load_recipe("lbbb"), "lbbb"
        else:
            rec, cname = recipe, conduction_name
        _, cands, vent, times = system(cname)
        speeds = draw_speeds(rec, gen)
        if kind in ("few", "many"):
            count = rec.roots["count_min" if kind == "few" else "count_max"]
            pick = np.sort(rng.choice(len(cands), size=min(int(count), len(cands)), replace=False))
        else:
            prior = root_set_prior(rec.roots, vent, rec.source, heart.name)
            pick = np.flatnonzero(prior.sample(generator=gen).numpy())
        act = Activation(speeds, cands[pick], times[pick])
        out.append({"id": f"a{k}-{kind}", "kind": kind, "conduction": cname, "activation": act})
    return out


def case_rows(geometry, case, twin, configurations, masks, options) -> list[dict]:
    """One row per configuration of a built ``twin`` (running the unfinished ones)."""
    from purkinfer.errors import PurkinferError
    from purkinfer.pipeline.twin.metrics import ecg_agreement

    act = case["activation"]
    vent = np.asarray(twin.heart.tv)[np.asarray(act.root_nodes)] > 0.5
    common = {
        "geometry": geometry,
        "activation": case["id"],
        "kind": case["kind"],
        "conduction": case["conduction"],
        "roots": len(act.root_nodes),
        "lv_roots": int((~vent).sum()),
        "rv_roots": int(vent.sum()),
        "dx_mm": options.dx,
        "cell_model": options.cell_model,
        "grid_cells": None,
    }
    rows = []
    for name in configurations:
        row = dict(common, configuration=name)
        try:
            r = twin.run(name)
            row["grid_cells"] = int(twin.grid.n_cells)
        except PurkinferError as exc:
            rows.append({**row, "status": "failed", "error": str(exc).replace("\n", " ")})
            continue
        _, per_lead = ecg_agreement(r.ecg, r.qrs_duration_ms, twin.simulator.target, twin.eikonal)
        leads = list(twin.simulator.target.leads)
        low = int(np.argmin(per_lead))
        m = r.metrics
        row.update(
            status="done",
            error="",
            pcc_eikonal=r.pcc_eikonal,
            pcc_eikonal_lowest=float(per_lead[low]),
            lowest_lead=leads[low],
            **{f"pcc_{lead}": float(v) for lead, v in zip(leads, per_lead)},
            **lat_by_region(r.lat, twin.eikonal["lat"], masks),
            qrs_duration_ms=r.qrs_duration_ms,
            qrs_eikonal_ms=float(m.get("qrs_duration_eikonal_ms", twin.eikonal["qrs_duration_ms"])),
            endo_scaling_factor=r.endo_factor,
            rv_layer_ratio=r.rv_layer_ratio,
            monodomain_runs=r.monodomain_runs,
            wall_time_s=r.wall_time_s,
        )
        row["qrs_difference_ms"] = row["qrs_duration_ms"] - row["qrs_eikonal_ms"]
        rows.append(row)
    return rows


def run_geometry(geometry, args, options, out: Path) -> list[dict]:
    """Every case of one geometry (built, run or read back); its rows."""
    from purkinfer.errors import PurkinferError
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.recipes import load_conduction
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.pipeline.twin import Twin
    from purkinfer.subjects import load_subject

    label = geometry.replace(":", "-")
    base = {"geometry": geometry, "dx_mm": options.dx, "cell_model": options.cell_model}
    try:
        heart = load_subject(geometry).heart
    except PurkinferError as exc:
        return [{**base, "activation": "", "configuration": "", "status": "failed", "error": str(exc)}]
    masks = regions(heart)
    folder = out / label
    saved = folder / "activations.json"
    if args.resume and saved.is_file():
        meta = json.loads(saved.read_text())
        cases = [dict(c, activation=Activation.read(folder / c["id"] / "activation.json")) for c in meta]
    else:
        try:
            cases = draw_activations(
                heart, args.activations, args.seed, recipe_name=args.recipe, conduction_name=args.conduction, label=label
            )
        except PurkinferError as exc:
            return [{**base, "activation": "", "configuration": "", "status": "failed", "error": str(exc)}]
        for c in cases:
            (folder / c["id"]).mkdir(parents=True, exist_ok=True)
            c["activation"].write(folder / c["id"] / "activation.json")
        saved.write_text(json.dumps([{k: c[k] for k in ("id", "kind", "conduction")} for c in cases], indent=1))
    rows = []
    for case in cases:
        t0 = time.perf_counter()
        try:
            cond = load_conduction(case["conduction"])
            target = simulated_qrs(heart, case["activation"])
            twin = Twin(
                heart,
                case["activation"],
                target,
                cond,
                options,
                out=folder / case["id"] / "twin",
                cache=args.calibration_cache,
                name=label,
                progress=args.progress,
                resume=args.resume,
            )
        except PurkinferError as exc:
            common = {**base, "activation": case["id"], "kind": case["kind"], "conduction": case["conduction"]}
            rows += [{**common, "configuration": n, "status": "failed", "error": str(exc)} for n in args.configurations]
            continue
        got = case_rows(geometry, case, twin, args.configurations, masks, options)
        rows += got
        print(
            f"translation: {geometry} {case['id']}: "
            + ", ".join(f"{r['configuration']} {r.get('pcc_eikonal', float('nan')):.3f}" for r in got)
            + f" ({time.perf_counter() - t0:.0f} s)",
            file=sys.stderr,
        )
    return rows


def step_ecg_pcc(twin, lat: np.ndarray) -> np.ndarray:
    """(L,) PCC against the twin's Eikonal QRS of the Eikonal's step-upstroke pseudo-ECG of the
    LAT map ``lat`` (N,) ms (normalised as the Eikonal's; its QRS is last minus first activation)."""
    import torch

    from purkinfer.discrepancy.correlation import pcc_per_lead

    sim, eik = twin.simulator, twin.eikonal
    lat = np.where(np.isfinite(lat), lat, np.nanmax(np.where(np.isfinite(lat), lat, np.nan)))
    lat = lat - lat.min()
    signals = sim.normaliser(sim.ecg_operator.signals_from_lat(torch.as_tensor(lat[None], dtype=torch.float64)))
    length = int(min(round(float(lat.max())) + 1, signals.shape[-1]))
    return pcc_per_lead(signals, eik["ecg"].data[0], lengths=[length], target_length=eik["length"]).double().numpy()[0]


def diagnose_configuration(twin, name: str, masks: dict) -> dict:
    """Waveform versus activation and the region swaps of one configuration (module docstring)."""
    from purkinfer.pipeline.twin.metrics import ecg_agreement

    r = twin.run(name)
    leads = list(twin.simulator.target.leads)
    _, vm = ecg_agreement(r.ecg, r.qrs_duration_ms, twin.simulator.target, twin.eikonal)
    mono = np.asarray(r.lat, dtype=np.float64)
    eik = twin.eikonal["lat"] - twin.eikonal["lat"].min()
    from_lat = step_ecg_pcc(twin, mono)
    named = {k: v for k, v in masks.items() if k != "all"}
    swaps = {**named, "mid": ~np.logical_or.reduce(list(named.values())), "all": masks["all"]}
    swap = {}
    for region, mask in swaps.items():
        pcc = step_ecg_pcc(twin, np.where(mask, eik, mono))
        swap[region] = {"nodes": int(mask.sum()), "pcc": float(pcc.mean()), "gain": float(pcc.mean() - from_lat.mean())}
        swap[region]["per_lead"] = dict(zip(leads, pcc.round(4).tolist()))
    return {
        "pcc_eikonal_from_vm": float(vm.mean()),
        "pcc_eikonal_from_vm_per_lead": dict(zip(leads, vm.round(4).tolist())),
        "pcc_eikonal_from_lat": float(from_lat.mean()),
        "pcc_eikonal_from_lat_per_lead": dict(zip(leads, from_lat.round(4).tolist())),
        "region_swaps": swap,
    }


def run_diagnose(case: str, args, options, out: Path) -> dict:
    """``--diagnose``: the diagnosis of one case folder ``out/case`` into its ``diagnosis.json``."""
    from purkinfer.errors import ConfigError
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.recipes import load_conduction
    from purkinfer.pipeline.simulate import simulated_qrs
    from purkinfer.pipeline.twin import Twin
    from purkinfer.subjects import load_subject

    label, _, act_id = case.partition("/")
    folder = out / label
    meta = folder / "activations.json"
    if not meta.is_file():
        raise ConfigError(f"{meta}: field '--diagnose': no bench of {label!r} in {out} (run the bench first)")
    cases = {c["id"]: c for c in json.loads(meta.read_text())}
    if act_id not in cases:
        raise ConfigError(f"{meta}: field '--diagnose': no activation {act_id!r} (have {sorted(cases)})")
    geometry = next((g for g in (*args.geometries, *GEOMETRIES) if g.replace(":", "-") == label), label)
    heart = load_subject(geometry).heart
    c = cases[act_id]
    act = Activation.read(folder / act_id / "activation.json")
    twin = Twin(
        heart,
        act,
        simulated_qrs(heart, act),
        load_conduction(c["conduction"]),
        options,
        out=folder / act_id / "twin",
        cache=args.calibration_cache,
        name=label,
        progress=args.progress,
        resume=True,
    )
    masks = regions(heart)
    result = {"geometry": geometry, "activation": act_id, "configurations": {}}
    for name in args.configurations:
        result["configurations"][name] = diagnose_configuration(twin, name, masks)
    (folder / act_id / "diagnosis.json").write_text(json.dumps(result, indent=1))
    return result


def diagnosis_markdown(result: dict) -> str:
    """The diagnosis as a markdown table: per configuration, PCC from Vm and from LAT and each swap's PCC."""
    regions_ = list(next(iter(result["configurations"].values()))["region_swaps"])
    lines = [
        f"Diagnosis of {result['geometry']} {result['activation']} (PCC against the Eikonal QRS):",
        "",
        "| configuration | from Vm | from LAT (step upstroke) | " + " | ".join(f"swap {g}" for g in regions_) + " |",
        "|---" * (3 + len(regions_)) + "|",
    ]
    for name, d in result["configurations"].items():
        sw = " | ".join(f"{d['region_swaps'][g]['pcc']:.3f}" for g in regions_)
        lines.append(f"| {name} | {d['pcc_eikonal_from_vm']:.3f} | {d['pcc_eikonal_from_lat']:.3f} | {sw} |")
    return "\n".join(lines) + "\n"


def write_table(out: Path, rows: list[dict], header: dict) -> None:
    """``translation.csv`` (every row; the union of their columns) and ``translation.md``."""
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with open(out / "translation.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    (out / "translation.md").write_text(markdown(rows, header))


def _f(v, fmt=".3f"):
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def markdown(rows: list[dict], header: dict) -> str:
    """The bench's markdown: its settings, one line per row, and failures with their error."""
    lines = [
        f"Settings: {json.dumps(header)}",
        "",
        (
            "| geometry | activation | roots (LV/RV) | configuration | pcc_eikonal | lowest lead "
            "| LAT MAE all / LV / RV / septum / epi (ms) | LAT Pearson all | QRS mono − Eikonal (ms) | runs | wall (s) |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    failed = []
    for r in rows:
        if r.get("status") != "done":
            failed.append(r)
            continue
        mae = " / ".join(_f(r.get(f"lat_mae_{g}_ms"), ".1f") for g in REGIONS)
        lines.append(
            f"| {r['geometry']} | {r['activation']} | {r['roots']} ({r['lv_roots']}/{r['rv_roots']}) | {r['configuration']} "
            f"| {_f(r['pcc_eikonal'])} | {r['lowest_lead']} {_f(r['pcc_eikonal_lowest'], '.2f')} | {mae} "
            f"| {_f(r['lat_pearson_all'])} | {_f(r['qrs_difference_ms'], '+.1f')} | {r['monodomain_runs']} "
            f"| {_f(r['wall_time_s'], '.0f')} |"
        )
    if failed:
        lines += ["", "Cases that did not run:", ""]
        lines += [f"- {r['geometry']} {r.get('activation', '')} {r.get('configuration', '')}: {r['error']}" for r in failed]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="bench folder (translation.csv, translation.md, one folder per case)")
    ap.add_argument("--geometries", nargs="+", default=list(GEOMETRIES), help="subject specs (default: every bench geometry)")
    ap.add_argument("--activations", type=int, default=6, help="activations per geometry (default 6: few, many, lbbb, 3 prior)")
    ap.add_argument("--dx", type=float, default=None, help="tissue cube edge, mm (default: TwinOptions' 1 mm)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--configurations", nargs="+", default=["roots", "minimal", "full"], choices=["roots", "minimal", "full"])
    ap.add_argument("--cell-model", default=None, help="tissue (and Purkinje, for 'ms') cell model (default: TwinOptions')")
    ap.add_argument("--max-runs", type=int, default=None, help="monodomain runs per configuration (default: TwinOptions')")
    ap.add_argument("--recipe", default="smc-abc", help="recipe whose prior the activations are drawn from")
    ap.add_argument("--conduction", default="pk200", help="conduction configuration of the non-LBBB activations")
    ap.add_argument("--calibration-cache", default=None)
    ap.add_argument("--resume", action="store_true", help="continue the bench in --out")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--diagnose", default=None, metavar="GEOMETRY/ACTIVATION", help="diagnose one case folder of --out")
    args = ap.parse_args(argv)
    if args.activations < 1:
        ap.error("--activations: expected >= 1")
    warnings.filterwarnings("ignore")
    from dataclasses import replace

    from purkinfer.pipeline.twin import TwinOptions

    changes = {}
    if args.dx is not None:
        changes["dx"] = args.dx
    if args.cell_model is not None:
        changes["cell_model"] = args.cell_model
        if args.cell_model.lower() in ("ms", "mitchell_schaeffer"):
            changes["purkinje_model"] = args.cell_model
    if args.max_runs is not None:
        changes["max_runs"] = args.max_runs
    options = replace(TwinOptions(), **changes)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.diagnose is not None:
        from purkinfer.errors import PurkinferError

        try:
            print(diagnosis_markdown(run_diagnose(args.diagnose, args, options, out)))
        except PurkinferError as exc:
            print(f"translation: error: {exc}", file=sys.stderr)
            return 2
        return 0
    t0 = time.perf_counter()
    header = {
        "geometries": args.geometries,
        "activations": args.activations,
        "seed": args.seed,
        "configurations": args.configurations,
        "recipe": args.recipe,
        "conduction": args.conduction,
        "options_changed": changes,
        "load_average_at_start": round(os.getloadavg()[0], 1),
    }
    rows = []
    for geometry in args.geometries:
        rows += run_geometry(geometry, args, options, out)
        write_table(out, rows, header)  # a partial table survives an interrupted bench
    header["wall_time_s"] = round(time.perf_counter() - t0, 1)
    write_table(out, rows, header)
    print((out / "translation.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
