"""The SMC-ABC recipe the job tests run end to end in subprocesses: 24 particles on the coarse
synthetic heart, enough iterations for a run to be killed, stopped or filled mid-way and resumed.
``RESUMABLE_RECIPE.format(budget=N)`` is its TOML text with a budget of N simulations."""

RESUMABLE_RECIPE = """
seed = 0
[sampler]
name = "smc-abc"
particles = 24
keep_fraction = 0.75
max_mcmc_steps = 4
[stop]
max_simulations = {budget}
[prior.roots]
count_min = 2
count_max = 4
count_mean = 3.0
count_std = 1.0
[simulator]
batch_size = 32
"""
