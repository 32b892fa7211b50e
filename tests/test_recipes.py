"""Every inference recipe under inference/ loads, validates and builds its sampler and
discrepancy; malformed recipes fail with a message naming the file and field."""

from pathlib import Path

import numpy as np
import pytest

from purkinfer.discrepancy import make_discrepancy
from purkinfer.errors import ConfigError
from purkinfer.pipeline import load_conduction
from purkinfer.pipeline.recipes import Recipe
from purkinfer.signals import ECG

RECIPES = sorted((Path(__file__).resolve().parents[1] / "inference").glob("*.toml"))


def test_recipes_exist():
    names = {p.stem for p in RECIPES}
    assert {"smc-abc", "quick", "rejection", "abc-pmc", "smc-mala", "lbbb", "electrodes"} <= names


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.stem)
def test_recipe_validates_and_builds(path):
    recipe = Recipe.from_toml(path)
    sampler = recipe.make_sampler()
    assert sampler.name == recipe.sampler
    t = np.linspace(0, 1, 60)
    target = ECG(np.stack([np.sin(6 * t + k) for k in range(8)]), ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6"))
    make_discrepancy(dict(recipe.discrepancy), target)
    conduction = load_conduction(None, recipe)
    assert conduction.name == recipe.conduction
    if path.stem == "lbbb":  # wide QRS: every myocardial speed inferred, window from the target
        assert set(recipe.inferred) == {"fibre", "sheet", "normal", "endo_dense", "endo_sparse"}
        assert "duration_ms" not in recipe.simulator and conduction.block == "lbbb"
        return
    # the paper's parameter space (seed paper §2.5), mm/ms
    assert recipe.speeds["fibre"] == 0.65 and recipe.speeds["normal"] == 0.48
    assert recipe.speeds["sheet"] == (0.25, 0.60)
    assert recipe.speeds["endo_sparse"] == (0.70, 1.50)
    assert recipe.speeds["endo_dense"] == (1.00, 1.90)
    assert (recipe.roots["count_min"], recipe.roots["count_max"]) == (3, 9)
    if path.stem == "electrodes":  # a rigid shift and rotation of V1-V6 inferred beside the speeds
        assert recipe.electrodes["electrode_dx_mm"] == (-20.0, 20.0)
        assert recipe.electrodes["electrode_rz_deg"] == (-5.0, 5.0)


def test_paper_recipe_settings():
    recipe = Recipe.from_toml(next(p for p in RECIPES if p.stem == "smc-abc"))
    assert recipe.sampler_options["particles"] == 512
    assert recipe.sampler_options["keep_fraction"] == 0.875
    assert recipe.sampler_options["max_mcmc_steps"] == 100
    assert recipe.stop["min_unique_fraction"] == 0.5


@pytest.mark.parametrize(
    "text,field",
    [
        ('[sampler]\nname = "smc-abc"\nparticls = 10\n[stop]\nmax_iterations = 1\n', "sampler"),
        ('[sampler]\nname = "nope"\n', "sampler.name"),
        ("[prior.speeds]\nsheet = [0.6, 0.2]\n[stop]\nmax_iterations = 1\n", "prior.speeds.sheet"),
        ("[prior.speeds]\nfiber = 0.6\n[stop]\nmax_iterations = 1\n", "prior.speeds.fiber"),
        ('[prior]\norderings = ["dense >= sparse"]\n[stop]\nmax_iterations = 1\n', "ordering"),
        ("[prior.roots]\ncount_min = 5\ncount_max = 2\n[stop]\nmax_iterations = 1\n", "prior.roots"),
        ("[simulator]\nbatchsize = 3\n[stop]\nmax_iterations = 1\n", "simulator.batchsize"),
        ("[stop]\nmax_iterations = -1\n", "max_iterations"),
        ("[stop]\nmax_iteration = 1\n", "stop"),
        ("[samplr]\n", "samplr"),
    ],
)
def test_bad_recipes_name_file_and_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        Recipe.from_toml(path)
    assert str(path) in str(err.value) and field in str(err.value)
