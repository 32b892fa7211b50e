"""Subject TOMLs: every shipped one validates and loads; schema errors name the TOML and the key."""

import importlib.util

import pytest

from purkinfer.errors import ConfigError, GeometryError, InputFileError, UnitError
from purkinfer.subjects import (
    DATA_ROOT_ENV,
    FORMATS,
    data_root,
    load_subject,
    read_subject_toml,
    subject_tomls,
)

SHIPPED = subject_tomls()
HAVE_COORDINATES = importlib.util.find_spec("purkinfer.geometry.coordinates") is not None


def test_the_two_required_subjects_are_shipped():
    assert {"dti004", "crtdemo"} <= set(SHIPPED)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_toml_validates(name):
    cfg = read_subject_toml(SHIPPED[name])
    assert cfg["name"] == name and cfg["format"] in FORMATS


def _load_cases():
    """Subjects whose loading meshes a surface (tens of seconds) run with the slow tests."""
    cases = []
    for name in sorted(SHIPPED):
        slow = read_subject_toml(SHIPPED[name])["format"] == "surfaces"
        cases.append(pytest.param(name, marks=pytest.mark.slow) if slow else name)
    return cases


@pytest.mark.parametrize("name", _load_cases())
def test_shipped_toml_loads(name):
    cfg = read_subject_toml(SHIPPED[name])
    folder = data_root() / cfg["data"]
    if not folder.is_dir():
        pytest.skip(f"data for {name} not found at {folder}")
    try:
        subject = load_subject(name)
    except GeometryError as exc:
        if not HAVE_COORDINATES and "coordinates" in str(exc):
            pytest.skip(f"{name} needs purkinfer.geometry.coordinates, not available yet: {exc}")
        raise
    assert subject.name == name
    assert subject.heart.n_nodes > 0 and subject.heart.n_tetrahedra > 0
    if "ecg" in cfg:
        assert subject.ecg is not None and subject.ecg.samples > 1


GOOD = """
name = "x"
format = "camps-csv"
data = "camps-dti004-biv-clinical-ecg"
units = "cm"
"""


@pytest.mark.parametrize(
    "text, key, error",
    [
        (GOOD.replace('format = "camps-csv"', 'format = "stl"'), "format", ConfigError),
        (GOOD.replace('name = "x"\n', ""), "name", ConfigError),
        (GOOD + "colour = 1\n", "colour", ConfigError),
        (GOOD.replace('units = "cm"', "units = 10"), "units", ConfigError),
        (GOOD.replace('units = "cm"', 'units = "furlong"'), "units", UnitError),
        (GOOD + "[files]\nindex_base = true\n", "files.index_base", ConfigError),
        (GOOD + "[files]\nsurface = 'a.vtp'\n", "files.surface", ConfigError),
        (GOOD + "[ecg]\nfile = 'e.csv'\nlayout = 'columns'\n", "ecg.layout", ConfigError),
        (GOOD + "[ecg]\nfile = 'e.csv'\nlayout = 'rows'\nleads = ['I']\n", "ecg.sampling_hz", ConfigError),
        (GOOD + "[ecg]\nfile = 'e.csv'\nlayout = 'table'\n", "ecg.time_column", ConfigError),
        (GOOD + "[mesh]\nradius_factor = 'big'\n", "mesh.radius_factor", ConfigError),
        (GOOD + "[mesh]\nmax_size = 2.0\n", "mesh.max_size", ConfigError),
        (GOOD + "[files]\nelectrode_order = ['LA', 2]\n", "files.electrode_order", ConfigError),
        (GOOD + "[ecg]\nfile = 'e.csv'\nlayout = 'rows'\nleads = [1]\nsampling_hz = 1000\n", "ecg.leads", ConfigError),
        (
            GOOD.replace("camps-csv", "surfaces") + "[files]\nsurface = 's.vtp'\nlabels = { lv_endocardium = 'three' }\n",
            "files.labels",
            ConfigError,
        ),
    ],
)
def test_schema_errors_name_the_toml_and_key(tmp_path, text, key, error):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(error) as info:
        read_subject_toml(path)
    message = str(info.value)
    assert str(path) in message and f"'{key}'" in message


def test_invalid_toml_syntax(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("name = \n")
    with pytest.raises(ConfigError, match="broken.toml: field 'subject': not valid TOML"):
        read_subject_toml(path)


def test_missing_data_folder_names_the_root_and_variable(tmp_path, monkeypatch):
    monkeypatch.setenv(DATA_ROOT_ENV, str(tmp_path / "nowhere"))
    path = tmp_path / "s.toml"
    path.write_text(GOOD)
    with pytest.raises(InputFileError) as info:
        load_subject(str(path))
    message = str(info.value)
    assert "s.toml: field 'data'" in message and "nowhere" in message and DATA_ROOT_ENV in message


def test_unrecognised_folder_and_unknown_name(tmp_path):
    with pytest.raises(InputFileError, match="no loader recognises this folder"):
        load_subject(str(tmp_path))
    with pytest.raises(ConfigError, match="unknown subject"):
        load_subject("not-a-subject")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(ConfigError, match="not a subject TOML"):
        load_subject(str(tmp_path / "notes.txt"))


def test_data_root_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(DATA_ROOT_ENV, str(tmp_path))
    assert data_root() == tmp_path
