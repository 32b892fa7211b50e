"""The cohort schema: a :class:`Job`, and the keys of a cohort TOML (or of the same dict in
Python) checked and expanded into jobs (:func:`parse_cohort`)."""

from __future__ import annotations

import contextlib
import hashlib
import math
import re
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from ... import resources
from ...config import check_keys, is_dir, is_file, number
from ...errors import ConfigError, PurkinferError, where
from ..distributed import CLUSTER_KEYS

__all__ = ["JOB_KEYS", "SUBJECT_KEYS", "TOP_KEYS", "Job", "parse_cohort"]

TOP_KEYS = ("description", "recipe", "conductions", "seeds", "subjects", "jobs", "cluster")
SUBJECT_KEYS = ("subject", "name", "target", "recipe", "conductions", "seeds")
JOB_KEYS = ("subject", "conduction", "seed", "target", "recipe", "id")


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

        from ..recipes import load_recipe

        settings = repr(replace(load_recipe(self.recipe), stop={}, source=""))
        return {
            "subject": self.subject_spec,
            "subject_sha256": _digest(self.subject_spec),
            "recipe": self.recipe,
            "recipe_settings_sha256": hashlib.sha256(settings.encode()).hexdigest(),
            "conduction": self.conduction,
            "conduction_sha256": _digest(resources.resolve("conduction", self.conduction, "conduction")),
            "seed": int(self.seed),
            "target": self.target,
            "target_sha256": _digest(self.target),
        }

    def stop(self) -> dict:
        """The recipe's stop rule (a finished job with another rule is resumed and extended)."""
        from ..recipes import load_recipe

        return dict(load_recipe(self.recipe).stop)


def _digest(path) -> str | None:
    """SHA-256 of a file's bytes (None for names that are not files, e.g. ``synthetic:3``)."""
    if path is None or not is_file(path):
        return None
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _label(text: str) -> str:
    """A folder-safe label: runs of characters other than letters, digits, ``._-`` become ``-``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "job"


def _string(value, source, field_name) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where(source, field_name)}: expected a non-empty string, got {value!r}")
    return value


def _strings(value, source, field_name) -> list[str]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where(source, field_name)}: expected a non-empty list of names or paths, got {value!r}")
    return [_string(v, source, f"{field_name}[{k}]") for k, v in enumerate(value)]


def _seeds(value, source, field_name) -> list[int]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where(source, field_name)}: expected a non-empty list of seeds (integers >= 0), got {value!r}")
    return [number(v, source, f"{field_name}[{k}]", integer=True, low=0) for k, v in enumerate(value)]


def _subject_spec(spec: str, base: Path, source: str, field_name: str) -> tuple[str, str]:
    """(resolved spec, default label) of a subject spec; a missing subject is an error."""
    from ...subjects import read_subject_toml, subject_tomls

    if spec == "synthetic" or spec.startswith("synthetic:"):
        value = spec.partition(":")[2] or "1.2"
        try:
            ok = float(value) > 0 and math.isfinite(float(value))
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(
                f"{where(source, field_name)}: expected synthetic:SPACING with a "
                f"positive spacing in mm (e.g. synthetic:3), got {spec!r}"
            )
        return spec, _label(spec)
    path = (base / spec).expanduser()
    if is_file(path):
        if path.suffix != ".toml":
            raise ConfigError(
                f"{where(source, field_name)}: {path} is not a subject TOML "
                "(expected a .toml file, a data folder or a shipped name)"
            )
        name = read_subject_toml(path)["name"]
        return str(path.resolve()), _label(name)
    if is_dir(path):
        return str(path.resolve()), _label(path.name)
    shipped = subject_tomls()
    if spec in shipped:
        return spec, _label(spec)
    raise ConfigError(
        f"{where(source, field_name)}: subject {spec!r} not found: no file or "
        f"folder {path} and no shipped subject of that name (shipped: "
        f"{sorted(shipped)}; or synthetic:SPACING)"
    )


def _resource(kind: str, spec: str, base: Path, source: str, field_name: str) -> str:
    """A recipe or conduction spec: an absolute path (relative to the cohort folder) or a
    shipped name; anything else is an error naming the cohort source and the field."""
    path = (base / spec).expanduser()
    if is_file(path):
        return str(path.resolve())
    if spec in resources.shipped(kind):
        return spec
    what = "recipe" if kind == "recipes" else "conduction configuration"
    raise ConfigError(
        f"{where(source, field_name)}: {what} {spec!r} not found: no file {path} "
        f"and no shipped one of that name (shipped: {sorted(resources.shipped(kind))})"
    )


def _target(spec, base: Path, source: str, field_name: str) -> str | None:
    if spec is None:
        return None
    path = (base / _string(spec, source, field_name)).expanduser()
    if not is_file(path):
        raise ConfigError(f"{where(source, field_name)}: target ECG {path} not found")
    return str(path.resolve())


class _Resolver:
    """Resolves and validates recipes and conduction configurations once each."""

    def __init__(self, base: Path, source: str):
        self.base, self.source = base, source
        self.labels: dict[str, str] = {}

    def recipe(self, spec, field_name) -> str:
        from ..recipes import load_recipe

        resolved = _resource("recipes", _string(spec, self.source, field_name), self.base, self.source, field_name)
        if resolved not in self.labels:
            with self._named(field_name):  # the recipe's own error (its file and field) after the cohort's
                load_recipe(resolved)
            self.labels[resolved] = Path(resolved).stem
        return resolved

    def conduction(self, spec, field_name) -> tuple[str, str]:
        from ..recipes import load_conduction

        resolved = _resource("conduction", _string(spec, self.source, field_name), self.base, self.source, field_name)
        if resolved not in self.labels:
            with self._named(field_name):
                self.labels[resolved] = _label(load_conduction(resolved).name)
        return resolved, self.labels[resolved]

    @contextlib.contextmanager
    def _named(self, field_name):
        """An error of a file the cohort names, prefixed with the cohort's source and field (same type)."""
        try:
            yield
        except PurkinferError as exc:
            raise type(exc)(f"{where(self.source, field_name)}: {exc}") from None


def parse_cohort(data: dict, base: Path, source: str) -> dict:
    """Check a cohort's keys (a parsed cohort TOML, or the same dict) and expand its jobs.

    ``base``: the folder relative paths resolve against; ``source``: the name errors give (the
    TOML's path, or ``<dict>``). Unknown keys, missing subjects, recipes, conduction
    configurations or target files and duplicate job ids raise
    :class:`~purkinfer.errors.ConfigError` naming the source and the field. Returns the fields of
    a :class:`~.study.Cohort`: ``jobs`` (:class:`Job` list), ``cluster`` and ``description``.
    """
    if not isinstance(data, dict):
        raise ConfigError(
            f"{where(source, 'cohort')}: expected a table of the cohort's keys ({', '.join(TOP_KEYS)}), got {type(data).__name__}"
        )
    check_keys(data, TOP_KEYS, source)
    res = _Resolver(base, source)
    if "subjects" not in data and "jobs" not in data:
        raise ConfigError(f"{where(source, 'subjects')}: required key is missing (or give [[jobs]])")
    raw_subjects = data.get("subjects", [])
    if not isinstance(raw_subjects, list):
        raise ConfigError(
            f"{where(source, 'subjects')}: expected a list of subject specs or [[subjects]] tables, got {raw_subjects!r}"
        )
    default_recipe = data.get("recipe")
    default_conductions = data.get("conductions")
    default_seeds = data.get("seeds")
    subjects = OrderedDict()  # label -> settings
    for k, entry in enumerate(raw_subjects):
        f = f"subjects[{k}]"
        if isinstance(entry, str):
            entry = {"subject": entry}
        if not isinstance(entry, dict):
            raise ConfigError(f"{where(source, f)}: expected a subject spec or a table, got {entry!r}")
        check_keys(entry, SUBJECT_KEYS, source, prefix=f + ".", required=("subject",))
        spec, label = _subject_spec(_string(entry["subject"], source, f + ".subject"), base, source, f + ".subject")
        label = _label(_string(entry["name"], source, f + ".name")) if "name" in entry else label
        if label in subjects:
            raise ConfigError(
                f"{where(source, f + '.name')}: subject label {label!r} is used twice; give each [[subjects]] entry its own name"
            )
        subjects[label] = {
            "spec": spec,
            "target": _target(entry.get("target"), base, source, f + ".target"),
            "recipe": entry.get("recipe"),
            "conductions": entry.get("conductions"),
            "seeds": entry.get("seeds"),
            "field": f,
        }
    jobs = []
    if "jobs" in data:
        raw_jobs = data["jobs"]
        if not isinstance(raw_jobs, list) or not raw_jobs:
            raise ConfigError(f"{where(source, 'jobs')}: expected [[jobs]] tables")
        for k, entry in enumerate(raw_jobs):
            f = f"jobs[{k}]"
            if not isinstance(entry, dict):
                raise ConfigError(f"{where(source, f)}: expected a table, got {entry!r}")
            check_keys(entry, JOB_KEYS, source, prefix=f + ".", required=("subject", "conduction", "seed"))
            name = _string(entry["subject"], source, f + ".subject")
            if name in subjects:
                subj = subjects[name]
                spec, label = subj["spec"], name
            else:
                spec, label = _subject_spec(name, base, source, f + ".subject")
                subj = {"target": None, "recipe": None}
            recipe_spec = entry.get("recipe", subj["recipe"] or default_recipe)
            if recipe_spec is None:
                raise ConfigError(f"{where(source, f + '.recipe')}: no recipe (give one here or a top-level recipe = ...)")
            recipe = res.recipe(recipe_spec, f + ".recipe" if "recipe" in entry else "recipe")
            conduction, config = res.conduction(entry["conduction"], f + ".conduction")
            seed = number(entry["seed"], source, f + ".seed", integer=True, low=0)
            target = _target(entry["target"], base, source, f + ".target") if "target" in entry else subj["target"]
            job_id = _label(_string(entry["id"], source, f + ".id")) if "id" in entry else f"{label}-{config}-s{seed}"
            jobs.append((Job(job_id, label, spec, config, conduction, recipe, seed, target, source), f + ".id"))
    else:
        for label, subj in subjects.items():
            f = subj["field"]
            recipe_spec = subj["recipe"] if subj["recipe"] is not None else default_recipe
            if recipe_spec is None:
                raise ConfigError(f"{where(source, 'recipe')}: required key is missing (a recipe name or TOML for every job)")
            recipe = res.recipe(recipe_spec, f + ".recipe" if subj["recipe"] else "recipe")
            cond_field = f + ".conductions" if subj["conductions"] is not None else "conductions"
            conds = subj["conductions"] if subj["conductions"] is not None else default_conductions
            if conds is None:
                raise ConfigError(f'{where(source, "conductions")}: required key is missing (e.g. conductions = ["pk200"])')
            seeds_field = f + ".seeds" if subj["seeds"] is not None else "seeds"
            seeds = subj["seeds"] if subj["seeds"] is not None else default_seeds
            if seeds is None:
                raise ConfigError(f"{where(source, 'seeds')}: required key is missing (e.g. seeds = [1, 2, 3])")
            seeds = _seeds(seeds, source, seeds_field)
            for j, spec in enumerate(_strings(conds, source, cond_field)):
                conduction, config = res.conduction(spec, f"{cond_field}[{j}]")
                for seed in seeds:
                    jobs.append(
                        (
                            Job(
                                f"{label}-{config}-s{seed}",
                                label,
                                subj["spec"],
                                config,
                                conduction,
                                recipe,
                                seed,
                                subj["target"],
                                source,
                            ),
                            f,
                        )
                    )
    seen = {}
    for job, f in jobs:
        if job.id in seen:
            raise ConfigError(
                f"{where(source, f)}: job id {job.id!r} is used twice (also by "
                f"{seen[job.id]}); give the jobs distinct ids, subjects or seeds"
            )
        seen[job.id] = f
    cluster = data.get("cluster", {})
    if not isinstance(cluster, dict):
        raise ConfigError(f"{where(source, 'cluster')}: expected a table, got {cluster!r}")
    allowed = set(CLUSTER_KEYS["common"]) | set(CLUSTER_KEYS["slurm"]) | set(CLUSTER_KEYS["pbs"])
    check_keys(cluster, allowed, source, prefix="cluster.")
    return {"jobs": [j for j, _ in jobs], "cluster": dict(cluster), "description": str(data.get("description", ""))}
