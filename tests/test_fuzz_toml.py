"""Fuzzed TOML readers: recipe, conduction (and its rule table), full network, cohort and subject
TOMLs, each mutated from a valid document (structure and bytes). Every case ends in success or in
one PurkinferError naming the file and the field; an unknown key is never accepted silently."""

from __future__ import annotations

from pathlib import Path

import pytest
import tomllib
from fuzz_helpers import (
    ELECTRODES,
    PROFILES,
    corrupted_bytes,
    dump_toml,
    mutated,
    outcome,
    run_cases,
    tiny_box,
    write_vtx,
)
from hypothesis import strategies as st

from purkinfer.errors import PurkinferError

ROOT = Path(__file__).resolve().parents[1]


def _exists(doc, path) -> bool:
    node = doc
    for key in path:
        try:
            node = node[key]
        except (KeyError, IndexError, TypeError):
            return False
    return True


def toml_cases(valid: dict):
    """Structural mutations of ``valid`` (as TOML text) and byte corruptions of its valid text."""
    return st.one_of(
        mutated(valid).map(lambda m: ("doc", *m)),
        mutated(valid).map(lambda m: ("doc", *m)),
        corrupted_bytes(dump_toml(valid).encode()).map(lambda b: ("bytes", b, [])),
    )


def fuzz_toml(profile, tmp_path, name, valid, reader, free=lambda path: False, names=()):
    """Run the cases of :func:`toml_cases` through ``reader(path)``; ``free(path)``: the unknown
    key at ``path`` is allowed (a free-form table). Returns the number of cases."""
    path = tmp_path / f"{name}.toml"
    assert tomllib.loads(dump_toml(valid)) == valid  # the serialiser writes what it is given
    assert not isinstance(reader_on(path, dump_toml(valid).encode(), reader), PurkinferError)

    def check(case):
        kind, payload, mutations = case
        data = dump_toml(payload).encode() if kind == "doc" else payload
        result = reader_on(path, data, reader, names)
        if kind == "doc" and not isinstance(result, PurkinferError):
            silent = [p for k, p in mutations if k == "extra" and _exists(payload, p) and not free(p)]
            assert not silent, f"unknown key in table {silent[0][:-1]} accepted silently: {silent[0][-1]!r} in {payload}"

    return run_cases(profile, toml_cases(valid), check, name)


def reader_on(path: Path, data: bytes, reader, names=()):
    path.write_bytes(data)
    return outcome(lambda: reader(path), [path, *names])


# ---------------------------------------------------------------------------------- recipe
RECIPE = {
    "seed": 1,
    "sampler": {"name": "smc-abc", "particles": 8, "keep_fraction": 0.75, "max_mcmc_steps": 2},
    "stop": {"max_simulations": 30, "min_unique_fraction": 0.5, "max_time_s": 60.0},
    "prior": {
        "speeds": {"sheet": [0.25, 0.6], "endo_sparse": [0.7, 1.5], "endo_dense": [1.0, 1.9], "fibre": 0.65, "normal": 0.48},
        "orderings": ["endo_dense >= endo_sparse"],
        "roots": {"count_min": 3, "count_max": 9, "count_mean": 6.0, "count_std": 1.0},
        "electrodes": {"shift_mm": 20.0},
        "bundle_delay_ms": [0.0, 30.0],
    },
    "discrepancy": {"name": "paper-dtw"},
    "simulator": {"duration_ms": 150.0, "batch_size": 16},
    "conduction": {"default": "pk200"},
    "demo": {"spacing_mm": 4.0},
}


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_recipe(tmp_path, profile):
    from purkinfer.pipeline.recipes import Recipe

    assert fuzz_toml(profile, tmp_path, "recipe", RECIPE, Recipe.from_toml) > 100


# ---------------------------------------------------------------------------------- conduction
CONDUCTION = {
    "conduction": {
        "name": "pk200-lafb",
        "mode": "purkinje",
        "purkinje_speed": 2.0,
        "lv_spacing_mm": 15.0,
        "rv_spacing_mm": 25.0,
        "rules": "default",
        "block": "lafb",
        "block_delay_ms": 20.0,
    }
}


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_conduction(tmp_path, profile):
    from purkinfer.conduction import ConductionConfig

    assert fuzz_toml(profile, tmp_path, "conduction", CONDUCTION, ConductionConfig.from_toml) > 100


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_rule_table(tmp_path, profile):
    from purkinfer.conduction.rules import load_rules

    valid = tomllib.loads((ROOT / "models/conduction/rules/camps2024.toml").read_text())
    assert fuzz_toml(profile, tmp_path, "rules", valid, load_rules) > 100


# ---------------------------------------------------------------------------------- full network
FULL = tomllib.loads((ROOT / "models/conduction/full-network.toml").read_text())


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_full_network(tmp_path, profile):
    from purkinfer.conduction.full_config import FullNetworkConfig

    # other top-level tables are ignored by design (the [full_network] table may sit in a larger file)
    def free(path):
        return len(path) == 1

    assert fuzz_toml(profile, tmp_path, "full_network", FULL, FullNetworkConfig.from_toml, free) > 100


# ---------------------------------------------------------------------------------- cohort
@pytest.fixture
def cohort_folder(tmp_path):
    (tmp_path / "qrs.csv").write_text("time_ms,I\n0,0\n1,1\n")
    (tmp_path / "tiny.toml").write_text(
        dump_toml({"sampler": {"name": "smc-abc", "particles": 8}, "stop": {"max_simulations": 30}})
    )
    return tmp_path


COHORT = {
    "description": "fuzz",
    "recipe": "tiny.toml",
    "conductions": ["pk200", "simultaneous"],
    "seeds": [1, 2],
    "subjects": ["synthetic:4", {"subject": "synthetic:3", "name": "s3", "target": "qrs.csv", "seeds": [3], "recipe": "quick"}],
    "cluster": {"cores": 2, "memory": "4GB"},
}
COHORT_JOBS = {
    "recipe": "quick",
    "jobs": [
        {"subject": "synthetic:4", "conduction": "pk200", "seed": 1, "target": "qrs.csv", "id": "a"},
        {"subject": "synthetic:3", "conduction": "simultaneous", "seed": 2, "recipe": "tiny.toml"},
    ],
}


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("valid", [COHORT, COHORT_JOBS], ids=["subjects", "jobs"])
def test_fuzzed_cohort(cohort_folder, profile, valid):
    from purkinfer.pipeline.cohort import Cohort

    assert fuzz_toml(profile, cohort_folder, "cohort", valid, Cohort.from_toml, names=[cohort_folder]) > 100


# ---------------------------------------------------------------------------------- subject
@pytest.fixture
def vtk_folder(tmp_path):
    """A tiny VTU subject (12 nodes, 6 tetrahedra) with every field in the mesh."""
    import json

    import meshio

    nodes, tets, fields, lv, rv = tiny_box()
    meshio.write(tmp_path / "box.vtu", meshio.Mesh(nodes, [("tetra", tets)], point_data=fields), file_format="vtu", binary=False)
    write_vtx(tmp_path / "lv.vtx", lv)
    write_vtx(tmp_path / "rv.vtx", rv)
    (tmp_path / "electrodes.json").write_text(json.dumps(ELECTRODES))
    (tmp_path / "ecg.csv").write_text("t_ms,E1,V1\n0,0.0,0.1\n1,0.2,0.3\n2,0.1,0.0\n")
    return tmp_path


def subject_doc(folder):
    return {
        "name": "box",
        "description": "a tiny box",
        "format": "vtk",
        "data": str(folder),
        "units": "mm",
        "files": {"mesh": "box.vtu", "lv_endocardium": "lv.vtx", "rv_endocardium": "rv.vtx", "electrodes": "electrodes.json"},
        "mesh": {"join_tolerance_mm": 0.001},
        "ecg": {"file": "ecg.csv", "layout": "table", "time_column": "t_ms", "leads": ["I", "V1"], "rename": {"E1": "I"}},
    }


@pytest.mark.parametrize("profile", PROFILES)
def test_fuzzed_subject(vtk_folder, profile):
    from purkinfer.subjects import load_subject_toml

    def free(path):  # ecg.rename maps header names to leads: any key is a header name
        return tuple(path[:2]) == ("ecg", "rename")

    n = fuzz_toml(profile, vtk_folder, "subject", subject_doc(vtk_folder), load_subject_toml, free, names=[vtk_folder])
    assert n > 100
