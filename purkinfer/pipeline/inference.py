"""The heart inference job behind ``purkinfer infer`` and the Python call :func:`infer`: build the
heart problem, run the recipe's sampler with checkpoints, write the posterior, a summary and two
figures.

Files in the output folder: ``posterior.csv`` / ``posterior.npz`` (:class:`Posterior`),
``checkpoint.pt`` (resume with ``resume=True`` / ``--resume``), ``summary.json``,
``best_ecg.png`` (best particle vs target, every lead) and ``roots.png`` (root-node density on the
bull's-eye segments).
"""

from __future__ import annotations

import math
import time
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from .. import interrupt
from ..errors import ConfigError, where
from ..forward.activation import Activation
from ..infer import Posterior, run
from ..signals import ECG
from .heart_problem import HeartProblem
from .outputs import run_lock
from .recipes import Recipe, load_conduction, load_recipe
from .summaries import activation_summary
from .targets import prepare_target

#: Sampling rate (Hz) of the simulated ECGs; targets at other rates are resampled explicitly.
SIMULATION_HZ = 1000.0


@dataclass
class InferenceResult:
    """A finished heart inference: the weighted population, the problem it solved and the
    summary (the ``summary.json`` fields). Particles speak mesh nodes and named speeds."""

    posterior: Posterior
    problem: HeartProblem
    summary: dict

    def activation(self, i: int) -> Activation:
        """Particle ``i`` as an :class:`Activation` (all five speeds, fixed ones included)."""
        return self.problem.activation(self.posterior.theta[i])

    def best(self) -> Activation:
        """The lowest-discrepancy particle as an :class:`Activation`."""
        return self.activation(self.posterior.best_index())


def run_inference(
    heart,
    target: ECG,
    recipe: Recipe,
    conduction,
    out: str | Path | None = None,
    *,
    seed=None,
    resume: bool = False,
    progress: str = "auto",
    subject_name: str = "",
    system=None,
    extra_summary: dict | None = None,
    client=None,
) -> InferenceResult:
    """Run one inference; with ``out``, checkpoint into it and write its files. ``client``: a
    ``distributed.Client`` whose workers simulate the batches (the heart is sent once per worker;
    same posterior as in-process, see :mod:`.distributed`); None: in-process."""
    out = None if out is None else Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    # with out, a second job on this folder is refused, not raced
    with nullcontext() if out is None else run_lock(out):
        seed = recipe.seed if seed is None else int(seed)
        start = time.perf_counter()
        target, target_report = prepare_target(target, SIMULATION_HZ, crop=recipe.target_crop)
        problem = HeartProblem(heart, target, recipe, conduction, system=system)
        setup_s = time.perf_counter() - start
        sampler = recipe.make_sampler()
        identity = {
            "recipe": repr({k: v for k, v in recipe.sampler_spec().items() if k != "stop"}),
            "conduction": conduction.name,
            "target": float(torch.as_tensor(problem.target.data).double().abs().sum()),
        }
        mapper = None
        if client is not None:
            from .distributed import dask_batches

            mapper = problem.map_batches = dask_batches(client)
        ckpt = None if out is None else out / "checkpoint.pt"
        try:
            with interrupt.context("inference", ckpt) as place:  # what a SIGTERM's message names
                posterior = run(
                    problem,
                    sampler,
                    seed,
                    checkpoint=ckpt,
                    resume=resume,
                    progress=progress,
                    identity=identity,
                    callback=lambda state: setattr(place, "where", f"inference after iteration {state['iteration']}"),
                )
        finally:
            if mapper is not None:
                problem.map_batches = None
                mapper.close()
        t0 = time.perf_counter()
        pcc = problem.mean_pcc(posterior.theta)
        activation = activation_summary(problem, posterior)
        report_s = time.perf_counter() - t0
        best = posterior.best_index()
        tolerance = float(posterior.tolerance)
        summary = {
            "subject": subject_name or heart.name,
            "sampler": sampler.name,
            "conduction": conduction.name,
            "seed": seed,
            "particles": posterior.n_particles,
            "candidate_roots": int(problem.layout.n_roots),
            "simulations": int(posterior.simulations),
            "iterations": int(posterior.iterations),
            "wall_time_s": float(posterior.wall_time_s),
            "setup_time_s": setup_s,
            "report_time_s": report_s,
            "final_tolerance": tolerance if math.isfinite(tolerance) else None,  # None: none reached
            "stop_reason": posterior.stop_reason,
            "best_discrepancy": float(posterior.discrepancy[best]),
            "best_pcc": float(pcc[best]),
            "population_pcc_mean": float(pcc.mean()),
            "population_pcc_std": float(pcc.std(unbiased=False)),
            "best_speeds": dict(zip(problem.layout.continuous, posterior.continuous[best].tolist())),
            "posterior_mean_speeds": posterior.mean(),
            "best_roots": [int(n) for n in posterior.root_nodes_of(best)],
            "best_root_times_ms": [float(t) for t in posterior.root_times_of(best)],
            "fixed_speeds": dict(problem.fixed),
            "lv_rv_delay_ms": activation["best"]["lv_rv_delay_ms"],
            "activation": activation,
            "leads_fitted": list(problem.target.leads),
            "time_capped": posterior.stop_reason.startswith("time limit"),
            "non_finite_initial": int(posterior.non_finite_initial),
            "window_ms": float(problem.simulator.duration_ms),
            **target_report,
            **(extra_summary or {}),
        }
        result = InferenceResult(posterior, problem, summary)
        if out is not None:
            write_results(result, out)
        return result


def write_results(result: InferenceResult, out: Path) -> None:
    """``posterior.*``, ``target.csv``, the figures and ``summary.json`` into ``out``."""
    from ..plotting import plot_bullseyes
    from .outputs import atomic, write_json

    result.posterior.save(out)
    with atomic(out / "target.csv") as tmp:  # the QRS as fitted (cropped, at the simulation rate)
        result.problem.raw_target.to_csv(tmp)
    with atomic(out / "best_ecg.png") as tmp:
        plot_best_ecg(result.problem, result.posterior, tmp, result.summary)
    with atomic(out / "roots.png") as tmp:
        plot_bullseyes(root_segment_density(result.problem, result.posterior), tmp)
    write_json(out / "summary.json", result.summary)


def plot_best_ecg(problem: HeartProblem, posterior, path, summary=None):
    """Best particle's simulated QRS against the target, every lead."""
    from ..plotting import plot_ecgs

    best = posterior.best_index()
    ecg, lengths = problem.simulate_batch(posterior.theta[best : best + 1])
    n = int(lengths[0])
    sim = ECG(ecg.data[:, :, :n].detach(), ecg.leads, ecg.sampling_hz, "best particle")
    title = "best particle"
    if summary:
        title += f" (PCC {summary['best_pcc']:.3f}, D {summary['best_discrepancy']:.4g})"
    return plot_ecgs([problem.target, sim], ["target", "best particle"], path, title=title)


def root_segment_density(problem: HeartProblem, posterior):
    """Weighted fraction of particles with at least one root in each bull's-eye segment:
    returns {"lv": (17,), "rv": (17,)} arrays indexed by segment - 1."""
    from ..conduction import bullseye_segments

    heart = problem.heart
    cands = problem.candidates
    seg = bullseye_segments(np.asarray(heart.ab)[cands], np.asarray(heart.rt)[cands])
    vent = np.asarray(problem.candidate_ventricle)
    roots = posterior.roots.numpy()
    w = posterior.weights.numpy()
    out = {}
    for code, name in ((0, "lv"), (1, "rv")):
        dens = np.zeros(17)
        for s in range(1, 18):
            cols = (seg == s) & (vent == code)
            if cols.any():
                dens[s - 1] = float((w * roots[:, cols].any(1)).sum())
        out[name] = dens
    return out


def infer(
    subject,
    recipe=None,
    conduction=None,
    *,
    target=None,
    seed=None,
    out=None,
    stop: dict | None = None,
    resume: bool = False,
    progress: str = "auto",
    extra_summary: dict | None = None,
    client=None,
) -> InferenceResult:
    """Infer root nodes and conduction speeds of a subject from its ECG.

    Args:
        subject: a :class:`~purkinfer.subjects.Subject`, a subject spec (``"dti004"``,
            ``"synthetic:3"``, a TOML or data folder) or a :class:`~purkinfer.Heart`.
        recipe: a :class:`Recipe`, a shipped recipe's name (``"quick"``, ``"smc-abc"``) or a TOML
            path; None: ``quick``.
        conduction: a ConductionConfig, a shipped name (``"pk200"``) or a TOML; None: the
            recipe's.
        target: the ECG to fit (an :class:`ECG` or a CSV path); None: the subject's own.
        seed: the sampler's seed; None: the recipe's.
        out: folder for the checkpoint (``checkpoint.pt``) and the result files (posterior,
            target, figures, ``summary.json``); None: nothing is written.
        stop: a stop rule replacing the recipe's (e.g. ``{"max_simulations": 2000}``); with
            ``resume`` a finished run in ``out`` is extended to it.
        resume: continue from the checkpoint in ``out`` (a fresh run when there is none).
        progress: ``"auto"``, ``"bar"``, ``"log"`` or ``"off"`` (see :class:`~purkinfer.progress.Progress`).
        extra_summary: fields added to the result's summary (and ``summary.json``).
        client: simulate the batches on Dask: a ``distributed.Client``, ``"local"`` (a
            LocalCluster here, one worker per core) or a scheduler address; the same posterior
            as in-process (None) for the same seed.

    Returns:
        :class:`InferenceResult` (``.posterior``, ``.best()``, ``.activation(i)``, ``.summary``).
    """
    from ..geometry.heart import Heart
    from ..subjects import Subject, load_subject

    recipe = recipe if isinstance(recipe, Recipe) else load_recipe(recipe)
    if stop is not None:
        recipe = replace(recipe, stop=dict(stop))
        recipe.make_sampler()  # validates the rule
    conduction = load_conduction(conduction, recipe)
    if isinstance(target, (str, Path)):
        target = ECG.from_csv(target)
    if isinstance(subject, Heart):
        subject = Subject(subject.name, subject, None, subject.source)
    elif not isinstance(subject, Subject):
        subject = load_subject(subject)
    target = target if target is not None else subject.ecg
    if target is None:
        raise ConfigError(
            f"{where(subject.name, 'ecg')}: the subject has no target ECG; pass "
            "a target (--target-ecg ECG.csv, e.g. the ecg.csv `purkinfer "
            "simulate` writes)"
        )
    from .distributed import batch_client

    with batch_client(client) as dask_client:
        return run_inference(
            subject.heart,
            target,
            recipe,
            conduction,
            out,
            seed=seed,
            resume=resume,
            progress=progress,
            subject_name=subject.name,
            extra_summary=extra_summary,
            client=dask_client,
        )


def announce(out: Path, resume: bool, overwrite: bool) -> None:
    """One line on stderr: does this run start fresh or resume (and where)?"""
    import sys

    from ..infer.checkpoint import load_checkpoint

    ckpt = out / "checkpoint.pt"
    if overwrite and not resume:
        for name in ("checkpoint.pt", "summary.json"):
            (out / name).unlink(missing_ok=True)
    if resume and ckpt.is_file():
        it = int(load_checkpoint(ckpt)["state"]["iteration"])
        print(f"purkinfer: resuming {ckpt} at iteration {it}", file=sys.stderr)
    elif resume:
        print(f"purkinfer: nothing to resume in {out} (no checkpoint.pt): starting a fresh run", file=sys.stderr)
    else:
        print(f"purkinfer: starting a fresh run in {out}", file=sys.stderr)


def load_target(path) -> tuple[ECG, dict]:
    """The ECG of ``--target-ecg``: a QRS CSV as it is, or a raw record (a WFDB ``.hea``/``.dat``,
    or a CSV longer than one QRS) prepared as ``purkinfer prepare-ecg`` does (baseline removed,
    median beat, QRS window, 1 kHz). Returns (ECG, report of what was done)."""
    from ..signals.prepare import prepare_ecg
    from .targets import MAX_QRS_MS

    path = Path(path)
    if path.suffix.lower() in (".hea", ".dat"):
        ecg, report = prepare_ecg(path)
        return ecg, {"prepared_from_record": str(path), **report}
    ecg = ECG.from_csv(path)
    if ecg.duration_ms > MAX_QRS_MS:
        ecg, report = prepare_ecg(path)
        return ecg, {"prepared_from_record": str(path), **report}
    return ecg, {}


def infer_to_folder(
    subject,
    out,
    *,
    recipe=None,
    conduction=None,
    target_ecg=None,
    seed: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: str = "auto",
    scheduler=None,
    workers: int | None = None,
) -> dict:
    """The ``purkinfer infer`` job: recipe, conduction, target (``target_ecg``: a QRS CSV or a
    raw record, see :func:`load_target`) and the output folder ``out`` are checked before the
    subject (a spec or a :class:`~purkinfer.subjects.Subject`) loads; a folder holding a
    finished result is refused unless ``resume`` or ``overwrite``; one line on stderr says
    whether the run starts fresh or resumes. ``scheduler`` / ``workers``: see
    :func:`~.distributed.batch_client`. Returns the summary (``summary.json``)."""
    import sys

    from .distributed import batch_client
    from .outputs import output_folder

    recipe = load_recipe(recipe)
    conduction = load_conduction(conduction, recipe)
    target, prepared = load_target(target_ecg) if target_ecg else (None, {})
    out = output_folder(out, finished="summary.json", overwrite=overwrite, resume=resume)
    with run_lock(out), batch_client(scheduler, workers) as client:  # refused before any word if taken
        announce(out, resume, overwrite)
        result = infer(
            subject,
            recipe,
            conduction,
            target=target,
            seed=seed,
            out=out,
            resume=resume,
            progress=progress,
            extra_summary=prepared,
            client=client,
        )
        from .report import report_after_job

        report_after_job(out, problem=result.problem)  # results are written; a report error is a warning
    if result.summary["time_capped"]:
        print(
            f"purkinfer: note: the time cap ended this run ({result.summary['stop_reason']}); "
            "its result depends on machine speed and is not reproducible",
            file=sys.stderr,
        )
    return result.summary
