"""Inference engine: problems (prior + batched simulator + discrepancy), samplers behind one
interface (``smc-abc``, ``rejection``, ``abc-pmc``, ``smc-mala``), posteriors and checkpoints.
It knows nothing of hearts; :mod:`purkinfer.pipeline` builds heart problems on it.

Samplers see only a :class:`Problem`, so they run on toy problems as well as hearts::

    problem = Problem(prior, simulate, discrepancy)
    posterior = run(problem, SMCABC(particles=256, stop={"max_iterations": 20}), seed=0,
                    checkpoint="run/state.pt")
"""

from .parameters import ParameterLayout, indicator_to_padded, padded_to_indicator
from .posterior import Posterior
from .priors import BoxPrior, JointPrior, RootSetPrior, count_pmf
from .problem import Problem
from .samplers import (
    ABCPMC,
    SAMPLERS,
    SMCABC,
    SMCMALA,
    Rejection,
    Sampler,
    StopRule,
    make_sampler,
    run,
)

__all__ = [
    "ABCPMC",
    "SAMPLERS",
    "SMCABC",
    "SMCMALA",
    "BoxPrior",
    "JointPrior",
    "ParameterLayout",
    "Posterior",
    "Problem",
    "Rejection",
    "RootSetPrior",
    "Sampler",
    "StopRule",
    "count_pmf",
    "indicator_to_padded",
    "make_sampler",
    "padded_to_indicator",
    "run",
]
