"""``purkinfer twin``: the command's inputs checked and turned into :func:`purkinfer.pipeline.twin.build` calls."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError, where
from .twin import CONFIGURATIONS, TwinOptions, build


def cli_twin(args) -> dict:
    """Run the twin(s) of ``args`` (see :mod:`purkinfer.cli`); returns a short JSON-ready digest."""
    from .outputs import output_folder

    options = TwinOptions(cell_model=args.cell_model, transmural=args.transmural, purkinje_model=args.purkinje_model,
                          dx=args.dx, dt=args.dt, qrs_tolerance_ms=args.qrs_tolerance, max_runs=args.max_runs,
                          threads=args.threads, endo_layer_cubes=args.endo_layer,
                          transmural_calibration=args.transmural_calibration, balance_ventricles=args.balance_ventricles)
    configs = CONFIGURATIONS if args.conduction_system == "all" else (args.conduction_system,)
    out = output_folder(args.out, finished="summary.json", resume=args.resume)
    if args.particles is not None:
        if args.posterior is None:
            raise ConfigError(f"{where('twin', '--particles')}: needs --posterior (a population to draw from)")
        from ..infer import Posterior
        from .predict import posterior_particles

        index = posterior_particles(Posterior.load(args.posterior), args.particles)
        targets = [(str(int(i)), out / f"particle_{int(i)}") for i in dict.fromkeys(index.tolist())]
    else:
        targets = [(args.particle, out)]
    digest = {}
    for particle, folder in targets:
        twin = build(args.subject, args.posterior, particle=particle, params=args.params,
                     conduction=args.conduction, target=args.target_ecg, options=options, out=folder,
                     cache=args.calibration_cache, progress=args.progress, resume=args.resume)
        summary = twin.run_all(configs)
        for kind in args.export:
            for name in twin.results:
                if kind == "opencarp" and name != "roots":
                    continue
                twin.export(name, kind, Path(folder) / f"{kind}_{name}")
        digest[str(folder)] = {name: {k: m[k] for k in ("pcc_clinical", "qrs_duration_ms", "qrs_duration_clinical_ms",
                                                         "pcc_eikonal", "lat_mae_ms", "endo_scaling_factor",
                                                         "monodomain_runs")}
                               for name, m in summary["configurations"].items()}
    return digest
