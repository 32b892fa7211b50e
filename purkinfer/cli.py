"""The ``purkinfer`` command line. Each subcommand is a pair ``_add_<name>`` / ``_run_<name>``."""

from __future__ import annotations

import argparse
import json
import sys

from .errors import PurkinferError


def _add_info(sub):
    p = sub.add_parser("info", help="describe a subject (heart + ECG)")
    p.add_argument("subject", help="'synthetic', a subject name/TOML under models/subjects/, or a data folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _run_info(args):
    from .subjects import load_subject

    subject = load_subject(args.subject)
    heart, ecg = subject.heart, subject.ecg
    info = {
        "name": subject.name,
        "source": subject.source,
        "nodes": heart.n_nodes,
        "tetrahedra": heart.n_tetrahedra,
        "lv_endocardium_nodes": int(heart.lv_endocardium.sum()),
        "rv_endocardium_nodes": int(heart.rv_endocardium.sum()),
        "volume_ml": round(heart.volume_ml, 3) if heart.tetrahedra is not None else None,
        "electrodes": list(heart.electrodes),
        "ecg": None if ecg is None else {
            "leads": list(ecg.leads), "samples": ecg.samples, "sampling_hz": float(ecg.sampling_hz),
        },
        "mesh": subject.info.get("mesh"),  # quality report when the loader built the tetrahedra
    }
    if args.json:
        print(json.dumps(info))
    else:
        for key, value in info.items():
            print(f"{key:>22}: {value}")


def _add_export(sub):
    p = sub.add_parser("export", help="write a subject's heart as VTU (ParaView) with all node fields")
    p.add_argument("subject", help="'synthetic', a subject name/TOML under models/subjects/, or a data folder")
    p.add_argument("out", help="output .vtu file")


def _run_export(args):
    from .geometry.io import HEART_POINT_FIELDS, write_heart_vtu
    from .subjects import load_subject

    heart = load_subject(args.subject).heart
    path = write_heart_vtu(heart, args.out)
    print(f"wrote {path}: {heart.n_nodes} nodes, {heart.n_tetrahedra} tetrahedra, "
          f"point fields {' '.join(HEART_POINT_FIELDS)}")


def _add_purkinje(sub):
    p = sub.add_parser("purkinje", help="candidate roots, root times and a minimal Purkinje network")
    p.add_argument("subject", help="'synthetic', a subject name/TOML under models/subjects/, or a data folder")
    p.add_argument("--config", default=None, help="conduction TOML (default: built-in 2 m/s, paper rules)")
    p.add_argument("--roots", default=None, help='ROOTS.json {"roots": [node, ...]} (default: all candidates)')
    p.add_argument("--out", required=True, help="output folder")


def _run_purkinje(args):
    from .conduction.config import ConductionConfig
    from .conduction.report import run_purkinje
    from .subjects import load_subject

    config = ConductionConfig.from_toml(args.config) if args.config else ConductionConfig()
    summary = run_purkinje(load_subject(args.subject).heart, config, args.out, args.roots)
    print(json.dumps({k: v for k, v in summary.items() if k not in ("roots", "root_times_ms")}))


def _add_simulate(sub):
    p = sub.add_parser("simulate", help="one Eikonal + pseudo-ECG simulation from PARAMS.json")
    p.add_argument("subject", help="'synthetic', a subject name/TOML under models/subjects/, or a data folder")
    p.add_argument("--params", required=True,
                   help='PARAMS.json {"speeds": {"fibre": .., "sheet": .., "normal": .., "endo_dense": .., '
                        '"endo_sparse": ..} (mm/ms), "roots": [{"node": i, "time": t_ms}, ...]}')
    p.add_argument("--out", required=True, help="output folder (activation.vtu, ecg.csv, ecg.png, summary.json)")
    p.add_argument("--backend", default="auto", help="Eikonal backend: auto, numba or torch")
    p.add_argument("--duration-ms", type=float, default=200.0, help="ECG window (ms, default 200)")
    p.add_argument("--lowpass-hz", type=float, default=None, help="zero-phase low-pass cut-off (paper: 150)")
    p.add_argument("--raw", action="store_true", help="write the pseudo-ECG without normalisation")


def _run_simulate(args):
    from .forward.simulator import simulate_to_folder
    from .subjects import load_subject

    summary = simulate_to_folder(load_subject(args.subject), args.params, args.out,
                                 backend=args.backend, duration_ms=args.duration_ms,
                                 lowpass_hz=args.lowpass_hz, normalise=not args.raw)
    print(json.dumps(summary))


def _add_calibrate(sub):
    p = sub.add_parser("calibrate", help="calibrate monodomain conductivities to conduction speeds")
    p.add_argument("--cell-model", default="tt06:epi", help="ionic model, e.g. tt06:epi, bueno_orovio:endo, ms")
    p.add_argument("--speeds", required=True,
                   help="targets in m/s, e.g. fibre=0.65,sheet=0.53,normal=0.48,endocardial=1.45,purkinje=2.0")
    p.add_argument("--dx", type=float, default=0.5, help="tissue cube edge, mm (default 0.5)")
    p.add_argument("--dt", type=float, default=0.01, help="time step, ms (default 0.01)")
    p.add_argument("--purkinje-dx", type=float, default=0.1, help="Purkinje cable cube edge, mm")
    p.add_argument("--purkinje-model", default=None, help="ionic model of the Purkinje cable (default: --cell-model)")
    p.add_argument("--compile", action="store_true", help="torch.compile the ionic step")
    p.add_argument("--out", default=None, help="TOML to write (e.g. models/calibrations/tt06_dx0.5.toml); default stdout")


def _run_calibrate(args):
    from .errors import ConfigError
    from .monodomain.calibration import calibrate

    speeds = {}
    for item in filter(None, (x.strip() for x in args.speeds.split(","))):
        key, _, value = item.partition("=")
        try:
            speeds[key.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--speeds: field {key!r}: expected a number in m/s, got {value!r}") from None
    result = calibrate(args.cell_model, speeds, args.dx, args.dt, purkinje_dx=args.purkinje_dx,
                       purkinje_model=args.purkinje_model, compile=args.compile,
                       log=lambda row: print(json.dumps(row), file=sys.stderr))
    if args.out:
        print(f"wrote {result.write(args.out)}", file=sys.stderr)
    print(result.to_toml(), end="")


def _add_infer(sub):
    p = sub.add_parser("infer", help="infer root nodes and conduction speeds from an ECG (SMC-ABC)")
    p.add_argument("subject", help="'synthetic', a subject name/TOML under models/subjects/, or a data folder")
    p.add_argument("--recipe", default=None, help="inference recipe TOML (default inference/quick.toml)")
    p.add_argument("--conduction", default=None,
                   help="conduction TOML or a name under models/conduction/ (default: the recipe's)")
    p.add_argument("--target-ecg", default=None, help="ECG CSV to fit (overrides the subject's ECG)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the recipe's)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--progress", choices=("auto", "bar", "log", "off"), default="auto")
    p.add_argument("--out", required=True, help="output folder")


def _run_infer(args):
    from .infer.job import cli_infer

    summary = cli_infer(args)
    print(json.dumps({k: summary[k] for k in (
        "sampler", "simulations", "iterations", "wall_time_s", "final_tolerance", "best_pcc",
        "population_pcc_mean", "population_pcc_std")}))


def _add_demo(sub):
    p = sub.add_parser("demo", help="quick inference on the synthetic heart against a hidden truth")
    p.add_argument("--recipe", default=None, help="inference recipe TOML (default inference/quick.toml)")
    p.add_argument("--conduction", default=None, help="conduction TOML or name (default: the recipe's)")
    p.add_argument("--spacing", type=float, default=None, help="synthetic mesh spacing, mm (default 3)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--progress", choices=("auto", "bar", "log", "off"), default="auto")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")


def _run_demo(args):
    from .infer.job import cli_demo

    cli_demo(args)


COMMANDS = {"info": (_add_info, _run_info), "export": (_add_export, _run_export),
            "purkinje": (_add_purkinje, _run_purkinje), "simulate": (_add_simulate, _run_simulate),
            "calibrate": (_add_calibrate, _run_calibrate),
            "infer": (_add_infer, _run_infer), "demo": (_add_demo, _run_demo)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="purkinfer", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for add, _ in COMMANDS.values():
        add(sub)
    args = parser.parse_args(argv)
    try:
        COMMANDS[args.command][1](args)
    except PurkinferError as exc:
        print(f"purkinfer {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
