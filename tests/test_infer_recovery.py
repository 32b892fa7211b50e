"""Slow: the quick recipe recovers a hidden synthetic ground truth (issue 6 criteria)."""

import pytest

from purkinfer.pipeline import load_conduction, load_recipe
from purkinfer.pipeline.demo import run_demo


@pytest.mark.slow
@pytest.mark.parametrize("conduction", ["pk200", "pk400"])
def test_quick_recipe_recovers_synthetic_truth(tmp_path, conduction):
    recipe = load_recipe(None)
    recipe.stop.pop("max_time_s", None)  # budget by simulations only: machine-independent
    s = run_demo(recipe, load_conduction(conduction, recipe), tmp_path, progress="off")
    assert s["root_error_mm"] < 10.0
    assert s["best_pcc"] > 0.95
    assert all(s["truth_in_90pct_interval"].values()), s["truth_in_90pct_interval"]
