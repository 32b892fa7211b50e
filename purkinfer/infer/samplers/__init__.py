"""Samplers behind one interface: by class with keyword arguments
(``SMCABC(particles=256, stop={"max_iterations": 20})``) or by name from a recipe
(``make_sampler("smc-abc", {...})``)."""

from .abc_pmc import ABCPMC
from .base import SAMPLERS, Sampler, StopRule, make_sampler, register, run
from .rejection import Rejection
from .smc_abc import SMCABC
from .smc_mala import SMCMALA

__all__ = ["ABCPMC", "SAMPLERS", "SMCABC", "SMCMALA", "Rejection", "Sampler", "StopRule", "make_sampler", "register", "run"]
