"""`purkinfer info` on the shipped subjects: figures from the data sets' SOURCE.md."""

import json

import pytest

from purkinfer.cli import main
from purkinfer.subjects import data_root

DTI004 = data_root() / "camps-dti004-biv-clinical-ecg"


def info_json(capsys, *args):
    assert main(["info", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("spec", ["dti004", str(DTI004)])
def test_info_reports_dti004(capsys, spec):
    if not DTI004.is_dir():
        pytest.skip(f"DTI004 data not found at {DTI004}")
    info = info_json(capsys, spec)
    assert info["nodes"] == 36875
    assert info["lv_endocardium_nodes"] == 3204
    assert info["rv_endocardium_nodes"] == 3458
    assert info["ecg"] == {"leads": ["I", "II", "V1", "V2", "V3", "V4", "V5", "V6"], "samples": 89, "sampling_hz": 1000.0}
    assert info["electrodes"] == ["LA", "RA", "LL", "RL", "V1", "V2", "V3", "V4", "V5", "V6"]
    assert info["volume_ml"] == pytest.approx(107.0, rel=0.03)  # Camps et al.: 107 cm³
    assert info["tetrahedra"] == info["mesh"]["tetrahedra"] > 0
    assert info["mesh"]["nodes_used_fraction"] == 1.0


def test_info_on_an_unknown_subject_is_a_clear_error(capsys):
    assert main(["info", "no-such-subject"]) == 2
    err = capsys.readouterr().err
    assert "no-such-subject" in err and "unknown subject" in err


def test_info_text_output(capsys):
    if not DTI004.is_dir():
        pytest.skip(f"DTI004 data not found at {DTI004}")
    assert main(["info", "dti004"]) == 0
    out = capsys.readouterr().out
    assert "nodes: 36875" in out


def test_info_on_the_crtdemo_folder_uses_its_toml(capsys):
    folder = data_root() / "purkinje-learning-crtdemo-biv"
    if not folder.is_dir():
        pytest.skip(f"crtdemo data not found at {folder}")
    info = info_json(capsys, str(folder))
    assert info["name"] == "crtdemo" and info["source"].endswith("crtdemo.toml")
    # SOURCE.md: 4,569 nodes, 17,866 tets; .obj endocardia 441 and 817 vertices; 206 ECG samples
    assert (info["nodes"], info["tetrahedra"]) == (4569, 17866)
    assert (info["lv_endocardium_nodes"], info["rv_endocardium_nodes"]) == (441, 817)
    assert info["ecg"]["samples"] == 206 and len(info["ecg"]["leads"]) == 12
    assert info["mesh"] is None  # shipped tetrahedra, nothing generated
