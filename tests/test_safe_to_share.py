"""Safe to share: opening or resuming a received run folder runs no code from it. A checkpoint that
carries a pickled object (here one whose unpickling would create a marker file) is refused with one
clear error, for the inference and the monodomain checkpoints alike; subject names and descriptions
with markup and shell metacharacters are written verbatim, as text."""

from __future__ import annotations

import builtins
import json

import pytest
import torch
from fuzz_helpers import ELECTRODES, dump_toml, tiny_box, write_vtx

from purkinfer.errors import ConfigError, InputFileError, PurkinferError


class Planted:
    """Unpickling this object opens (creates) ``marker``: code run by merely loading a file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.open, (self.marker, "w"))


def plant(path, marker, payload: dict) -> None:
    torch.save({**payload, "extra": Planted(marker)}, path)


def test_the_planted_payload_is_live(tmp_path):
    """The control: loading the planted file the unsafe way does create the marker."""
    marker = tmp_path / "marker"
    plant(tmp_path / "evil.pt", marker, {"format": "x"})
    torch.load(tmp_path / "evil.pt", weights_only=False)
    assert marker.exists()


def test_inference_resume_refuses_a_planted_checkpoint(tmp_path):
    from test_infer_checkpoint import line_problem

    from purkinfer.infer import make_sampler, run
    from purkinfer.infer.checkpoint import FORMAT

    ckpt, marker = tmp_path / "checkpoint.pt", tmp_path / "marker"
    plant(ckpt, marker, {"format": FORMAT, "identity": {}})
    with pytest.raises(InputFileError, match="refused") as err:
        run(
            line_problem()[0],
            make_sampler("smc-abc", {"particles": 20, "stop": {"max_iterations": 1}}),
            seed=1,
            checkpoint=ckpt,
            resume=True,
            progress="off",
        )
    assert str(ckpt) in str(err.value) and "\n" not in str(err.value)
    assert not marker.exists()


def test_monodomain_resume_refuses_a_planted_checkpoint(tmp_path):
    from test_monodomain_checkpoint import _solver

    from purkinfer.monodomain.timeloop import CHECKPOINT_FORMAT

    ckpt, marker = tmp_path / "run.ckpt", tmp_path / "marker"
    plant(ckpt, marker, {"format": CHECKPOINT_FORMAT, "signature": {}})
    with pytest.raises(ConfigError, match="refused") as err:
        _solver().run(5.0, checkpoint=ckpt)
    assert str(ckpt) in str(err.value) and "\n" not in str(err.value)
    assert not marker.exists()
    assert ckpt.exists()  # left for the user to inspect or delete, not overwritten


def test_monodomain_checkpoint_is_plain_data(tmp_path, monkeypatch):
    """What a monodomain run writes loads with weights_only=True (tensors and plain values only)."""
    from test_monodomain_checkpoint import Interrupted, _solver, interrupt_after

    from purkinfer.monodomain import timeloop

    ckpt = tmp_path / "run.ckpt"
    interrupt_after(monkeypatch, timeloop, 1)
    with pytest.raises(Interrupted):
        _solver().run(5.0, vm_every=1.0, checkpoint=ckpt, checkpoint_every_s=0.0)
    data = torch.load(ckpt, weights_only=True)  # raises UnpicklingError on any pickled object
    assert data["format"] == timeloop.CHECKPOINT_FORMAT and isinstance(data["state"], torch.Tensor)
    assert data["frames"] and all(set(f) == {"__numpy__"} and isinstance(f["__numpy__"], torch.Tensor) for f in data["frames"])


# ---------------------------------------------------------------------------------- names as text
EVIL = "<script>alert(\"x\")</script> $(touch {tmp}/pwned-dollar); `touch {tmp}/pwned-tick` | rm -rf ~ && echo 'q' $HOME %s {{}}"


@pytest.fixture
def evil_subject(tmp_path):
    import meshio

    nodes, tets, fields, lv, rv = tiny_box()
    meshio.write(tmp_path / "box.vtu", meshio.Mesh(nodes, [("tetra", tets)], point_data=fields), file_format="vtu")
    write_vtx(tmp_path / "lv.vtx", lv)
    write_vtx(tmp_path / "rv.vtx", rv)
    (tmp_path / "electrodes.json").write_text(json.dumps(ELECTRODES))
    name = EVIL.format(tmp=tmp_path)
    doc = {
        "name": name,
        "description": "desc " + name,
        "format": "vtk",
        "data": str(tmp_path),
        "units": "mm",
        "files": {"mesh": "box.vtu", "lv_endocardium": "lv.vtx", "rv_endocardium": "rv.vtx", "electrodes": "electrodes.json"},
    }
    (tmp_path / "evil.toml").write_text(dump_toml(doc))
    return tmp_path, name


def test_subject_name_with_markup_and_shell_text_is_written_verbatim(evil_subject, capsys, monkeypatch):
    from purkinfer.cli import main

    folder, name = evil_subject
    monkeypatch.chdir(folder)
    assert main(["info", str(folder / "evil.toml"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["name"] == name
    params = folder / "params.json"
    params.write_text(
        json.dumps(
            {
                "speeds": {"fibre": 0.6, "sheet": 0.4, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0},
                "roots": [{"node": 0, "time": 0.0}],
            }
        )
    )
    code = main(
        [
            "simulate",
            str(folder / "evil.toml"),
            "--params",
            str(params),
            "--out",
            str(folder / "out"),
            "--duration-ms",
            "20",
            "--backend",
            "torch",
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    summary = json.loads((folder / "out" / "summary.json").read_text())
    assert summary["subject"] == name
    assert not list(folder.glob("pwned*"))  # nothing of the name ran in a shell


def test_a_subject_toml_error_names_markup_verbatim(tmp_path, capsys):
    """A bad value with markup comes back in the error line as text (repr), on one line."""
    from purkinfer.cli import main

    (tmp_path / "bad.toml").write_text(dump_toml({"name": "x", "format": "<script>\n</script>", "data": ".", "units": "mm"}))
    assert main(["info", str(tmp_path / "bad.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("purkinfer info: error: ") and "'<script>\\n</script>'" in err
    assert isinstance(ConfigError("x"), PurkinferError)
