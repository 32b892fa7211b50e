"""report.html in a real browser: headless Chromium (swiftshader WebGL) driven by selenium opens the
report of a small run whose folder carries planted markup, waits for the 3D view, and checks that
no JavaScript error is logged, no planted code ran, the canvas is not blank, switching the field
changes the picture and the numbers shown equal summary.json's."""

from __future__ import annotations

import io
import json
import shutil
import time

import numpy as np
import pytest
from report_runs import demo_run, planted_copy

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
CHROMEDRIVER = shutil.which("chromedriver")
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")
pytestmark = [
    pytest.mark.skipif(
        not (CHROMIUM and CHROMEDRIVER), reason="chromium and chromedriver are not installed (.ci/system-packages installs them)"
    ),
]


@pytest.fixture(scope="module")
def browser():
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-gl=angle", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--window-size=1300,1000"):  # fmt: skip
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()  # ends chromium and chromedriver


def _wait(driver, script, timeout=120.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if driver.execute_script(script):
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for: {script}")


def _pixels(element):
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(element.screenshot_as_png)).convert("L"), dtype=float)


def test_the_report_renders_in_chromium(browser, tmp_path_factory, tiny_recipe):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    demo, _ = demo_run(tmp_path_factory, tiny_recipe)
    folder = planted_copy(demo, tmp_path_factory.mktemp("browser") / "planted")
    browser.get((folder / "report.html").as_uri())
    _wait(browser, "return document.body.getAttribute('data-ready') === '1' && !!document.querySelector('#heart3d canvas')")
    time.sleep(1.0)  # the first WebGL frame
    severe = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not severe, severe
    assert browser.execute_script("return window.__planted === undefined")  # no planted code ran
    assert "__planted" in browser.find_element(By.TAG_NAME, "h1").text  # it is shown as text
    heart = browser.find_element(By.ID, "heart3d")
    first = _pixels(heart)
    assert first.std() > 10.0, first.std()  # a drawn heart, not a blank canvas
    Select(browser.find_element(By.ID, "field")).select_by_value("lat_std")
    _wait(browser, "return document.getElementById('heart3d').getAttribute('data-field') === 'lat_std'")
    time.sleep(1.0)
    second = _pixels(heart)
    assert first.shape == second.shape and np.abs(first - second).mean() > 1.0
    summary = json.loads((folder / "summary.json").read_text())
    shown = browser.execute_script(
        "var out = {}; document.querySelectorAll('#summary tr').forEach(function(r){"
        " var td = r.querySelector('td'); out[r.getAttribute('data-key')] = [td.getAttribute('data-value'), td.textContent]; });"
        " return out;"
    )
    for key in ("best_pcc", "best_discrepancy", "simulations", "particles", "population_pcc_mean", "wall_time_s"):
        value, text = shown[key]
        assert float(value) == summary[key] and text == format(summary[key], ".6g"), key
    for name, v in summary["best_speeds"].items():
        assert float(shown[f"best_speeds.{name}"][0]) == v
    assert shown["subject"][1] == summary["subject"]  # the planted name, as plain text
