"""The ``purkinfer twin`` job as a typed function (:func:`run_twin`): its inputs checked and
turned into :func:`~.factory.build` calls, one twin per particle, and for K particles the
posterior predictive and the selection of :mod:`.population`."""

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
    select: str | None = None,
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
    ``<folder>/<format>_<configuration>/`` (openCARP: the roots only).

    With ``particles``, the K twins' posterior predictive (each draw counts once: the particles
    are drawn by weight) goes to ``out/ecg_band.csv``, ``out/lat_uncertainty.vtu`` and
    ``out/population.json`` (:func:`~.population.write_population`). ``select`` (with
    ``particles``): a configuration or ``"mean"``; the particle whose twin's PCC against the
    clinical QRS is highest there is chosen and ``out/selected.json`` written
    (:func:`~.population.select_particle`); the Eikonal's best particle (lowest discrepancy) is
    twinned too, into its ``particle_<i>/``, when it is not among the draws (it does not enter
    the band).

    Returns a JSON-ready digest: folder -> configuration -> :data:`DIGEST_METRICS`; with
    ``particles`` also ``"population"`` (draws, files) and, with ``select``, ``"selected"``
    (particle, folder, metric, score, and the Eikonal's best particle and score)."""
    from ..outputs import output_folder, run_lock
    from ..report import report_after_job
    from .population import check_select, particle_record

    configs = CONFIGURATIONS if conduction_system == "all" else (conduction_system,)
    if particles is not None:
        if posterior is None:
            raise ConfigError(f"{where('twin', '--particles')}: needs --posterior (a population to draw from)")
        if isinstance(particles, bool) or not isinstance(particles, int) or particles < 1:
            raise ConfigError(f"{where('twin', '--particles')}: expected an integer >= 1, got {particles!r}")
    if select is not None:
        if particles is None:
            raise ConfigError(f"{where('twin', '--select')}: needs --particles K (a population of twins to choose from)")
        check_select(select, configs)
    out = output_folder(out, finished="summary.json", resume=resume)
    with run_lock(out):  # a second twin on this folder is refused, not raced
        draws, extra, post = None, [], None
        if particles is not None:
            from ...infer import Posterior
            from ..predict import posterior_particles

            post = Posterior.load(posterior)
            draws = [int(i) for i in posterior_particles(post, particles)]
            unique = list(dict.fromkeys(draws))
            if select is not None and post.best_index() not in unique:
                extra = [post.best_index()]
            targets = [(str(i), out / f"particle_{i}") for i in unique + extra]
        else:
            targets = [(particle, out)]
        digest, records, heart = {}, {}, None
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
            if draws is not None:
                records[int(which)], heart = particle_record(twin), twin.heart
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
        if draws is not None:
            digest.update(_population(out, heart, records, draws, select, post))
            report_after_job(out)  # the index of the particles' reports
        return digest


def _population(out, heart, records: dict, draws: list[int], select: str | None, post) -> dict:
    """The posterior predictive of the drawn twins (``records``: particle index ->
    :func:`~.population.particle_record`) and, with ``select``, the selection; their digest entries."""
    from .population import select_particle, write_population

    pop = write_population(out, heart, {i: records[i] for i in dict.fromkeys(draws)}, draws)
    entry = {"population": {"draws": pop["draws"], "particles": pop["particles"], **pop["files"]}}
    if select is not None:
        sel = select_particle(
            out, records, select, draws=draws, eikonal_best=post.best_index(), discrepancy=post.discrepancy.double().numpy()
        )
        chosen, eik = sel["selected"], sel["eikonal_best"]
        entry["selected"] = {
            "particle": chosen["particle"],
            "folder": chosen["folder"],
            "metric": sel["metric"],
            "score": chosen["score"],
            "eikonal_best_particle": eik["particle"],
            "eikonal_best_score": eik["score"],
            "file": str(out / "selected.json"),
        }
    return entry


__all__ = ["DIGEST_METRICS", "run_twin"]
