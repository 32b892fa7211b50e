"""Population studies on Dask: many heart inferences (subjects × conduction configurations ×
seeds), one job per folder, run by a ``dask.distributed`` cluster, gathered into one table.

A cohort TOML names the jobs (relative paths resolve against the TOML's folder)::

    description = "DTI004 under three conduction configurations"
    recipe = "smc-abc"                         # shipped name or recipe TOML
    conductions = ["pk200", "pk400", "simultaneous"]   # shipped names or conduction TOMLs
    seeds = [1, 2, 3]

    [[subjects]]                               # or: subjects = ["dti004", "synthetic:3"]
    subject = "dti004"                         # shipped name, "synthetic:S", subject TOML, folder
    name = "dti004"                            # optional label (default: from the spec)
    target = "ecgs/dti004_qrs.csv"             # optional target ECG (default: the subject's own)
    recipe = "my-recipe.toml"                  # optional per-subject overrides of
    conductions = ["pk200"]                    #   recipe, conductions, seeds
    seeds = [1]

    [[jobs]]                                   # optional: an explicit job list instead of the
    subject = "dti004"                         #   Cartesian product (a [[subjects]] name or a
    conduction = "pk200"                       #   spec); target, recipe and id are optional
    seed = 4

    [cluster]                                  # only for --scheduler slurm / pbs: the
    queue = "compute"                          #   dask_jobqueue options (cores, memory, walltime,
    cores = 8                                  #   processes, account, job_extra_directives, ...)
    memory = "32GB"                            #   plus max_workers (default: one per job)
    walltime = "04:00:00"

The runner (:func:`run`, ``purkinfer cohort``) writes ``DIR/<job id>/`` in the ``purkinfer
infer`` layout plus ``job.json`` (the job's identity, attempts, status) and ``row.json`` (its row
of the table), then ``DIR/cohort.parquet``, ``DIR/cohort.csv``, ``DIR/cohort.png`` and
``DIR/cohort.md``. Re-running skips finished jobs and resumes checkpointed ones; a job that raises
is recorded as failed and the others go on; a job whose worker dies is rescheduled by Dask on
another worker and resumes from its checkpoint (bit-exact).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .. import resources
from ..config import check_keys, number, read_toml
from ..errors import ConfigError, OutputError, PurkinferError, where

__all__ = ["Cohort", "Job", "cli_cohort", "cohort_table", "jobqueue_cluster", "load_cohort",
           "read_cohort", "run", "run_job"]

TOP_KEYS = ("description", "recipe", "conductions", "seeds", "subjects", "jobs", "cluster")
SUBJECT_KEYS = ("subject", "name", "target", "recipe", "conductions", "seeds")
JOB_KEYS = ("subject", "conduction", "seed", "target", "recipe", "id")
#: [cluster] keys passed to dask_jobqueue's SLURMCluster / PBSCluster (their own names), plus
#: ``max_workers`` (ours: the most workers to scale to; default one per pending job).
CLUSTER_KEYS = {
    "common": ("cores", "memory", "processes", "queue", "account", "walltime", "interface",
               "local_directory", "log_directory", "job_extra_directives", "job_script_prologue",
               "job_directives_skip", "worker_extra_args", "python", "job_name", "death_timeout",
               "shebang", "max_workers"),
    "slurm": ("job_cpu", "job_mem"),
    "pbs": ("resource_spec", "project"),
}
#: Bull's-eye segments per ventricle (AHA 17).
SEGMENTS = 17
#: The quantiles of the posterior interval reported per inferred speed (a 90 % interval).
INTERVAL = (0.05, 0.95)


# ---------------------------------------------------------------------------------- definition
@dataclass(frozen=True)
class Job:
    """One inference of a cohort: plain, picklable data (what a Dask worker receives).

    ``subject_spec``, ``recipe``, ``conduction`` and ``target`` are shipped names or absolute
    paths; ``subject`` and ``configuration`` are the labels the table uses; ``seed`` the sampler
    seed; ``id`` the job's folder name under the cohort's output folder.
    """

    id: str
    subject: str
    subject_spec: str
    configuration: str
    conduction: str
    recipe: str
    seed: int
    target: str | None = None
    source: str = "<in memory>"

    def identity(self) -> dict:
        """What makes two runs the same job: subject, recipe, conduction, seed and target, each
        file also by the SHA-256 of its content (written to ``job.json`` and compared). The
        recipe counts by its settings *without* its stop rule (as a checkpoint's identity does):
        a recipe whose budget grew extends its finished jobs (see :meth:`stop`)."""
        from dataclasses import replace

        from .recipes import load_recipe

        settings = repr(replace(load_recipe(self.recipe), stop={}, source=""))
        return {"subject": self.subject_spec, "subject_sha256": _digest(self.subject_spec),
                "recipe": self.recipe,
                "recipe_settings_sha256": hashlib.sha256(settings.encode()).hexdigest(),
                "conduction": self.conduction,
                "conduction_sha256": _digest(resources.resolve("conduction", self.conduction,
                                                               "conduction")),
                "seed": int(self.seed), "target": self.target,
                "target_sha256": _digest(self.target)}

    def stop(self) -> dict:
        """The recipe's stop rule (a finished job with another rule is resumed and extended)."""
        from .recipes import load_recipe

        return dict(load_recipe(self.recipe).stop)


@dataclass
class Cohort:
    """A validated cohort TOML: its ``jobs``, the ``cluster`` table (dask_jobqueue options) and
    the ``source`` path."""

    jobs: list
    cluster: dict = field(default_factory=dict)
    source: str = "<in memory>"
    description: str = ""


def _digest(path) -> str | None:
    """SHA-256 of a file's bytes (None for names that are not files, e.g. ``synthetic:3``)."""
    if path is None or not Path(path).is_file():
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _label(text: str) -> str:
    """A folder-safe label: runs of characters other than letters, digits, ``._-`` become ``-``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "job"


def _string(value, source, field_name) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where(source, field_name)}: expected a non-empty string, got "
                          f"{value!r}")
    return value


def _strings(value, source, field_name) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where(source, field_name)}: expected a non-empty list of names or "
                          f"paths, got {value!r}")
    return [_string(v, source, f"{field_name}[{k}]") for k, v in enumerate(value)]


def _seeds(value, source, field_name) -> list[int]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where(source, field_name)}: expected a non-empty list of seeds "
                          f"(integers >= 0), got {value!r}")
    return [number(v, source, f"{field_name}[{k}]", integer=True, low=0)
            for k, v in enumerate(value)]


def _subject_spec(spec: str, base: Path, source: str, field_name: str) -> tuple[str, str]:
    """(resolved spec, default label) of a subject spec; a missing subject is an error."""
    from ..subjects import read_subject_toml, subject_tomls

    if spec == "synthetic" or spec.startswith("synthetic:"):
        value = spec.partition(":")[2] or "1.2"
        try:
            ok = float(value) > 0 and math.isfinite(float(value))
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(f"{where(source, field_name)}: expected synthetic:SPACING with a "
                              f"positive spacing in mm (e.g. synthetic:3), got {spec!r}")
        return spec, _label(spec)
    path = (base / spec).expanduser()
    if path.is_file():
        if path.suffix != ".toml":
            raise ConfigError(f"{where(source, field_name)}: {path} is not a subject TOML "
                              "(expected a .toml file, a data folder or a shipped name)")
        name = read_subject_toml(path)["name"]
        return str(path.resolve()), _label(name)
    if path.is_dir():
        return str(path.resolve()), _label(path.name)
    shipped = subject_tomls()
    if spec in shipped:
        return spec, _label(spec)
    raise ConfigError(f"{where(source, field_name)}: subject {spec!r} not found: no file or "
                      f"folder {path} and no shipped subject of that name (shipped: "
                      f"{sorted(shipped)}; or synthetic:SPACING)")


def _resource(kind: str, spec: str, base: Path, source: str, field_name: str) -> str:
    """A recipe or conduction spec: an absolute path (relative to the cohort folder) or a
    shipped name; anything else is an error naming the cohort TOML and the field."""
    path = (base / spec).expanduser()
    if path.is_file():
        return str(path.resolve())
    if spec in resources.shipped(kind):
        return spec
    what = "recipe" if kind == "recipes" else "conduction configuration"
    raise ConfigError(f"{where(source, field_name)}: {what} {spec!r} not found: no file {path} "
                      f"and no shipped one of that name (shipped: {sorted(resources.shipped(kind))})")


def _target(spec, base: Path, source: str, field_name: str) -> str | None:
    if spec is None:
        return None
    path = (base / _string(spec, source, field_name)).expanduser()
    if not path.is_file():
        raise ConfigError(f"{where(source, field_name)}: target ECG {path} not found")
    return str(path.resolve())


class _Resolver:
    """Resolves and validates recipes and conduction configurations once each."""

    def __init__(self, base: Path, source: str):
        self.base, self.source = base, source
        self.labels: dict[str, str] = {}

    def recipe(self, spec, field_name) -> str:
        from .recipes import load_recipe

        resolved = _resource("recipes", _string(spec, self.source, field_name), self.base,
                             self.source, field_name)
        if resolved not in self.labels:
            load_recipe(resolved)  # errors name the recipe file and its field
            self.labels[resolved] = Path(resolved).stem
        return resolved

    def conduction(self, spec, field_name) -> tuple[str, str]:
        from .recipes import load_conduction

        resolved = _resource("conduction", _string(spec, self.source, field_name), self.base,
                             self.source, field_name)
        if resolved not in self.labels:
            self.labels[resolved] = _label(load_conduction(resolved).name)
        return resolved, self.labels[resolved]


def read_cohort(path: str | Path) -> Cohort:
    """Parse and validate a cohort TOML (see the module docstring) into a :class:`Cohort`.

    Unknown keys, missing subjects, recipes, conduction configurations or target files and
    duplicate job ids raise :class:`~purkinfer.errors.ConfigError` naming the file and field.
    """
    path = Path(path)
    source = str(path)
    data = read_toml(path, "cohort")
    check_keys(data, TOP_KEYS, source)
    base = path.resolve().parent
    res = _Resolver(base, source)
    if "subjects" not in data and "jobs" not in data:
        raise ConfigError(f"{where(source, 'subjects')}: required key is missing (or give [[jobs]])")
    raw_subjects = data.get("subjects", [])
    if not isinstance(raw_subjects, list):
        raise ConfigError(f"{where(source, 'subjects')}: expected a list of subject specs or "
                          f"[[subjects]] tables, got {raw_subjects!r}")
    default_recipe = data.get("recipe")
    default_conductions = data.get("conductions")
    default_seeds = data.get("seeds")
    subjects = OrderedDict()  # label -> settings
    for k, entry in enumerate(raw_subjects):
        f = f"subjects[{k}]"
        if isinstance(entry, str):
            entry = {"subject": entry}
        if not isinstance(entry, dict):
            raise ConfigError(f"{where(source, f)}: expected a subject spec or a table, got "
                              f"{entry!r}")
        check_keys(entry, SUBJECT_KEYS, source, prefix=f + ".", required=("subject",))
        spec, label = _subject_spec(_string(entry["subject"], source, f + ".subject"), base,
                                    source, f + ".subject")
        label = _label(_string(entry["name"], source, f + ".name")) if "name" in entry else label
        if label in subjects:
            raise ConfigError(f"{where(source, f + '.name')}: subject label {label!r} is used "
                              "twice; give each [[subjects]] entry its own name")
        subjects[label] = {"spec": spec, "target": _target(entry.get("target"), base, source,
                                                            f + ".target"),
                           "recipe": entry.get("recipe"), "conductions": entry.get("conductions"),
                           "seeds": entry.get("seeds"), "field": f}
    jobs = []
    if "jobs" in data:
        raw_jobs = data["jobs"]
        if not isinstance(raw_jobs, list) or not raw_jobs:
            raise ConfigError(f"{where(source, 'jobs')}: expected [[jobs]] tables")
        for k, entry in enumerate(raw_jobs):
            f = f"jobs[{k}]"
            if not isinstance(entry, dict):
                raise ConfigError(f"{where(source, f)}: expected a table, got {entry!r}")
            check_keys(entry, JOB_KEYS, source, prefix=f + ".",
                       required=("subject", "conduction", "seed"))
            name = _string(entry["subject"], source, f + ".subject")
            if name in subjects:
                subj = subjects[name]
                spec, label = subj["spec"], name
            else:
                spec, label = _subject_spec(name, base, source, f + ".subject")
                subj = {"target": None, "recipe": None}
            recipe_spec = entry.get("recipe", subj["recipe"] or default_recipe)
            if recipe_spec is None:
                raise ConfigError(f"{where(source, f + '.recipe')}: no recipe (give one here or a "
                                  "top-level recipe = ...)")
            recipe = res.recipe(recipe_spec, f + ".recipe" if "recipe" in entry else "recipe")
            conduction, config = res.conduction(entry["conduction"], f + ".conduction")
            seed = number(entry["seed"], source, f + ".seed", integer=True, low=0)
            target = (_target(entry["target"], base, source, f + ".target") if "target" in entry
                      else subj["target"])
            job_id = _label(_string(entry["id"], source, f + ".id")) if "id" in entry else \
                f"{label}-{config}-s{seed}"
            jobs.append((Job(job_id, label, spec, config, conduction, recipe, seed, target, source),
                         f + ".id"))
    else:
        for label, subj in subjects.items():
            f = subj["field"]
            recipe_spec = subj["recipe"] if subj["recipe"] is not None else default_recipe
            if recipe_spec is None:
                raise ConfigError(f"{where(source, 'recipe')}: required key is missing (a recipe "
                                  "name or TOML for every job)")
            recipe = res.recipe(recipe_spec, f + ".recipe" if subj["recipe"] else "recipe")
            cond_field = f + ".conductions" if subj["conductions"] is not None else "conductions"
            conds = subj["conductions"] if subj["conductions"] is not None else default_conductions
            if conds is None:
                raise ConfigError(f"{where(source, 'conductions')}: required key is missing "
                                  "(e.g. conductions = [\"pk200\"])")
            seeds_field = f + ".seeds" if subj["seeds"] is not None else "seeds"
            seeds = subj["seeds"] if subj["seeds"] is not None else default_seeds
            if seeds is None:
                raise ConfigError(f"{where(source, 'seeds')}: required key is missing "
                                  "(e.g. seeds = [1, 2, 3])")
            seeds = _seeds(seeds, source, seeds_field)
            for j, spec in enumerate(_strings(conds, source, cond_field)):
                conduction, config = res.conduction(spec, f"{cond_field}[{j}]")
                for seed in seeds:
                    jobs.append((Job(f"{label}-{config}-s{seed}", label, subj["spec"], config,
                                     conduction, recipe, seed, subj["target"], source), f))
    seen = {}
    for job, f in jobs:
        if job.id in seen:
            raise ConfigError(f"{where(source, f)}: job id {job.id!r} is used twice (also by "
                              f"{seen[job.id]}); give the jobs distinct ids, subjects or seeds")
        seen[job.id] = f
    cluster = data.get("cluster", {})
    if not isinstance(cluster, dict):
        raise ConfigError(f"{where(source, 'cluster')}: expected a table, got {cluster!r}")
    allowed = set(CLUSTER_KEYS["common"]) | set(CLUSTER_KEYS["slurm"]) | set(CLUSTER_KEYS["pbs"])
    check_keys(cluster, allowed, source, prefix="cluster.")
    description = data.get("description", "")
    return Cohort([j for j, _ in jobs], dict(cluster), source, str(description))


def load_cohort(path: str | Path) -> list[Job]:
    """The jobs of a cohort TOML (see :func:`read_cohort`)."""
    return read_cohort(path).jobs


# ---------------------------------------------------------------------------------- one job
#: Per-process cache of subjects and Purkinje systems (a Dask worker keeps the hearts of its
#: last subjects between jobs). Keys: ("subject", spec) and ("system", spec, rules, spacings).
_CACHE: OrderedDict = OrderedDict()
_CACHE_LOCK = threading.Lock()
#: How many subjects a process keeps (each with its Purkinje systems); the oldest goes first.
CACHE_SUBJECTS = 2


def _cached(key, build):
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    value = build()
    with _CACHE_LOCK:
        _CACHE[key] = value
        subjects = [k for k in _CACHE if k[0] == "subject"]
        for old in subjects[:-CACHE_SUBJECTS]:
            for k in [k for k in _CACHE if k[1] == old[1]]:
                del _CACHE[k]
    return value


def cached_subject(spec: str):
    """The :class:`~purkinfer.subjects.Subject` of ``spec``, loaded once per process."""
    from ..subjects import load_subject

    return _cached(("subject", spec), lambda: load_subject(spec))


def cached_system(spec: str, heart, config):
    """The PurkinjeSystem of ``spec``'s heart under ``config``, built once per process (shared by
    configurations with the same rules and candidate spacings, e.g. pk200 and pk400)."""
    from .heart_problem import conduction_system

    key = ("system", spec, repr(config.rules), float(config.lv_spacing_mm),
           float(config.rv_spacing_mm))
    return _cached(key, lambda: conduction_system(heart, config))


def _one_line(exc: BaseException) -> str:
    text = (str(exc).strip().splitlines() or [""])[0]
    return text if isinstance(exc, PurkinferError) else f"{type(exc).__name__}: {text}"


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _write_json(path: Path, data) -> None:
    from .outputs import write_text

    write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def _json_default(x):
    if hasattr(x, "item"):
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _base_row(job: Job) -> dict:
    return {"job": job.id, "subject": job.subject, "configuration": job.configuration,
            "seed": int(job.seed), "recipe": Path(job.recipe).stem, "target": job.target,
            "status": "failed", "error": None}


def result_row(job: Job, result) -> dict:
    """The table row of a finished job from its :class:`InferenceResult`: counts, timings, PCCs,
    posterior mean and 90 % interval of each inferred speed (mm/ms), the best particle's root
    count and its roots per bull's-eye segment (``roots_lv_01`` .. ``roots_rv_17``)."""
    import numpy as np

    from ..conduction import bullseye_segments

    s, post = result.summary, result.posterior
    row = _base_row(job)
    row.update({k: s[k] for k in ("simulations", "iterations", "wall_time_s", "best_pcc",
                                  "population_pcc_mean", "population_pcc_std",
                                  "best_discrepancy", "stop_reason", "time_capped",
                                  "particles")})
    row["status"] = "done"
    mean = post.mean()
    q = post.quantiles(INTERVAL)
    for name in post.layout.continuous:
        row[f"{name}_mean"] = float(mean[name])
        row[f"{name}_q05"] = float(q[name][0])
        row[f"{name}_q95"] = float(q[name][1])
    heart, system = result.problem.heart, result.problem.system
    roots = np.asarray(s["best_roots"], dtype=np.int64)
    vent = dict(zip(np.asarray(system.candidates).tolist(),
                    np.asarray(system.candidate_ventricle).tolist()))
    seg = bullseye_segments(np.asarray(heart.ab)[roots], np.asarray(heart.rt)[roots])
    row["roots_best"] = len(roots)
    for code, name in ((0, "lv"), (1, "rv")):
        for k in range(1, SEGMENTS + 1):
            row[f"roots_{name}_{k:02d}"] = int(sum(1 for n, g in zip(roots.tolist(), seg.tolist())
                                                   if g == k and vent[n] == code))
    return row


def run_job(job: Job, out: str | Path, *, threads: int | None = None,
            progress: str = "off") -> dict:
    """Run (or resume) one cohort job into ``out/<job.id>`` and return its table row.

    The folder gets the ``purkinfer infer`` files, ``job.json`` (identity, attempts, status,
    error) and, on success, ``row.json``. A checkpoint of the same job is resumed (the result
    equals the uninterrupted run's); one of a different job is discarded. Any exception becomes a
    ``status = "failed"`` row with a one-line ``error``; nothing is raised. ``threads``: torch
    and numba threads for this job (None: leave them).
    """
    from ..infer.checkpoint import load_checkpoint
    from ..signals import ECG
    from .inference import run_inference
    from .recipes import load_conduction, load_recipe

    folder = Path(out) / job.id
    row = _base_row(job)
    start = time.perf_counter()
    before = _set_threads(int(threads)) if threads else None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        identity = job.identity()
        meta = _read_json(folder / "job.json") or {}
        same = meta.get("identity") == identity
        ckpt = folder / "checkpoint.pt"
        if not same:
            for name in ("checkpoint.pt", "summary.json", "row.json"):
                (folder / name).unlink(missing_ok=True)
        attempts = int(meta.get("attempts", 0)) + 1 if same else 1
        stop = job.stop()
        _write_json(folder / "job.json", {"job": asdict(job), "identity": identity, "stop": stop,
                                          "attempts": attempts, "status": "running",
                                          "error": None})
        row["attempts"] = attempts
        recipe = load_recipe(job.recipe)
        conduction = load_conduction(job.conduction, recipe)
        target = ECG.from_csv(job.target) if job.target else None
        subject = cached_subject(job.subject_spec)
        target = target if target is not None else subject.ecg
        if target is None:
            raise ConfigError(f"{where(job.source, 'target')}: subject {job.subject!r} has no "
                              "target ECG of its own; give target = \"ECG.csv\" for it")
        system = cached_system(job.subject_spec, subject.heart, conduction)
        resume = ckpt.is_file()
        row["resumed_from_iteration"] = (int(load_checkpoint(ckpt)["state"]["iteration"])
                                         if resume else None)
        result = run_inference(subject.heart, target, recipe, conduction, folder, seed=job.seed,
                               resume=resume, progress=progress, subject_name=subject.name,
                               system=system)
        row.update(result_row(job, result))
        row["job_time_s"] = time.perf_counter() - start
        _write_json(folder / "row.json", row)
        _write_json(folder / "job.json", {"job": asdict(job), "identity": identity, "stop": stop,
                                          "attempts": attempts, "status": "done", "error": None})
    except Exception as exc:  # noqa: BLE001 -- fault isolation: a job's failure is its row
        row.update(status="failed", error=_one_line(exc), job_time_s=time.perf_counter() - start)
        try:
            meta = _read_json(folder / "job.json") or {}
            meta.update(status="failed", error=row["error"])
            _write_json(folder / "job.json", meta)
        except OSError as err:  # the folder itself is unwritable: the row still says why
            print(f"purkinfer cohort: {folder}: cannot record the failure ({err})", file=sys.stderr)
    finally:
        if before is not None:  # an in-process (threaded) client leaves the caller's settings
            _set_threads(*before)
    return row


def _set_threads(n: int, n_numba: int | None = None) -> tuple[int, int]:
    """Set torch's threads to ``n`` and numba's (this thread's) to ``n_numba`` (default ``n``);
    returns the previous (torch, numba) counts."""
    import numba
    import torch

    before = (torch.get_num_threads(), numba.get_num_threads())
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    numba.set_num_threads(max(1, min(n if n_numba is None else n_numba,
                                     numba.config.NUMBA_NUM_THREADS)))
    return before


def _dask_job(job: Job, out: str, threads: int) -> dict:
    """What a Dask worker runs: :func:`run_job` with this process's worker pid recorded."""
    row = run_job(job, out, threads=threads)
    row["worker_pid"] = os.getpid()
    return row


# ---------------------------------------------------------------------------------- planning
def _plan(job: Job, out: Path):
    """("skip", row) for a finished job of the same identity and stop rule, ("run", None)
    otherwise (a changed stop rule resumes and extends it); a finished result of a *different*
    job in its folder is an error (nothing is overwritten)."""
    folder = out / job.id
    meta = _read_json(folder / "job.json")
    finished = (folder / "summary.json").is_file()
    if meta is None:
        if finished:
            raise OutputError(f"{folder}: field 'job.json': the folder holds a finished result "
                              "but no job.json saying which job it is; remove it or choose "
                              "another output folder")
        return "run", None
    identity = job.identity()
    if meta.get("identity") != identity:
        if finished:
            saved = meta.get("identity") or {}
            diff = next((k for k in identity if saved.get(k) != identity[k]), "identity")
            raise OutputError(f"{folder / 'job.json'}: field {diff!r}: the folder holds a "
                              f"finished job with {diff} {saved.get(diff)!r}, not "
                              f"{identity[diff]!r}; remove the folder or choose another output "
                              "folder")
        return "run", None
    row = _read_json(folder / "row.json")
    if finished and row is not None and meta.get("status") == "done" and \
            meta.get("stop") == job.stop():
        row = dict(row, status="skipped")
        return "skip", row
    return "run", None


# ---------------------------------------------------------------------------------- clusters
def jobqueue_cluster(kind: str, options: dict, source: str = "<in memory>"):
    """A ``dask_jobqueue`` SLURMCluster (``kind="slurm"``) or PBSCluster (``"pbs"``) from a
    cohort's ``[cluster]`` table (``max_workers`` is ours and not passed on). Starts a scheduler
    in this process; submits nothing until scaled. Call ``.job_script()`` to see the batch
    script."""
    import dask_jobqueue

    if kind not in ("slurm", "pbs"):
        raise ConfigError(f"{where(source, 'scheduler')}: expected slurm or pbs, got {kind!r}")
    allowed = set(CLUSTER_KEYS["common"]) | set(CLUSTER_KEYS[kind])
    check_keys(options, allowed, source, prefix="cluster.")
    opts = {k: v for k, v in options.items() if k != "max_workers"}
    for key in ("cores", "processes"):
        if key in opts:
            opts[key] = number(opts[key], source, f"cluster.{key}", integer=True, low=1)
    for key in ("cores", "memory"):
        if key not in opts:
            raise ConfigError(f"{where(source, 'cluster.' + key)}: required for --scheduler "
                              f"{kind} (e.g. cores = 8, memory = \"32GB\")")
    for key in ("job_extra_directives", "job_script_prologue", "job_directives_skip",
                "worker_extra_args"):
        if key in opts:
            opts[key] = _strings(opts[key], source, f"cluster.{key}")
    cls = dask_jobqueue.SLURMCluster if kind == "slurm" else dask_jobqueue.PBSCluster
    try:
        return cls(**opts)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where(source, 'cluster')}: {exc}") from None


class _Session:
    """A Dask client for one cohort run: the caller's, or one we start (and close)."""

    def __init__(self, client, scheduler, workers, threads_per_worker, cluster_options, source,
                 n_jobs, job_threads=1):
        self.client, self.cluster, self.own = client, None, client is None
        self.args = (scheduler, workers, threads_per_worker, cluster_options, source, n_jobs,
                     job_threads)

    def __enter__(self):
        if self.client is not None:
            return self.client
        from distributed import Client, LocalCluster

        scheduler, workers, tpw, options, source, n_jobs, jt = self.args
        if scheduler in (None, "local"):
            cores = os.cpu_count() or 1
            n = int(workers) if workers else max(1, cores // (tpw * jt))
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=tpw, processes=True,
                                        dashboard_address=None, silence_logs=40)
            self.client = Client(self.cluster)
        elif scheduler in ("slurm", "pbs"):
            self.cluster = jobqueue_cluster(scheduler, options, source)
            limit = options.get("max_workers")
            n = int(workers) if workers else n_jobs
            if limit is not None:
                n = min(n, number(limit, source, "cluster.max_workers", integer=True, low=1))
            self.cluster.scale(n=n)
            self.client = Client(self.cluster)
        else:
            self.client = Client(scheduler)
        return self.client

    def __exit__(self, *exc):
        if self.own:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()


def dashboard(client) -> str | None:
    """The Dask dashboard address of ``client``'s scheduler (None without one: the dashboard
    needs bokeh on the scheduler's machine; we can only check this one's)."""
    import importlib.util

    if importlib.util.find_spec("bokeh") is None:
        return None
    try:
        services = client.scheduler_info().get("services", {})
    except (OSError, RuntimeError, ValueError):
        return None
    return client.dashboard_link if "dashboard" in services else None


# ---------------------------------------------------------------------------------- the runner
def run(jobs, out, client=None, *, scheduler: str | None = None, workers: int | None = None,
        threads_per_worker: int = 1, job_threads: int = 1, cluster: dict | None = None,
        progress: str = "auto", retries: int = 1, source: str = "<in memory>"):
    """Run a cohort's jobs on Dask and write its table; returns it as a pandas DataFrame.

    Args:
        jobs: :class:`Job` list (:func:`load_cohort`) or a cohort TOML path.
        out: output folder: ``out/<job id>/`` per job, ``out/cohort.{parquet,csv,png,md}``.
        client: a ``distributed.Client`` to use (not closed); None: one is started from
            ``scheduler`` — None/"local": a LocalCluster of ``workers`` processes (default
            cores // (threads_per_worker * job_threads)) with ``threads_per_worker`` threads; a scheduler address
            (``tcp://host:8786``); ``"slurm"`` / ``"pbs"``: a dask_jobqueue cluster from
            ``cluster`` (the cohort's [cluster] table) scaled to the number of pending jobs.
        threads_per_worker: jobs one worker process runs at once (they share its heart cache;
            with numba's non-thread-safe ``workqueue`` threading layer keep 1 and use processes).
        job_threads: torch / numba threads each job uses (default 1: one core per job).
        progress: "auto", "bar", "log" or "off" (jobs done / failed / running).
        retries: Dask retries of a task that raised outside the job's own error handling (a job's
            errors are rows; a dead worker's job is rescheduled by the scheduler and resumes
            from its checkpoint).
    Returns:
        DataFrame, one row per job (see :func:`result_row`), ``status`` in done / skipped /
        failed.
    """
    from ..progress import Progress
    from .outputs import output_folder

    if isinstance(jobs, (str, Path)):
        cohort = read_cohort(jobs)
        jobs, cluster, source = cohort.jobs, cluster or cohort.cluster, cohort.source
    jobs = list(jobs)
    ids = [j.id for j in jobs]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ConfigError(f"{where(source, 'jobs')}: job id {dup!r} is used twice")
    tpw = number(threads_per_worker, source, "--threads-per-worker", integer=True, low=1)
    jt = number(job_threads, source, "job_threads", integer=True, low=1)
    out = output_folder(out, field="--out")
    rows: dict[str, dict] = {}
    pending = []
    for job in jobs:
        action, row = _plan(job, out)
        if action == "skip":
            rows[job.id] = row
        else:
            pending.append(job)
    bar = Progress(progress, desc="cohort", total=len(jobs), unit="job", initial=len(rows))
    try:
        if pending:
            _run_pending(pending, out, rows, bar, client, scheduler, workers, tpw, cluster or {},
                         source, retries, jt)
    finally:
        bar.close()
    table = cohort_table([rows[j.id] for j in jobs])
    write_cohort_files(table, out)
    return table


def _run_pending(pending, out, rows, bar, client, scheduler, workers, tpw, cluster, source,
                 retries, job_threads):
    from distributed import as_completed

    with _Session(client, scheduler, workers, tpw, cluster, source, len(pending), job_threads) as c:
        link = dashboard(c)
        if link:
            print(f"purkinfer cohort: Dask dashboard at {link}", file=sys.stderr)
        token = uuid.uuid4().hex[:8]
        futures = {}
        for job in pending:
            fut = c.submit(_dask_job, job, str(out), job_threads, key=f"{job.id}-{token}", pure=False,
                           retries=retries)
            futures[fut] = job
        done = failed = 0
        for fut in as_completed(list(futures)):
            job = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 -- e.g. KilledWorker: its worker died repeatedly
                row = dict(_base_row(job), error=_one_line(exc))
            rows[job.id] = row
            done += row["status"] == "done"
            failed += row["status"] == "failed"
            try:
                running = sum(len(v) for v in c.processing().values())
            except (OSError, RuntimeError):
                running = -1
            bar.update(1, done=done, failed=failed, running=running)
            fut.release()


# ---------------------------------------------------------------------------------- the table
def cohort_table(rows):
    """A tidy DataFrame from job rows (columns in a fixed order; missing values NaN/None)."""
    import pandas as pd

    first = ["job", "subject", "configuration", "seed", "recipe", "status", "error", "attempts",
             "resumed_from_iteration", "simulations", "iterations", "wall_time_s", "job_time_s",
             "best_pcc", "population_pcc_mean", "population_pcc_std", "best_discrepancy",
             "particles", "stop_reason", "time_capped", "roots_best"]
    df = pd.DataFrame(list(rows))
    for col in first:
        if col not in df:
            df[col] = None
    speeds = sorted(c for c in df.columns if c.endswith(("_mean", "_q05", "_q95"))
                    and c not in first)
    segs = sorted(c for c in df.columns if c.startswith(("roots_lv_", "roots_rv_")))
    rest = [c for c in df.columns if c not in first + speeds + segs]
    return df[first + speeds + segs + rest]


def write_cohort_files(table, out) -> None:
    """``cohort.parquet``, ``cohort.csv``, ``cohort.md`` and ``cohort.png`` into ``out``
    (each written to a temporary name and renamed)."""
    from .outputs import atomic, write_text

    out = Path(out)
    with atomic(out / "cohort.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    with atomic(out / "cohort.csv") as tmp:
        table.to_csv(tmp, index=False)
    write_text(out / "cohort.md", cohort_markdown(table))
    with atomic(out / "cohort.png") as tmp:
        plot_cohort(table, tmp)


def pcc_summary(table, column: str = "population_pcc_mean"):
    """(configurations, subjects, mean, std, n): ``column`` over the seeds of each finished
    (subject, configuration); mean/std are (C, S) arrays, std the corrected one (NaN for n < 2)."""
    import numpy as np

    ok = table[table["status"].isin(["done", "skipped"])]
    configs = list(dict.fromkeys(table["configuration"]))
    subjects = list(dict.fromkeys(table["subject"]))
    mean = np.full((len(configs), len(subjects)), np.nan)
    std, n = mean.copy(), np.zeros(mean.shape, dtype=int)
    for i, c in enumerate(configs):
        for j, s in enumerate(subjects):
            v = ok.loc[(ok["configuration"] == c) & (ok["subject"] == s), column].astype(float)
            v = v[np.isfinite(v)]
            n[i, j] = len(v)
            if len(v):
                mean[i, j] = float(v.mean())
                std[i, j] = float(v.std(ddof=1)) if len(v) > 1 else np.nan
    return configs, subjects, mean, std, n


def cohort_markdown(table) -> str:
    """Markdown tables like the paper's Table 1: PCC mean (± corrected std over seeds) per
    configuration (rows) × subject (columns), for the population-mean and the best PCC, plus
    the job counts."""
    parts = []
    for column, what in (("population_pcc_mean", "population-mean PCC"),
                         ("best_pcc", "best-particle PCC")):
        configs, subjects, mean, std, n = pcc_summary(table, column)
        lines = [f"| {what}, mean (± std) over seeds | " + " | ".join(subjects) + " |",
                 "|---|" + "---|" * len(subjects)]
        for i, c in enumerate(configs):
            cells = []
            for j in range(len(subjects)):
                if n[i, j] == 0:
                    cells.append("—")
                elif n[i, j] == 1:
                    cells.append(f"{mean[i, j]:.2f} (n = 1)")
                else:
                    cells.append(f"{mean[i, j]:.2f} (±{std[i, j]:.2f})")
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    counts = table["status"].value_counts().to_dict()
    failed = table[table["status"] == "failed"]
    text = "\n\n".join(parts) + (
        "\n\nPCC between the target and the simulated 12-lead QRS; std is the corrected "
        "standard deviation over seeds. Jobs: " + ", ".join(f"{v} {k}" for k, v in
                                                             sorted(counts.items())) + ".\n")
    capped = table[table["time_capped"].eq(True)]  # None (unknown) counts as not capped
    if len(capped):
        text += ("\nStopped by the recipe's time cap (results depend on machine speed, not "
                 "reproducible): " + ", ".join(f"`{j}`" for j in capped["job"]) + ".\n")
    if len(failed):
        text += "\nFailed jobs:\n\n" + "\n".join(f"- `{r.job}`: {r.error}"
                                                  for r in failed.itertuples()) + "\n"
    return text


def plot_cohort(table, path) -> None:
    """Grouped bars: population-mean PCC per subject (groups) × configuration (bars), error bars
    the std over seeds; dots are the seeds. PNG at ``path``."""
    import numpy as np
    from matplotlib.figure import Figure

    configs, subjects, mean, std, _ = pcc_summary(table)
    fig = Figure(figsize=(max(4.0, 1.2 + 1.1 * len(subjects) * max(1, len(configs)) / 2), 3.6))
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(configs))
    x = np.arange(len(subjects))
    ok = table[table["status"].isin(["done", "skipped"])]
    for i, c in enumerate(configs):
        pos = x - 0.4 + width * (i + 0.5)
        ax.bar(pos, np.nan_to_num(mean[i]), width * 0.9, yerr=np.nan_to_num(std[i]), capsize=3,
               label=c)
        for j, s in enumerate(subjects):
            v = ok.loc[(ok["configuration"] == c) & (ok["subject"] == s),
                       "population_pcc_mean"].astype(float)
            ax.plot(np.full(len(v), pos[j]), v, "k.", ms=3)
    ax.set_xticks(x, subjects)
    ax.set_ylabel("PCC (population mean)")
    ax.set_ylim(min(0.0, float(np.nanmin(mean)) if np.isfinite(mean).any() else 0.0), 1.0)
    ax.legend(title="configuration", fontsize="small")
    ax.set_title("PCC per subject and configuration (error bars: std over seeds)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=120)


# ---------------------------------------------------------------------------------- the CLI
def cli_cohort(args):
    """``purkinfer cohort COHORT.toml --out DIR [--scheduler local|ADDRESS|slurm|pbs]
    [--workers N] [--threads-per-worker T] [--progress ...]``: validates the cohort TOML and the
    output folder before any work, runs it, prints one JSON line (job counts and the files).
    Returns the table."""
    cohort = read_cohort(args.cohort)
    scheduler = getattr(args, "scheduler", None)
    workers = getattr(args, "workers", None)
    if workers is not None:
        number(workers, "--workers", "--workers", integer=True, low=1)
    table = run(cohort.jobs, args.out, scheduler=scheduler, workers=workers,
                threads_per_worker=getattr(args, "threads_per_worker", 1) or 1,
                cluster=cohort.cluster, progress=getattr(args, "progress", "auto"),
                source=cohort.source)
    counts = {k: int((table["status"] == k).sum()) for k in ("done", "skipped", "failed")}
    out = Path(args.out)
    print(json.dumps({"jobs": len(table), **counts,
                      "simulations": int(table["simulations"].fillna(0).sum()),
                      "table": str(out / "cohort.parquet"), "summary": str(out / "cohort.md")}))
    for r in table[table["status"] == "failed"].itertuples():
        print(f"purkinfer cohort: job {r.job} failed: {r.error}", file=sys.stderr)
    return table
