"""A wheel of the project installs into a fresh virtual environment and works from any folder:
shipped subjects, recipes and conduction TOMLs come with it as package data.

The fresh environment takes its dependencies from the interpreter running the tests, whichever
kind it is (a system or pyenv prefix, a virtual environment, a conda-like prefix): a ``.pth``
file adds that interpreter's site-packages. ``venv``'s ``system_site_packages`` would give the
*base* interpreter's instead, which inside a virtual environment lacks what was installed there."""

from __future__ import annotations

import importlib.util
import json
import os
import site
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("wheel")
    # without setuptools here (Python >= 3.12 virtual environments) pip builds in isolation
    isolation = [] if importlib.util.find_spec("setuptools") is None else ["--no-build-isolation"]
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", *isolation, "-q", "-w", str(base / "dist"), str(ROOT)],
        check=False,
        capture_output=True,
        text=True,
    )
    if build.returncode != 0:
        pytest.fail(f"building the wheel failed:\n{build.stderr[-2000:]}")
    wheel = next((base / "dist").glob("purkinfer-*.whl"))
    env_dir = base / "venv"
    venv.create(env_dir, system_site_packages=False, with_pip=False)
    python = env_dir / "bin" / "python"
    # the dependencies come from this interpreter's site-packages; purkinfer only from the wheel
    _see_site_packages(python, running_site_packages())
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q", str(wheel)],
        check=True,
        capture_output=True,
    )
    work = base / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return python, work, env


def running_site_packages() -> list[str]:
    """The site-packages folders of the interpreter running the tests (its prefix's, a virtual
    environment's own, the base's when that environment includes them, the user's when enabled)."""
    paths = [*site.getsitepackages(), sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    if site.ENABLE_USER_SITE:
        paths.append(site.getusersitepackages())
    return list(dict.fromkeys(p for p in paths if os.path.isdir(p)))


def _see_site_packages(python: Path, folders: list[str]) -> None:
    """Add ``folders`` to the environment of ``python`` after its own site-packages, as site
    folders (their ``.pth`` files are processed, as in the interpreter they come from)."""
    own = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    lines = "".join(f"import site; site.addsitedir({folder!r})\n" for folder in folders)
    (Path(own) / "_purkinfer_test_dependencies.pth").write_text(lines)


def _run(installed, *args):
    python, work, env = installed
    return subprocess.run([str(python), *args], check=False, cwd=work, env=env, capture_output=True, text=True, timeout=600)


def test_the_wheel_is_what_runs(installed):
    python = installed[0]
    res = _run(installed, "-c", "import purkinfer, sys; print(purkinfer.__file__)")
    assert res.returncode == 0, res.stderr
    assert str(python.parents[1]) in res.stdout, f"imported a purkinfer outside the venv: {res.stdout}"


def test_the_dependencies_are_the_running_interpreters(installed):
    res = _run(installed, "-c", "import torch; print(torch.__file__)")
    assert res.returncode == 0, res.stderr
    assert any(res.stdout.startswith(folder) for folder in running_site_packages()), res.stdout


def test_installed_cli_and_shipped_files_from_another_folder(installed):
    python = installed[0]
    res = subprocess.run(
        [str(python.parent / "purkinfer"), "info", "synthetic:4", "--json"],
        check=False,
        cwd=installed[1],
        env=installed[2],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["nodes"] > 1000 and info["tetrahedra"] > 1000
    code = (
        "from purkinfer.pipeline import load_recipe, load_conduction; "
        "from purkinfer.subjects import subject_tomls; "
        "r = load_recipe('smc-abc'); c = load_conduction('pk400'); "
        "print(r.sampler, r.sampler_options['particles'], c.purkinje_speed, "
        "sorted(subject_tomls()))"
    )
    res = _run(installed, "-c", code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split()[:3] == ["smc-abc", "512", "4.0"]
    assert "dti004" in res.stdout
