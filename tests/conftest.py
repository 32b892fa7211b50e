"""Fixtures the job tests share: the coarse synthetic heart, a known activation on it, and the
tiny SMC-ABC recipe that makes an inference take seconds."""

from __future__ import annotations

import numpy as np
import pytest

#: The speeds (mm/ms) of :func:`synthetic_truth`.
TRUTH_SPEEDS = {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05}

TINY_RECIPE = """
seed = 1
[sampler]
name = "smc-abc"
particles = 8
keep_fraction = 0.75
max_mcmc_steps = 2
[stop]
max_simulations = {max_simulations}
[discrepancy]
name = "paper-dtw"
[simulator]
batch_size = {batch_size}
{extra}"""


@pytest.fixture(scope="session")
def tiny_recipe():
    """``tiny_recipe(max_simulations=30, batch_size=16, extra="")``: the TOML text of a tiny
    SMC-ABC recipe (8 particles, 2 MCMC steps, the paper's DTW); ``extra``: more TOML tables
    (e.g. ``"[demo]\\nspacing_mm = 4.0\\n"``). ``tomllib.loads`` of it is the same recipe as a
    dict."""

    def text(max_simulations: int = 30, batch_size: int = 16, extra: str = "") -> str:
        return TINY_RECIPE.format(max_simulations=max_simulations, batch_size=batch_size, extra=extra)

    return text


@pytest.fixture(scope="session")
def synthetic_subject():
    """The coarse synthetic biventricle (4 mm spacing) as a subject, ``synthetic:4``."""
    from purkinfer.subjects import load_subject

    return load_subject("synthetic:4")


@pytest.fixture(scope="session")
def synthetic_heart(synthetic_subject):
    """The heart of :func:`synthetic_subject`."""
    return synthetic_subject.heart


@pytest.fixture(scope="session")
def synthetic_truth(synthetic_heart):
    """A known activation on :func:`synthetic_heart`: :data:`TRUTH_SPEEDS`, roots at the first LV
    endocardial node (0 ms) and the first RV endocardial node (5 ms)."""
    from purkinfer.forward import Activation

    return Activation(
        TRUTH_SPEEDS,
        root_nodes=[np.flatnonzero(synthetic_heart.lv_endocardium)[0], np.flatnonzero(synthetic_heart.rv_endocardium)[0]],
        root_times=[0.0, 5.0],
    )


def pytest_collection_modifyitems(config, items):
    """Tests marked ``gpu`` skip, with the reason, where torch sees no CUDA device."""
    import torch

    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="no CUDA device (torch.cuda.is_available() is False)")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)
