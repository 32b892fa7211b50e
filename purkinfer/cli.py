"""The ``purkinfer`` command line: a thin shell over :mod:`purkinfer.pipeline`.

Each subcommand is a pair ``_add_<name>`` / ``_run_<name>``; ``_run_*`` only turns arguments into
one pipeline call and prints its result.
"""

from __future__ import annotations

import argparse
import json
import sys

from . import interrupt
from .errors import PurkinferError

DESCRIPTION = """\
purkinfer: cardiac digital twins of the ventricular activation. Infer Purkinje root nodes and
conduction speeds of a heart from its 12-lead QRS (graph Eikonal + pseudo-ECG + SMC-ABC), build
Purkinje networks, calibrate monodomain models.

  purkinfer demo                                   quick inference against a hidden truth
  purkinfer info dti004                            describe a subject
  purkinfer simulate SUBJECT --params P.json --out DIR
  purkinfer infer SUBJECT --recipe quick --target-ecg DIR/qrs.csv --out RUN
"""


def _subject_help() -> str:
    from .resources import shipped

    names = ", ".join(shipped("subjects"))
    return (
        f"'synthetic' (built-in, 1.2 mm) or 'synthetic:S' (S mm spacing), a shipped subject "
        f"({names}), a subject TOML, or a data folder"
    )


def _add_info(sub):
    p = sub.add_parser("info", help="describe a subject (heart + ECG)")
    p.add_argument("subject", help=_subject_help())
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _run_info(args):
    from .pipeline.info import subject_info
    from .subjects import load_subject

    info = subject_info(load_subject(args.subject))
    if args.json:
        print(json.dumps(info))
    else:
        units = {"volume_ml": " ml"}
        for key, value in info.items():
            if key == "mesh_checks" and value is not None:
                value = value["summary"]
            print(f"{key:>22}: {value}{units.get(key, '') if value is not None else ''}")


def _add_export(sub):
    p = sub.add_parser("export", help="write a subject's heart as VTU (ParaView) with all node fields")
    p.add_argument("subject", help=_subject_help())
    p.add_argument("out", help="output .vtu file")


def _run_export(args):
    from .pipeline.info import export_heart
    from .pipeline.outputs import output_file
    from .subjects import load_subject

    out = output_file(args.out, field="OUT", suffixes=(".vtu",))
    print(export_heart(load_subject(args.subject), out))


def _add_purkinje(sub):
    p = sub.add_parser("purkinje", help="candidate roots, root times and a minimal Purkinje network")
    p.add_argument("subject", help=_subject_help())
    p.add_argument(
        "--config",
        default=None,
        help="conduction TOML or a shipped name (pk200, pk400, simultaneous; default: built-in 2 m/s, paper rules)",
    )
    p.add_argument(
        "--roots",
        default=None,
        help='activation JSON {"roots": [{"node": i, "time": t}, ...]} or {"roots": [node, ...]} (default: all candidates)',
    )
    p.add_argument("--full", action="store_true", help="also grow the full network towards a target LAT (--lat or --posterior)")
    p.add_argument(
        "--full-config",
        default=None,
        help="full-network TOML with a [full_network] table (default: the paper's parameters, "
        "models/conduction/full-network.toml)",
    )
    p.add_argument("--lat", default=None, help="VTU with point field 'lat' (ms), e.g. simulate's activation.vtu")
    p.add_argument(
        "--posterior",
        default=None,
        help="inference folder: the target LAT is the Eikonal of --particle (its roots are the minimal network's)",
    )
    p.add_argument("--particle", default="best", help="'best' or a particle index of --posterior (default best)")
    p.add_argument("--out", required=True, help="output folder")


def _run_purkinje(args):
    from .pipeline.outputs import output_folder
    from .pipeline.purkinje import load_config, run_purkinje
    from .subjects import load_subject

    config = load_config(args.config)
    out = output_folder(args.out)
    summary = run_purkinje(
        load_subject(args.subject).heart,
        config,
        out,
        args.roots,
        full=args.full,
        full_config=args.full_config,
        lat_path=args.lat,
        posterior=args.posterior,
        particle=args.particle,
    )
    print(json.dumps({k: v for k, v in summary.items() if k not in ("roots", "root_times_ms")}))


def _add_simulate(sub):
    p = sub.add_parser("simulate", help="one Eikonal + pseudo-ECG simulation from PARAMS.json")
    p.add_argument("subject", help=_subject_help())
    p.add_argument(
        "--params",
        required=True,
        help='activation JSON {"speeds": {"fibre": .., "sheet": .., "normal": .., '
        '"endo_dense": .., "endo_sparse": ..} (mm/ms), "roots": [{"node": i, '
        '"time": t_ms}, ...]}',
    )
    p.add_argument("--out", required=True, help="output folder (activation.vtu, ecg.csv, qrs.csv, ecg.png, summary.json)")
    p.add_argument("--backend", default="auto", help="Eikonal backend: auto, numba or torch")
    p.add_argument("--duration-ms", type=float, default=200.0, help="ECG window (ms, default 200)")
    p.add_argument("--lowpass-hz", type=float, default=None, help="zero-phase low-pass cut-off (paper: 150)")
    p.add_argument("--raw", action="store_true", help="write the pseudo-ECG without normalisation")


def _run_simulate(args):
    from .pipeline.outputs import output_folder
    from .pipeline.simulate import check_parameters, simulate_to_folder
    from .subjects import load_subject

    check_parameters(args.params)  # every input file checked before the subject loads
    out = output_folder(args.out)
    summary = simulate_to_folder(
        load_subject(args.subject),
        args.params,
        out,
        backend=args.backend,
        duration_ms=args.duration_ms,
        lowpass_hz=args.lowpass_hz,
        normalise=not args.raw,
    )
    print(json.dumps(summary))


def _add_cohort(sub):
    p = sub.add_parser("cohort", help="run a population study (subjects x conductions x seeds) on Dask")
    p.add_argument("cohort", help="cohort TOML: subjects, conductions, recipe, seeds (or [[jobs]]); [cluster] for slurm/pbs")
    p.add_argument("--out", required=True, help="output folder: one purkinfer-infer folder per job, cohort.parquet/csv/md/png")
    p.add_argument(
        "--scheduler",
        default=None,
        help="local (default: a LocalCluster of worker processes on this machine), a scheduler "
        "address (tcp://host:8786), slurm or pbs (dask_jobqueue, from the TOML's [cluster])",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes (default: cores // threads-per-worker locally; one per pending "
        "job, at most cluster.max_workers, on slurm/pbs)",
    )
    p.add_argument(
        "--threads-per-worker",
        type=int,
        default=1,
        help="jobs one worker process runs at once, sharing its heart cache (default 1)",
    )
    p.add_argument(
        "--progress",
        choices=("auto", "bar", "log", "off"),
        default="auto",
        help="progress display: a bar on a terminal, log lines otherwise (auto)",
    )


def _run_cohort(args):
    from .pipeline.cohort import Cohort, cohort_summary

    cohort = Cohort.from_toml(args.cohort)
    table = cohort.run(
        args.out,
        scheduler=args.scheduler,
        workers=args.workers,
        threads_per_worker=args.threads_per_worker or 1,
        progress=args.progress,
    )
    print(json.dumps(cohort_summary(table, args.out)))
    for r in table[table["status"] == "failed"].itertuples():
        print(f"purkinfer cohort: job {r.job} failed: {r.error}", file=sys.stderr)


def _add_predict(sub):
    p = sub.add_parser("predict", help="posterior predictive: ECG bands, LAT uncertainty, root probabilities")
    p.add_argument("subject", help=_subject_help())
    p.add_argument("--posterior", required=True, help="inference output folder (posterior.npz)")
    p.add_argument(
        "--particles", type=int, default=None, help="K particles drawn by weight (default: the whole weighted population)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the draw of --particles")
    p.add_argument("--out", required=True, help="output folder")


def _run_predict(args):
    from .pipeline.predict import predict_to_folder

    s = predict_to_folder(args.subject, args.posterior, args.out, particles=args.particles, seed=args.seed)
    print(json.dumps({k: s[k] for k in ("particles", "ess", "lat_std_ms", "wall_time_s")}))


def _add_prepare_ecg(sub):
    p = sub.add_parser("prepare-ecg", help="raw clinical ECG record (WFDB, CSV) -> the target QRS (median beat)")
    p.add_argument("record", help="WFDB record (.hea) or CSV with a time column, any sampling rate")
    p.add_argument("--out", required=True, help="QRS CSV to write (plus <stem>_median_beat.png, <stem>_report.json)")
    p.add_argument("--leads", nargs="+", default=None, help="leads to keep (default: every standard lead found)")
    p.add_argument("--target-hz", type=float, default=1000.0, help="output rate, Hz (default 1000)")
    p.add_argument("--pad-ms", type=float, default=0.0, help="margin around the detected QRS, ms")
    p.add_argument("--no-figure", action="store_true", help="skip the median-beat figure")


def _run_prepare_ecg(args):
    from .pipeline.outputs import output_file
    from .pipeline.prepare_ecg import prepare_ecg_to_file

    out = output_file(args.out, field="--out", suffixes=(".csv",))
    print(
        json.dumps(
            prepare_ecg_to_file(
                args.record, out, args.leads, target_hz=args.target_hz, pad_ms=args.pad_ms, figure=not args.no_figure
            )
        )
    )


def _add_calibrate(sub):
    p = sub.add_parser("calibrate", help="calibrate monodomain conductivities to conduction speeds")
    p.add_argument("--cell-model", default="tt06:epi", help="ionic model, e.g. tt06:epi, bueno_orovio:endo, ms")
    p.add_argument(
        "--speeds", required=True, help="targets in m/s, e.g. fibre=0.65,sheet=0.53,normal=0.48,endocardial=1.45,purkinje=2.0"
    )
    p.add_argument("--dx", type=float, default=0.5, help="tissue cube edge, mm (default 0.5)")
    p.add_argument("--dt", type=float, default=0.01, help="time step, ms (default 0.01)")
    p.add_argument("--purkinje-dx", type=float, default=0.1, help="Purkinje cable cube edge, mm")
    p.add_argument("--purkinje-model", default=None, help="ionic model of the Purkinje cable (default: --cell-model)")
    p.add_argument("--compile", action="store_true", help="torch.compile the ionic step")
    p.add_argument("--out", default=None, help="TOML to write (e.g. models/calibrations/tt06_dx0.5.toml); default stdout")


def _run_calibrate(args):
    from .pipeline.calibrate import parse_speeds, run_calibration
    from .pipeline.outputs import output_file

    parse_speeds(args.speeds)
    if args.out:
        output_file(args.out, field="--out", suffixes=(".toml",))
    result = run_calibration(
        args.cell_model,
        args.speeds,
        args.dx,
        args.dt,
        purkinje_dx=args.purkinje_dx,
        purkinje_model=args.purkinje_model,
        compile=args.compile,
        log=lambda row: print(json.dumps(row), file=sys.stderr),
    )
    if args.out:
        print(f"wrote {result.write(args.out)}", file=sys.stderr)
    print(result.to_toml(), end="")


def _add_run_options(p, what: str):
    p.add_argument(
        "--recipe",
        default=None,
        help="inference recipe: a TOML or a shipped name (quick, smc-abc, rejection, "
        "abc-pmc, smc-mala, lbbb, electrodes; default quick)",
    )
    p.add_argument(
        "--conduction", default=None, help="conduction TOML or a shipped name (pk200, pk400, simultaneous; default: the recipe's)"
    )
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the recipe's)")
    p.add_argument(
        "--resume",
        action="store_true",
        help=f"continue the {what} in OUT from its checkpoint (or extend a finished one with a looser stop rule)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a finished result in OUT instead of refusing")
    p.add_argument(
        "--progress",
        choices=("auto", "bar", "log", "off"),
        default="auto",
        help="progress display: a bar on a terminal, log lines otherwise (auto)",
    )


def _add_infer(sub):
    p = sub.add_parser("infer", help="infer root nodes and conduction speeds from an ECG (SMC-ABC)")
    p.add_argument("subject", help=_subject_help())
    p.add_argument(
        "--target-ecg",
        default=None,
        help="ECG to fit (overrides the subject's ECG): a QRS CSV (e.g. the qrs.csv `purkinfer "
        "simulate` writes) or a raw record (WFDB .hea, a long CSV), prepared as prepare-ecg does",
    )
    _add_run_options(p, "inference")
    p.add_argument(
        "--scheduler",
        default=None,
        help="simulate the batches on Dask: local (a LocalCluster of worker processes on this machine) or a "
        "scheduler address (tcp://host:8786); same posterior as in-process (default: in-process)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes for --scheduler local (default: one per core; ignored for an address)",
    )
    p.add_argument("--out", required=True, help="output folder")


def _run_infer(args):
    from .pipeline.inference import infer_to_folder

    summary = infer_to_folder(
        args.subject,
        args.out,
        recipe=args.recipe,
        conduction=args.conduction,
        target_ecg=args.target_ecg,
        seed=args.seed,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=args.progress,
        scheduler=args.scheduler,
        workers=args.workers,
    )
    print(
        json.dumps(
            {
                k: summary[k]
                for k in (
                    "sampler",
                    "simulations",
                    "iterations",
                    "wall_time_s",
                    "final_tolerance",
                    "best_pcc",
                    "population_pcc_mean",
                    "population_pcc_std",
                )
            }
        )
    )


def _add_demo(sub):
    p = sub.add_parser("demo", help="quick inference on the synthetic heart against a hidden truth")
    p.add_argument("--spacing", type=float, default=None, help="synthetic mesh spacing, mm (default: the recipe's, 3)")
    _add_run_options(p, "demo")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")


def _run_demo(args):
    from .pipeline.demo import demo_report, demo_to_folder

    s = demo_to_folder(
        args.out,
        recipe=args.recipe,
        conduction=args.conduction,
        seed=args.seed,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=args.progress,
        spacing_mm=args.spacing,
    )
    print(demo_report(s, args.out))


def _add_compare(sub):
    p = sub.add_parser("compare-conduction", help="infer one target under several conduction hypotheses (e.g. pk200 lbbb rbbb)")
    p.add_argument("subject", help=_subject_help())
    p.add_argument(
        "--conduction",
        nargs="+",
        required=True,
        help="configurations to compare: shipped names (pk200, lbbb, rbbb, lafb, lpfb, ...) or TOMLs",
    )
    p.add_argument("--target-ecg", default=None, help="ECG CSV to fit (default: the subject's)")
    p.add_argument(
        "--recipe",
        default="lbbb",
        help="recipe for every configuration (default lbbb: window from the target, all myocardial speeds inferred)",
    )
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the recipe's)")
    p.add_argument("--progress", choices=("auto", "bar", "log", "off"), default="auto")
    p.add_argument("--out", required=True, help="output folder: one inference folder per configuration and comparison.json")


def _run_compare(args):
    from .pipeline.disease import compare_conduction_to_folder

    print(
        json.dumps(
            compare_conduction_to_folder(
                args.subject,
                args.conduction,
                args.out,
                recipe=args.recipe,
                target_ecg=args.target_ecg,
                seed=args.seed,
                progress=args.progress,
            )
        )
    )


def _add_twin(sub):
    p = sub.add_parser("twin", help="translate an inference into a calibrated monodomain twin and check its QRS")
    p.add_argument("subject", help=_subject_help())
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--posterior", help="inference output folder (posterior.npz, summary.json, target.csv)")
    src.add_argument("--params", help="activation JSON (the `purkinfer simulate` format)")
    p.add_argument("--particle", default="best", help="'best' or a particle index (with --posterior)")
    p.add_argument(
        "--particles", type=int, default=None, help="twin K particles drawn by weight instead of one (OUT/particle_<i>/ each)"
    )
    p.add_argument(
        "--select",
        nargs="?",
        const="mean",
        default=None,
        choices=["roots", "minimal", "full", "mean"],
        help="with --particles: choose the particle whose twin's PCC against the clinical QRS is highest in this "
        "configuration (alone: averaged over those run); OUT/selected.json, beside the Eikonal's best particle",
    )
    p.add_argument(
        "--conduction-system",
        default="all",
        choices=["roots", "minimal", "full", "all"],
        help="stimulation at the inferred roots, the minimal network from the His, the full network, or all",
    )
    p.add_argument("--conduction", default=None, help="conduction TOML or shipped name (default: the inference's, else pk200)")
    p.add_argument(
        "--target-ecg", default=None, help="clinical QRS CSV (default: the inference's target.csv, else the subject's ECG)"
    )
    p.add_argument(
        "--cell-model",
        default="bueno_orovio",
        help="tissue cell model (bueno_orovio, tt06, tor_ord run as their endocardial cell, or as "
        "endo/mid/epi with --transmural; 'name:epi' for another cell type); default bueno_orovio",
    )
    p.add_argument(
        "--transmural",
        action="store_true",
        help="endo/mid/epi cells from tm (default: endocardial cells throughout; the cell types' "
        "early plateaus add a signal inside the QRS, large for bueno_orovio)",
    )
    p.add_argument("--purkinje-model", default="trovato2020", help="Purkinje cell model (default trovato2020)")
    p.add_argument("--dx", type=float, default=1.0, help="tissue cube edge, mm (default 1.0; the paper 0.4-0.5)")
    p.add_argument("--dt", type=float, default=0.05, help="time step, ms (default 0.05; 0.01-0.02 for ToR-ORd or TT06)")
    p.add_argument(
        "--qrs-tolerance", type=float, default=2.0, help="QRS duration match of the endocardial-factor search, ms (default 2)"
    )
    p.add_argument("--max-runs", type=int, default=8, help="monodomain runs per configuration at most (default 8)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per monodomain run (default 1)")
    p.add_argument("--endo-layer", type=int, default=2, help="fast endocardial layer thickness in cubes (default 2)")
    p.add_argument(
        "--no-transmural-calibration",
        dest="transmural_calibration",
        action="store_false",
        help="keep the slab's transmural conductivity beneath the fast layer (default: scale it so the "
        "wall activates at the Eikonal's head-wave slope)",
    )
    p.add_argument(
        "--no-ventricle-balance",
        dest="balance_ventricles",
        action="store_false",
        help="one endocardial factor for both ventricles (default: the RV layer's own, set so that "
        "the RV's endocardium lags the Eikonal as much as the LV's)",
    )
    p.add_argument(
        "--calibration-cache", default=None, help="folder of cached calibrations (default $PURKINFER_CACHE or ~/.cache/purkinfer)"
    )
    p.add_argument(
        "--export",
        nargs="*",
        default=[],
        choices=["monoalg3d", "opencarp"],
        help="also write the twin as MonoAlg3D and/or openCARP input",
    )
    p.add_argument("--resume", action="store_true", help="continue in OUT: finished configurations are kept")
    p.add_argument(
        "--checkpoint-every",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="wall time between the checkpoints of a monodomain run, which --resume continues after a kill (default 60)",
    )
    p.add_argument(
        "--progress",
        nargs="?",
        const="steps",
        default="auto",
        choices=("auto", "bar", "log", "off", "steps"),
        help="stages (grid and calibration, each monodomain run, outputs) with elapsed time and ETA: a bar "
        "on a terminal, one line per stage otherwise (auto); 'steps' (or --progress alone) adds each "
        "run's time-step bar and a line with its QRS",
    )
    p.add_argument("--out", required=True, help="output folder")


def _run_twin(args):
    from .pipeline.twin import TwinOptions, run_twin

    options = TwinOptions(
        cell_model=args.cell_model,
        transmural=args.transmural,
        purkinje_model=args.purkinje_model,
        dx=args.dx,
        dt=args.dt,
        qrs_tolerance_ms=args.qrs_tolerance,
        max_runs=args.max_runs,
        threads=args.threads,
        endo_layer_cubes=args.endo_layer,
        transmural_calibration=args.transmural_calibration,
        balance_ventricles=args.balance_ventricles,
        checkpoint_every_s=args.checkpoint_every,
    )
    print(
        json.dumps(
            run_twin(
                args.subject,
                posterior=args.posterior,
                params=args.params,
                particle=args.particle,
                particles=args.particles,
                select=args.select,
                conduction_system=args.conduction_system,
                conduction=args.conduction,
                target_ecg=args.target_ecg,
                options=options,
                calibration_cache=args.calibration_cache,
                export=args.export,
                resume=args.resume,
                progress=args.progress,
                out=args.out,
            )
        )
    )


def _add_compare_models(sub):
    p = sub.add_parser(
        "compare-models", help="posterior probabilities of conduction configurations (ABC evidence of separate SMC-ABC runs)"
    )
    p.add_argument("subject", help=_subject_help())
    p.add_argument(
        "--conduction",
        nargs="+",
        required=True,
        help="two or more configurations: shipped names (pk200, pk400, simultaneous, lbbb, rbbb, ...) or TOMLs",
    )
    p.add_argument("--recipe", default="quick", help="recipe for every configuration (its sampler: smc-abc or smc-mala)")
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        help="independent repeats per configuration (default: the recipe's seed); two or more put "
        "their spread into the Monte Carlo error",
    )
    p.add_argument(
        "--target-ecg",
        "--target",
        dest="target_ecg",
        default=None,
        help="ECG to fit: a QRS CSV or a raw record (default: the subject's)",
    )
    p.add_argument(
        "--epsilon",
        default=None,
        help="common ABC tolerance: a number, 'max' (default: the largest final tolerance of the runs) or 'min'",
    )
    p.add_argument(
        "--model-prior",
        nargs="+",
        default=None,
        metavar="NAME=P",
        help="prior probability of each configuration (default uniform)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a finished result in --out")
    p.add_argument("--progress", choices=("auto", "bar", "log", "off"), default="auto")
    p.add_argument(
        "--out",
        required=True,
        help="output folder: seed-S/<configuration>/ (one inference each), summary.json, probabilities.png",
    )


def _run_compare_models(args):
    from .pipeline.model_choice import compare_models_to_folder

    print(
        json.dumps(
            compare_models_to_folder(
                args.subject,
                args.conduction,
                args.out,
                recipe=args.recipe,
                seeds=args.seeds,
                target_ecg=args.target_ecg,
                epsilon=args.epsilon,
                model_prior=args.model_prior,
                overwrite=args.overwrite,
                progress=args.progress,
            )
        )
    )


def _add_report(sub):
    p = sub.add_parser("report", help="(re)build report.html of a run folder (inference, predict, twin, cohort)")
    p.add_argument("folder", help="run folder")
    p.add_argument(
        "--subject",
        default=None,
        help="the subject an inference folder ran on (default: the demo's heart or the subject summary.json names)",
    )


def _run_report(args):
    from .pipeline.report import write_report

    print(write_report(args.folder, subject=args.subject))


def _add_synthesize(sub):
    p = sub.add_parser("synthesize", help="a virtual patient: an activation run through the monodomain, its ECG and the truth")
    p.add_argument("subject", help=_subject_help())
    p.add_argument("--params", required=True, help="activation JSON (the `purkinfer simulate` format)")
    p.add_argument("--conduction", default=None, help="conduction TOML or shipped name (pk200, lbbb, rbbb, ...; default pk200)")
    p.add_argument("--model", default="monodomain", help="monodomain (default) or eikonal (the Eikonal's own LAT and ECG)")
    p.add_argument("--conduction-system", default="full", help="roots, minimal or full (default) network")
    p.add_argument("--cell-model", default="bueno_orovio", help="tissue cell model (as purkinfer twin; default bueno_orovio)")
    p.add_argument("--transmural", action="store_true", help="endo/mid/epi cells from tm")
    p.add_argument("--purkinje-model", default="trovato2020", help="Purkinje cell model (default trovato2020)")
    p.add_argument("--dx", type=float, default=1.0, help="tissue cube edge, mm (default 1.0)")
    p.add_argument("--dt", type=float, default=0.05, help="time step, ms (default 0.05)")
    p.add_argument("--purkinje-dx", type=float, default=0.1, help="Purkinje element length, mm (default 0.1)")
    p.add_argument("--endo-layer", type=int, default=2, help="fast endocardial layer thickness in cubes (default 2)")
    p.add_argument("--max-runs", type=int, default=8, help="monodomain runs of the endocardial-factor search at most (default 8)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per monodomain run (default 1)")
    p.add_argument("--st-ms", type=float, default=40.0, help="ms of ST segment after the QRS in ecg.csv (default 40)")
    p.add_argument("--snr-db", type=float, default=None, help="white noise at this SNR per lead, dB (default none)")
    p.add_argument("--baseline-wander-mv", type=float, default=0.0, help="baseline wander amplitude (ECG units; default 0)")
    p.add_argument("--sampling-hz", type=float, default=1000.0, help="sampling rate of ecg.csv, Hz (default 1000)")
    p.add_argument("--electrode-shift-mm", type=float, default=0.0, help="move every electrode this far (default 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise, wander and electrode shift (default 0)")
    p.add_argument("--calibration-cache", default=None, help="folder of cached calibrations (as purkinfer twin)")
    p.add_argument("--progress", action="store_true", help="one log line per monodomain run")
    p.add_argument("--out", required=True, help="output folder")


def _run_synthesize(args):
    from .pipeline.twin import TwinOptions
    from .pipeline.virtual_patient import VirtualPatientOptions, synthesize

    options = VirtualPatientOptions(
        model=args.model,
        conduction_system=args.conduction_system,
        twin=TwinOptions(
            cell_model=args.cell_model,
            transmural=args.transmural,
            purkinje_model=args.purkinje_model,
            dx=args.dx,
            dt=args.dt,
            purkinje_dx=args.purkinje_dx,
            endo_layer_cubes=args.endo_layer,
            max_runs=args.max_runs,
            threads=args.threads,
        ),
        st_ms=args.st_ms,
        snr_db=args.snr_db,
        baseline_wander_mv=args.baseline_wander_mv,
        sampling_hz=args.sampling_hz,
        electrode_shift_mm=args.electrode_shift_mm,
        seed=args.seed,
        calibration_cache=args.calibration_cache,
    )
    s = synthesize(
        args.subject, params=args.params, out=args.out, options=options, conduction=args.conduction, progress=args.progress
    )
    print(json.dumps({k: s[k] for k in ("model", "qrs_duration_ms", "breakthrough_sites", "measured_velocities", "wall_time_s")}))


def _add_score(sub):
    p = sub.add_parser("score", help="score an inference (and its twin) against the virtual patient it was run on")
    p.add_argument("--truth", required=True, help="virtual patient folder (purkinfer synthesize)")
    p.add_argument("--posterior", required=True, help="inference output folder (posterior.npz)")
    p.add_argument("--twin", default=None, help="twin folder of the inference (purkinfer twin), optional")
    p.add_argument("--subject", default=None, help="the subject (default: the one truth.json names)")
    p.add_argument("--out", required=True, help="output folder: score.json, score.png")


def _run_score(args):
    from .pipeline.score import score

    s = score(args.truth, args.posterior, twin=args.twin, subject=args.subject, out=args.out)
    print(
        json.dumps(
            {
                "lat_mae_best_ms": s["activation"]["best"]["mae_ms"],
                "lat_mae_mean_ms": s["activation"]["posterior_mean"]["mae_ms"],
                "breakthrough_median_mm": s["breakthrough"]["site_to_root"]["median"],
                "qrs_pcc_best": s["qrs_pcc"]["ecg"]["best"],
                "coverage_90": s["calibration"]["coverage_90"],
            }
        )
    )


COMMANDS = {
    "info": (_add_info, _run_info),
    "export": (_add_export, _run_export),
    "purkinje": (_add_purkinje, _run_purkinje),
    "simulate": (_add_simulate, _run_simulate),
    "calibrate": (_add_calibrate, _run_calibrate),
    "infer": (_add_infer, _run_infer),
    "demo": (_add_demo, _run_demo),
    "compare-conduction": (_add_compare, _run_compare),
    "prepare-ecg": (_add_prepare_ecg, _run_prepare_ecg),
    "predict": (_add_predict, _run_predict),
    "cohort": (_add_cohort, _run_cohort),
    "twin": (_add_twin, _run_twin),
    "compare-models": (_add_compare_models, _run_compare_models),
    "report": (_add_report, _run_report),
    "synthesize": (_add_synthesize, _run_synthesize),
    "score": (_add_score, _run_score),
}


def main(argv=None) -> int:
    """Run the ``purkinfer`` command line: parse ``argv`` and dispatch to the sub-command.

    Args:
        argv: arguments without the program name; None reads ``sys.argv[1:]``.

    Returns:
        The exit status: 0 on success, 2 when the command raises a
        :class:`~purkinfer.errors.PurkinferError` (its message goes to stderr as
        ``purkinfer <command>: error: ...``), :data:`TERMINATED` (143) when a SIGTERM stopped it
        (:mod:`purkinfer.interrupt`: the running job writes its checkpoint at the next safe point
        and one line on stderr names where it stopped and the checkpoint to resume from).
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("purkinfer")
    except PackageNotFoundError:  # running from a source tree that is not installed
        v = "unknown"
    parser = argparse.ArgumentParser(
        prog="purkinfer", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"purkinfer {v}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add, _ in COMMANDS.values():
        add(sub)
    args = parser.parse_args(argv)
    from .pipeline.report import record_command

    record_command(["purkinfer", *(sys.argv[1:] if argv is None else argv)])  # stored in run folders as command.json
    out = getattr(args, "out", None)
    try:
        with interrupt.sigterm_handling(), interrupt.context("", out):
            COMMANDS[args.command][1](args)
    except PurkinferError as exc:
        print(f"purkinfer {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except interrupt.Terminated as stop:
        print(f"purkinfer {args.command}: {_stopped(stop, args)}", file=sys.stderr)
        return TERMINATED
    return 0


#: The exit status of a command stopped by SIGTERM: 128 + 15, what a shell and a batch scheduler
#: report for a process ended by SIGTERM.
TERMINATED = 143
#: How each command that keeps its work continues after a stop.
_CONTINUE = {"cohort": "rerun the same command to continue"}


def _stopped(stop, args) -> str:
    """The one line a command stopped by a signal prints (after ``purkinfer <command>: ``)."""
    text = f"stopped by {stop.signal_name} at {stop.where}"
    how = _CONTINUE.get(args.command, "rerun with --resume to continue" if hasattr(args, "resume") else None)
    ckpt = stop.checkpoint
    if how is None or ckpt is None:
        return f"{text}; nothing of this command is kept: rerun it to start again"
    if not ckpt.exists():
        return f"{text}; no checkpoint was written yet ({ckpt} does not exist): rerun to start afresh"
    return f"{text}; the checkpoint in {ckpt} is complete: {how}"


if __name__ == "__main__":
    sys.exit(main())
