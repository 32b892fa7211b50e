"""A wheel of the project installs into a fresh virtual environment and works from any folder:
shipped subjects, recipes and conduction TOMLs come with it as package data."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("wheel")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(base / "dist"), str(ROOT)], check=False, capture_output=True, text=True)
    if build.returncode != 0:
        pytest.fail(f"building the wheel failed:\n{build.stderr[-2000:]}")
    wheel = next((base / "dist").glob("purkinfer-*.whl"))
    env_dir = base / "venv"
    # the dependencies come from this interpreter's site-packages; purkinfer only from the wheel
    venv.create(env_dir, system_site_packages=True, with_pip=False)
    python = env_dir / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                    "-q", str(wheel)], check=True, capture_output=True)
    work = base / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return python, work, env


def _run(installed, *args):
    python, work, env = installed
    return subprocess.run([str(python), *args], check=False, cwd=work, env=env,
                          capture_output=True, text=True, timeout=600)


def test_the_wheel_is_what_runs(installed):
    python = installed[0]
    res = _run(installed, "-c", "import purkinfer, sys; print(purkinfer.__file__)")
    assert res.returncode == 0, res.stderr
    assert str(python.parents[1]) in res.stdout, f"imported a purkinfer outside the venv: {res.stdout}"


def test_installed_cli_and_shipped_files_from_another_folder(installed):
    python = installed[0]
    res = subprocess.run([str(python.parent / "purkinfer"), "info", "synthetic:4", "--json"],
                         check=False, cwd=installed[1], env=installed[2], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["nodes"] > 1000 and info["tetrahedra"] > 1000
    code = ("from purkinfer.pipeline import load_recipe, load_conduction; "
            "from purkinfer.subjects import subject_tomls; "
            "r = load_recipe('smc-abc'); c = load_conduction('pk400'); "
            "print(r.sampler, r.sampler_options['particles'], c.purkinje_speed, "
            "sorted(subject_tomls()))")
    res = _run(installed, "-c", code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[:3] == ["smc-abc", "512", "4.0"]
    assert "dti004" in res.stdout
