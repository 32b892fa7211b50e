"""Counterexamples the reader fuzzing found, as plain tests (each was a traceback or a message
without the file or field before its fix), and a sample of bad files through ``purkinfer.cli.main``:
one ``purkinfer <cmd>: error:`` line on stderr and exit status 2."""

from __future__ import annotations

import json
import re

import pytest
from fuzz_helpers import check_message, dump_toml, write_vtx

from purkinfer.errors import PurkinferError

SPEEDS = {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05}


def _raises(call, names, match=None):
    with pytest.raises(PurkinferError, match=None if match is None else re.escape(match)) as err:
        call()
    check_message(err.value, names)
    return err.value


# ---------------------------------------------------------------------------------- recipes
@pytest.mark.parametrize(
    "patch, field",
    [
        ({"stop": 0}, "stop"),
        ({"stop": [{"max_simulations": 30}]}, "stop"),
        ({"sampler": False}, "sampler"),
        ({"discrepancy": [{"name": "paper-dtw"}]}, "discrepancy"),
        ({"prior": {"speeds": 5}}, "prior.speeds"),
        ({"prior": {"orderings": "endo_dense >= endo_sparse"}}, "prior.orderings"),
        ({"conduction": {"default": 5}}, "conduction.default"),
        ({"sampler": {"name": 7}}, "sampler.name"),
        ({"seed": 10**400}, "seed"),
    ],
)
def test_recipe_tables_of_the_wrong_type(tmp_path, patch, field):
    from purkinfer.pipeline.recipes import Recipe

    path = tmp_path / "r.toml"
    path.write_text(dump_toml({"sampler": {"name": "smc-abc", "particles": 8}, "stop": {"max_simulations": 30}, **patch}))
    _raises(lambda: Recipe.from_toml(path), [path], match=f"field '{field}'")


def test_a_sampler_option_error_names_the_recipe_file(tmp_path):
    from purkinfer.pipeline.recipes import Recipe

    path = tmp_path / "r.toml"
    path.write_text(dump_toml({"sampler": {"name": "smc-abc", "max_mcmc_steps": [2]}, "stop": {"max_simulations": 30}}))
    _raises(lambda: Recipe.from_toml(path), [path], match="max_mcmc_steps")


@pytest.mark.parametrize(
    "discrepancy, field",
    [
        ({"name": "paper-dtw", "Name": []}, "discrepancy.Name"),
        ({"name": "pcc", "gamma": 0.1}, "discrepancy.gamma"),
        ({"name": "paper-dtw", "weight": 2.0}, "discrepancy.weight"),
        ({"name": "sum", "terms": [{"name": "pcc", "weight": 1.0, "pda": "edge"}]}, "discrepancy.terms[0].pda"),
        ({"name": "sum", "terms": {"name": "pcc"}}, "discrepancy.terms"),
    ],
)
def test_recipe_discrepancy_options_it_does_not_take(tmp_path, discrepancy, field):
    from purkinfer.pipeline.recipes import Recipe

    path = tmp_path / "r.toml"
    path.write_text(dump_toml({"sampler": {"name": "smc-abc", "particles": 8}, "discrepancy": discrepancy}))
    _raises(lambda: Recipe.from_toml(path), [path], match=f"field '{field}'")


def test_recipe_discrepancy_options_it_takes_still_read(tmp_path):
    from purkinfer.pipeline.recipes import Recipe

    path = tmp_path / "r.toml"
    doc = {"name": "sum", "terms": [{"name": "pcc", "pad": "edge", "weight": 0.5}, {"name": "soft-dtw", "gamma": 0.1, "band": 4}]}
    path.write_text(dump_toml({"discrepancy": doc}))
    assert Recipe.from_toml(path).discrepancy == doc
    path.write_text(dump_toml({"discrepancy": {"name": "paper-dtw", "mesh_volume_ml": 150.0, "band": False}}))
    assert Recipe.from_toml(path).discrepancy["mesh_volume_ml"] == 150.0


# ---------------------------------------------------------------------------------- conduction
@pytest.mark.parametrize("rules", ["\x18\x9b\U00109506\x17", "nothere.toml", "", "MLo\x00"])
def test_conduction_rule_table_that_is_not_there_names_the_conduction_file(tmp_path, rules):
    from purkinfer.conduction import ConductionConfig

    path = tmp_path / "c.toml"
    path.write_text(dump_toml({"conduction": {"name": "x", "purkinje_speed": 2.0, "rules": rules}}))
    _raises(lambda: ConductionConfig.from_toml(path), [path], match="field 'rules'")


@pytest.mark.parametrize("text", ["root:x:0:0:root:/root:/bin/bash\n", "[[rules]]\nname = 3\n"])
def test_conduction_rule_table_that_is_no_rule_table_names_both_files(tmp_path, text):
    from purkinfer.conduction import ConductionConfig

    (tmp_path / "passwd").write_text(text)
    path = tmp_path / "c.toml"
    path.write_text(dump_toml({"conduction": {"name": "x", "purkinje_speed": 2.0, "rules": "passwd"}}))
    err = _raises(lambda: ConductionConfig.from_toml(path), [path], match="field 'rules'")
    assert str(tmp_path / "passwd") in str(err)


@pytest.mark.parametrize("name", [["pk"], 5, ""])
def test_conduction_name_must_be_a_string(tmp_path, name):
    from purkinfer.conduction import ConductionConfig

    path = tmp_path / "c.toml"
    path.write_text(dump_toml({"conduction": {"name": name, "purkinje_speed": 2.0}}))
    _raises(lambda: ConductionConfig.from_toml(path), [path], match="field 'name'")


def test_read_toml_of_a_name_with_a_nul_byte(tmp_path):
    from purkinfer.config import read_toml

    _raises(lambda: read_toml(tmp_path / "a\x00b.toml", "recipe"), ["a\x00b.toml", "a\\x00b.toml"], match="cannot read")


# ---------------------------------------------------------------------------------- cohort, subject
@pytest.mark.parametrize("key", ["recipe", "conductions"])
def test_cohort_naming_a_file_that_is_no_recipe_or_conduction_names_the_cohort(tmp_path, key):
    from purkinfer.pipeline.cohort import Cohort

    (tmp_path / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    doc = {"recipe": "quick", "conductions": ["pk200"], "seeds": [1], "subjects": ["synthetic:4"]}
    doc[key] = "passwd" if key == "recipe" else ["passwd"]
    path = tmp_path / "c.toml"
    path.write_text(dump_toml(doc))
    err = _raises(lambda: Cohort.from_toml(path), [path], match=f"field '{key}")
    assert str(tmp_path / "passwd") in str(err) and "not valid TOML" in str(err)


def _subject(tmp_path, data):
    path = tmp_path / "s.toml"
    files = {"mesh": "m.vtu", "lv_endocardium": "lv.vtx", "rv_endocardium": "rv.vtx", "electrodes": "e.json"}
    path.write_text(dump_toml({"name": "s", "format": "vtk", "data": data, "units": "mm", "files": files}))
    return path


@pytest.mark.parametrize("data", ["", "  "])
def test_subject_with_an_empty_data_folder(tmp_path, data):
    from purkinfer.subjects import load_subject_toml

    path = _subject(tmp_path, data)
    _raises(lambda: load_subject_toml(path), [path], match="field 'data'")


def test_subject_data_folder_with_a_line_break_stays_on_one_line(tmp_path):
    from purkinfer.subjects import load_subject_toml

    path = _subject(tmp_path, "_a\nu\u2028")
    err = _raises(lambda: load_subject_toml(path), [path], match="not found")
    assert "_a\\nu\\u2028" in str(err)


# ---------------------------------------------------------------------------------- TOML in general
def test_a_name_too_long_for_the_file_system_is_a_not_found_error(tmp_path):
    from purkinfer.pipeline.cohort import Cohort
    from purkinfer.pipeline.recipes import load_recipe
    from purkinfer.subjects import load_subject

    path = tmp_path / "c.toml"
    path.write_text(dump_toml({"recipe": "quick", "conductions": ["pk200"], "seeds": [1], "subjects": ["a" * 5000]}))
    _raises(lambda: Cohort.from_toml(path), [path], match="not found")
    long = str(tmp_path / ("b" * 5000 + ".toml"))
    with pytest.raises(PurkinferError, match="no such file"):
        load_recipe(long)
    with pytest.raises(PurkinferError, match="unknown subject"):
        load_subject(long)


def test_control_characters_in_a_key_stay_on_one_line(tmp_path):
    from purkinfer.conduction import ConductionConfig

    path = tmp_path / "c.toml"
    path.write_text(dump_toml({"conduction": {"name": "x", "purkinje_speed": 2.0, "bad\r\nkey\u2028": 1}}))
    err = _raises(lambda: ConductionConfig.from_toml(path), [path])
    assert "bad\\r\\nkey\\u2028" in str(err)


def test_rule_table_via_and_yields_to_must_be_arrays(tmp_path):
    from purkinfer.conduction.rules import load_rules

    rule = {"name": "r", "ventricle": "lv", "region": {"ab": [0.0, 1.0]}}
    for patch, field in (
        ({"via": False}, "rules[0].via"),
        ({"yields_to": "x"}, "rules[0].yields_to"),
        ({"name": 3}, "rules[0].name"),
    ):
        path = tmp_path / "rules.toml"
        path.write_text(dump_toml({"rules": [{**rule, **patch}]}))
        _raises(lambda p=path: load_rules(p), [path], match=f"field '{field}'")


@pytest.mark.parametrize("key", ["n_active", "dense_spacing_mm", "active_branch_length_mm"])
def test_full_network_integer_too_large_for_a_float(tmp_path, key):
    from purkinfer.conduction.full_config import FullNetworkConfig

    path = tmp_path / "f.toml"
    path.write_text(f"[full_network]\n{key} = {10**400}\n")
    _raises(lambda: FullNetworkConfig.from_toml(path), [path], match=f"field '{key}'")


# ---------------------------------------------------------------------------------- activation JSON
@pytest.mark.parametrize(
    "doc, field",
    [
        ({"speeds": {**SPEEDS, "fibre": 10**400}, "roots": [{"node": 1, "time": 0}]}, "speeds.fibre"),
        ({"speeds": SPEEDS, "roots": [{"node": 10**30, "time": 0}]}, "roots[0].node"),
        ({"speeds": SPEEDS, "roots": [{"node": 1, "time": 10**400}]}, "roots[0].time"),
        (
            {"speeds": SPEEDS, "roots": [{"node": 1, "time": 0}], "electrodes": {"electrode_dx_mm": 10**400}},
            "electrodes.electrode_dx_mm",
        ),
    ],
)
def test_activation_numbers_beyond_float_and_int64(tmp_path, doc, field):
    from purkinfer.forward.activation import Activation

    path = tmp_path / "a.json"
    path.write_text(json.dumps(doc))
    _raises(lambda: Activation.read(path), [path], match=f"field '{field}'")


@pytest.mark.parametrize("data", [b"", b"\xff\xfe{\x00", b"[" * 100000])
def test_activation_file_that_is_not_json(tmp_path, data):
    from purkinfer.forward.activation import Activation

    path = tmp_path / "a.json"
    path.write_bytes(data)
    _raises(lambda: Activation.read(path), [path])


# ---------------------------------------------------------------------------------- ECG CSV
@pytest.mark.parametrize(
    "data", ["time_ms,I\n0,0.1\n1,0.2\n".encode("utf-16"), "\u00e9time_ms,I\n0,1\n1,2\n".encode("latin-1"), b"t_ms,I\n0,\x00\n"]
)
def test_ecg_csv_in_another_encoding(tmp_path, data):
    from purkinfer.signals.readers import read_ecg_record, read_ecg_table

    path = tmp_path / "ecg.csv"
    path.write_bytes(data)
    _raises(lambda: read_ecg_table(path, "time_ms"), [path])
    _raises(lambda: read_ecg_record(path), [path])


def test_ecg_csv_with_a_utf8_bom_reads(tmp_path):
    from purkinfer.signals.readers import read_ecg_record

    path = tmp_path / "ecg.csv"
    path.write_bytes(b"\xef\xbb\xbftime_ms,I\n0,0.1\n1,0.2\n2,0.3\n")
    assert read_ecg_record(path).leads == ("I",)


# ---------------------------------------------------------------------------------- openCARP, vtx
@pytest.mark.parametrize(
    "name, text, field",
    [
        ("m.lon", "", "lon"),
        ("m.elem", "0\n", "elem"),
        ("m.elem", "1\nTt 0 1 2 -5\n", "elem"),
        ("m.elem", f"1\nTt 0 1 2 3 {2**64}\n", "elem"),
        ("m.vtx", f"1\nintra\n{10**20}\n", "vtx"),
    ],
)
def test_opencarp_files_with_empty_or_out_of_range_content(tmp_path, name, text, field):
    from purkinfer.geometry.loaders_common import read_vtx
    from purkinfer.geometry.loaders_opencarp import read_elem, read_lon

    path = tmp_path / name
    path.write_text(text)
    reader = {"lon": lambda p: read_lon(p, 1), "elem": read_elem, "vtx": read_vtx}[field]
    _raises(lambda: reader(path), [path], match=f"field '{field}'")


# ---------------------------------------------------------------------------------- through the CLI
def _cli(argv, capsys):
    from purkinfer.cli import main

    code = main(argv)
    err = capsys.readouterr().err
    return code, err


def _one_error_line(code, err, command, names):
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"purkinfer {command}: error: "), err
    assert any(str(n) in lines[0] for n in names) and "field '" in lines[0], err


@pytest.mark.parametrize(
    "text",
    [
        'name = "x"\nformat = "vtk"\ndata = "."\nunits = "furlong"\n',
        'name = "x"\nformat = 5\n',
        'name = "x"\nformat = "vtk"\ndata = "."\nunits = "mm"\nextra = 1\n',
        "name = \x00\n",
    ],
)
def test_cli_info_bad_subject_toml(tmp_path, capsys, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    _one_error_line(*_cli(["info", str(path)], capsys), "info", [path])


def test_cli_info_subject_toml_in_utf16(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_bytes('name = "x"\n'.encode("utf-16"))
    _one_error_line(*_cli(["info", str(path)], capsys), "info", [path])


@pytest.mark.parametrize(
    "doc",
    [
        {"speeds": {**SPEEDS, "fibre": float("nan")}, "roots": [{"node": 0, "time": 0.0}]},
        {"speeds": SPEEDS, "roots": [{"node": 10**30, "time": 0.0}]},
        {"speeds": SPEEDS, "roots": [{"node": 0, "time": 0.0}], "extra": 1},
    ],
)
def test_cli_simulate_bad_params(tmp_path, capsys, doc):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(doc))
    _one_error_line(
        *_cli(["simulate", "synthetic:4", "--params", str(path), "--out", str(tmp_path / "o")], capsys), "simulate", [path]
    )


def test_cli_prepare_ecg_latin1_csv(tmp_path, capsys):
    path = tmp_path / "raw.csv"
    path.write_bytes("time_ms,I\u00e9\n0,1\n".encode("latin-1"))
    _one_error_line(*_cli(["prepare-ecg", str(path), "--out", str(tmp_path / "q.csv")], capsys), "prepare-ecg", [path])


def test_cli_cohort_bad_toml(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text(dump_toml({"recipe": "quick", "conductions": ["pk200"], "seeds": [-1], "subjects": ["synthetic:4"]}))
    _one_error_line(*_cli(["cohort", str(path), "--out", str(tmp_path / "o")], capsys), "cohort", [path])


def test_cli_cohort_recipe_that_is_no_recipe(tmp_path, capsys):
    (tmp_path / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    path = tmp_path / "c.toml"
    path.write_text(dump_toml({"recipe": "passwd", "conductions": ["pk200"], "seeds": [1], "subjects": ["synthetic:4"]}))
    code, err = _cli(["cohort", str(path), "--out", str(tmp_path / "o")], capsys)
    _one_error_line(code, err, "cohort", [path])
    assert str(tmp_path / "passwd") in err


def test_cli_info_subject_with_an_empty_data_folder(tmp_path, capsys):
    path = _subject(tmp_path, "")
    _one_error_line(*_cli(["info", str(path)], capsys), "info", [path])


def test_cli_purkinje_roots_with_a_huge_node(tmp_path, capsys):
    path = tmp_path / "roots.json"
    path.write_text(json.dumps({"roots": [{"node": 2**70, "time": 0.0}]}))
    write_vtx(tmp_path / "unused.vtx", [0])
    code, err = _cli(["purkinje", "synthetic:4", "--roots", str(path), "--out", str(tmp_path / "o")], capsys)
    _one_error_line(code, err, "purkinje", [path])


@pytest.mark.parametrize("text", ["0", "0\n", "0\nintra\n"])
def test_empty_vtx(tmp_path, text):
    """An empty node list reads as no nodes (the thorough fuzz run's lv.vtx case ``b'0'``); the heart
    refuses it as an endocardium, naming the field."""
    import numpy as np

    from purkinfer.geometry.heart import Heart
    from purkinfer.geometry.loaders_common import read_vtx
    from purkinfer.geometry.synthetic import synthetic_biventricle

    path = tmp_path / "lv.vtx"
    path.write_text(text)
    idx = read_vtx(path, 12)
    assert idx.dtype == np.int64 and idx.size == 0
    heart = synthetic_biventricle(spacing_mm=4.0)
    mask = np.zeros(heart.n_nodes, bool)
    mask[idx] = True
    with pytest.raises(PurkinferError, match="field 'lv_endocardium': mask is empty"):
        heart.replace(lv_endocardium=mask)
    assert isinstance(heart, Heart)


@pytest.mark.parametrize("text", ["", "\n\n"])
def test_empty_ecg_rows_file(tmp_path, text):
    import warnings

    from purkinfer.signals.readers import read_ecg_rows

    path = tmp_path / "rows.csv"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _raises(lambda: read_ecg_rows(path, ["I"], 1000.0), [path], match="empty file")
