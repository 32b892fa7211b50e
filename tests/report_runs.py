"""The small run the report tests share (built once per session, whichever test module asks first):
``purkinfer demo`` with the tiny recipe on the 4 mm synthetic heart, started through the CLI so
its command is recorded."""

from __future__ import annotations

import shutil

_CACHE: dict = {}


def demo_run(tmp_path_factory, tiny_recipe):
    """(demo folder, recipe path) of a finished tiny demo, with ``report.html``."""
    if "demo" not in _CACHE:
        from purkinfer.cli import main

        root = tmp_path_factory.mktemp("report_run")
        recipe = root / "tiny.toml"
        recipe.write_text(tiny_recipe(24, extra="[demo]\nspacing_mm = 4.0\n"))
        out = root / "demo"
        assert main(["demo", "--recipe", str(recipe), "--out", str(out), "--progress", "off"]) == 0
        _CACHE["demo"] = (out, recipe)
    return _CACHE["demo"]


PLANTED = "<script>window.__planted = 1</script><img src=x onerror='window.__planted = 2'>"


def planted_copy(folder, dest):
    """A copy of run ``folder`` whose subject name, a summary field and its command carry
    :data:`PLANTED` markup; its report is rebuilt."""
    import json

    from purkinfer.pipeline.report import write_report

    shutil.copytree(folder, dest)
    summary = json.loads((dest / "summary.json").read_text())
    summary["subject"] = "synthetic" + PLANTED
    summary["description"] = PLANTED
    (dest / "summary.json").write_text(json.dumps(summary))
    cmd = json.loads((dest / "command.json").read_text())
    (dest / "command.json").write_text(json.dumps({"argv": cmd["argv"] + [PLANTED]}))
    from purkinfer.geometry.synthetic import synthetic_biventricle

    write_report(dest, subject=synthetic_biventricle(spacing_mm=4.0))
    return dest


def report_data(path):
    """The data a ``report.html`` embeds (the JSON the page draws from)."""
    import json
    import re

    text = path.read_text()
    m = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', text, re.DOTALL)
    return json.loads(m.group(1))
