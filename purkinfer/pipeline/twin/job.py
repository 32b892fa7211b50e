"""The ``purkinfer twin`` job as a typed function (:func:`run_twin`): its inputs checked and
turned into :func:`~.factory.build` calls, one twin per particle."""

from __future__ import annotations

from pathlib import Path

from ...errors import ConfigError, where
from .factory import build
from .options import CONFIGURATIONS, TwinOptions

#: The metrics of each configuration in :func:`run_twin`'s digest.
DIGEST_METRICS = (
    "pcc_clinical",
    "qrs_duration_ms",
    "qrs_duration_clinical_ms",
    "pcc_eikonal",
    "lat_mae_ms",
    "endo_scaling_factor",
    "monodomain_runs",
)


def run_twin(
    subject,
    *,
    out,
    posterior=None,
    params=None,
    particle="best",
    particles: int | None = None,
    conduction_system: str = "all",
    conduction=None,
    target_ecg=None,
    options: TwinOptions | None = None,
    calibration_cache=None,
    export=(),
    resume: bool = False,
    progress: bool | str = False,
) -> dict:
    """Build and run the twin(s) of ``subject`` into the folder ``out``.

    The activation comes from an inference folder ``posterior`` (its ``particle``: ``"best"`` or an
    index; or ``particles`` = K particles drawn by weight, each into ``out/particle_<i>/``) or from
    ``params`` (an activation JSON). ``conduction_system``: one of
    :data:`~.options.CONFIGURATIONS` or ``"all"``; ``conduction``, ``target_ecg``,
    ``calibration_cache``, ``resume``: as :func:`~.factory.build` takes them (``conduction``,
    ``target``, ``cache``, ...); ``progress``: the stages (and per-step display) as
    :class:`~.core.Twin` takes it, with exports, report and ``done`` as the last stages;
    ``options``: :class:`~.options.TwinOptions` (default ones when None). ``export``: formats
    (``"monoalg3d"``, ``"opencarp"``) to write each finished configuration in as
    ``<folder>/<format>_<configuration>/`` (openCARP: the roots only). Returns a JSON-ready
    digest: folder -> configuration -> :data:`DIGEST_METRICS`."""
    from ..outputs import output_folder, run_lock
    from ..report import report_after_job

    configs = CONFIGURATIONS if conduction_system == "all" else (conduction_system,)
    out = output_folder(out, finished="summary.json", resume=resume)
    with run_lock(out):  # a second twin on this folder is refused, not raced
        if particles is not None:
            if posterior is None:
                raise ConfigError(f"{where('twin', '--particles')}: needs --posterior (a population to draw from)")
            from ...infer import Posterior
            from ..predict import posterior_particles

            index = posterior_particles(Posterior.load(posterior), particles)
            targets = [(str(int(i)), out / f"particle_{int(i)}") for i in dict.fromkeys(index.tolist())]
        else:
            targets = [(particle, out)]
        digest = {}
        for i, (which, folder) in enumerate(targets, 1):
            twin = build(
                subject,
                posterior,
                particle=which,
                params=params,
                conduction=conduction,
                target=target_ecg,
                options=options,
                out=folder,
                cache=calibration_cache,
                progress=progress,
                resume=resume,
            )
            if particles is not None:
                twin.stages.desc = f"twin {twin.name} particle {which} ({i}/{len(targets)})"
            summary = twin.run_all(configs)
            for kind in export:
                twin.stages.stage(f"export {kind}")
                for name in twin.results:
                    if kind == "opencarp" and name != "roots":
                        continue
                    twin.export(name, kind, Path(folder) / f"{kind}_{name}")
            twin.stages.stage("report")
            report_after_job(folder)  # results are written; a report error is a warning
            twin.stages.finish()
            digest[str(folder)] = {name: {k: m[k] for k in DIGEST_METRICS} for name, m in summary["configurations"].items()}
        if particles is not None:
            report_after_job(out)  # the index of the particles' reports
        return digest


__all__ = ["DIGEST_METRICS", "run_twin"]
