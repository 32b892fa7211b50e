"""The twin's monodomain solvers put together from its parts, and one run of them.

A tissue run (the roots, or a network coupled one-way) is a
:class:`~purkinfer.monodomain.MonodomainSolver` with sphere stimuli; a network coupled both ways
is a :class:`~purkinfer.monodomain.CoupledSolver` stimulated at the His. Units: conductivities
S/m, times ms, lengths mm, R_PMJ kΩ.
"""

from __future__ import annotations

import math

import numpy as np

from ...errors import SimulationError, where
from .options import COMPILE_MIN_CELLS, MIN_ACTIVATED, PMJ_REFERENCE_DX_MM, QUIET_MS, TwinOptions, tissue_model_spec


def tissue_cell_model(options: TwinOptions, grid):
    """The tissue's cell model: with ``transmural`` and a family named without a cell type, its
    endo / mid / epi cells from the grid's ``tm`` (:func:`~purkinfer.monodomain.transmural_model`);
    else the one model :func:`~.options.tissue_model_spec` names."""
    from ...monodomain import get_cell_model, transmural_model
    from ...monodomain.cells import cell_family

    o = options
    family = cell_family(o.cell_model) if o.transmural and ":" not in o.cell_model else None
    return transmural_model(family, grid) if family else get_cell_model(tissue_model_spec(o))


def n_pmj_cells(options: TwinOptions) -> int:
    """Tissue cubes per PMJ: the paper's ``n_pmj`` cubes of :data:`PMJ_REFERENCE_DX_MM`, by volume
    (at least 1)."""
    return max(1, round(options.n_pmj * (PMJ_REFERENCE_DX_MM / options.dx) ** 3))


def coupling_mode(options: TwinOptions) -> str:
    """``"two-way"`` (PMJ currents both ways, :class:`~purkinfer.monodomain.CoupledSolver`) at
    ``dx`` ≤ :data:`PMJ_REFERENCE_DX_MM`, where a terminal can drive the cubes it feeds;
    ``"one-way"`` on coarser grids, where a fibre end of ``purkinje_dx`` cannot depolarise
    mm-sized cubes through any R_PMJ (source–sink mismatch; the calibration slab blocks even at
    low R): the network is simulated alone (His pulse) and each PMJ then stimulates its tissue at
    its Purkinje activation time plus ``pmj_delay_ms`` — anterograde only, no retrograde re-entry
    into the network."""
    return "two-way" if options.dx <= PMJ_REFERENCE_DX_MM + 1e-9 else "one-way"


def root_spheres(grid, heart, activation, radius_mm: float):
    """Spheres of ``radius_mm`` at the activation's root nodes, at their times from the first root's."""
    from ...monodomain import spheres

    times = np.asarray(activation.root_times, float)
    return spheres(grid, heart.nodes[activation.root_nodes], times - times.min(), radius=radius_mm)


def pmj_spheres(grid, domain, purkinje_lat: np.ndarray, options: TwinOptions, configuration: str):
    """One-way coupling's tissue stimuli: spheres of ``stimulus_radius_mm`` at the PMJs the His
    pulse reached, at their Purkinje LAT (``purkinje_lat`` (n_elements,) ms) + ``pmj_delay_ms``."""
    from ...monodomain import spheres

    term = domain.pmj_elements
    fired = np.isfinite(purkinje_lat[term])
    if not fired.any():
        raise SimulationError(f"{where('twin ' + configuration, 'purkinje')}: the His pulse reached no PMJ of the network")
    return spheres(
        grid, domain.points[term[fired]], purkinje_lat[term[fired]] + options.pmj_delay_ms, radius=options.stimulus_radius_mm
    )


def resampled_network(network, options: TwinOptions, sigma: float):
    """The network resampled at ``purkinje_dx`` with Purkinje conductivity ``sigma`` (S/m)."""
    from ...monodomain import PurkinjeDomain

    return PurkinjeDomain.from_network(network, dx=options.purkinje_dx, sigma=sigma)


def network_activation(domain, options: TwinOptions, t_end_ms: float) -> np.ndarray:
    """(n_elements,) ms: the network alone in the monodomain, from the His pulse, until every
    element activated or ``t_end_ms``."""
    from ...monodomain import CoupledSolver, get_cell_model, his_stimulus

    o = options
    solver = CoupledSolver(
        None, None, None, domain, get_cell_model(o.purkinje_model), purkinje_stimuli=[his_stimulus(domain)], dt=o.dt
    )
    return solver.run(t_end_ms, stop_when_activated=True, threads=o.threads).purkinje_activation


def tissue_solver(grid, model, sigma, stimuli, options: TwinOptions):
    """A :class:`~purkinfer.monodomain.MonodomainSolver` of ``grid`` (compiled from
    :data:`COMPILE_MIN_CELLS` cells on)."""
    from ...monodomain import MonodomainSolver

    return MonodomainSolver(
        grid, model, sigma, stimuli, dt=options.dt, threads=options.threads, compile=grid.n_cells >= COMPILE_MIN_CELLS
    )


def coupled_solver(grid, model, sigma, domain, options: TwinOptions, pmj: dict):
    """A two-way :class:`~purkinfer.monodomain.CoupledSolver` of ``grid`` and the Purkinje
    ``domain`` through junctions of ``pmj["r_pmj"]`` kΩ and ``pmj["n_pmj"]`` cubes, stimulated at
    the His. With ``pmj_transitional`` each junction's linked cubes are normal myocardium
    (:func:`~purkinfer.monodomain.transitional_patches`), as on the calibration slab."""
    from ...monodomain import CoupledSolver, get_cell_model, his_stimulus, link_pmjs, transitional_patches

    o = options
    links = link_pmjs(domain, grid, pmj["r_pmj"], pmj["n_pmj"])
    if o.pmj_transitional:
        grid = transitional_patches(grid, links)
    return CoupledSolver(
        grid,
        model,
        sigma,
        domain,
        get_cell_model(o.purkinje_model),
        links=links,
        purkinje_stimuli=[his_stimulus(domain)],
        dt=o.dt,
        coupling="semi-implicit",
        compile=grid.n_cells >= COMPILE_MIN_CELLS,
    )


def run_solver(
    solver,
    t_end_ms: float,
    options: TwinOptions,
    *,
    domain=None,
    purkinje_lat=None,
    progress: bool = False,
    checkpoint=None,
    quiet_ms: float = QUIET_MS,
) -> dict:
    """One monodomain run until ``t_end_ms`` or until no tissue cell has activated for
    ``quiet_ms`` (default :data:`QUIET_MS`; a longer one keeps the frames of the start of the ST
    segment), with Vm frames every ``frame_ms``. ``domain``: the Purkinje domain (None for
    the roots); ``purkinje_lat``: the network's LAT of a one-way coupled run (the solver is then the
    tissue's). Returns ``{"qrs_duration_ms"`` (last minus first tissue activation; inf when the run
    did not stop quiet or activated less than :data:`MIN_ACTIVATED` of the tissue),
    ``"activated_fraction", "onset_ms", "wall_time_s", "steps", "tissue_lat"`` (n_cells,),
    ``"purkinje_lat", "frames"`` (n_frames, n_cells) mV, ``"frame_times", "domain", "pmj"``
    (the PMJ delays of a two-way run, else None)``}``. ``checkpoint``: the run's checkpoint file,
    written every ``options.checkpoint_every_s`` s of wall time."""
    from ...monodomain import CoupledSolver

    o = options
    if isinstance(solver, CoupledSolver):
        res = solver.run(
            t_end_ms,
            vm_every=o.frame_ms,
            stop_when_quiet=quiet_ms,
            progress=progress,
            threads=o.threads,
            checkpoint=checkpoint,
            checkpoint_every_s=o.checkpoint_every_s,
        )
        tissue, purk, frames = res.tissue_activation, res.purkinje_activation, res.vm_tissue
    else:
        res = solver.run(
            t_end_ms,
            vm_every=o.frame_ms,
            stop_when_quiet=quiet_ms,
            progress=progress,
            checkpoint=checkpoint,
            checkpoint_every_s=o.checkpoint_every_s,
        )
        tissue, purk, frames = res.activation_times, purkinje_lat, res.vm
    finite = np.isfinite(tissue)
    fraction = float(finite.mean())
    onset = float(tissue[finite].min()) if finite.any() else math.nan
    quiet = finite.any() and res.t_end < t_end_ms - 1e-9  # stopped because no front was left
    qrs = float(tissue[finite].max() - onset) if quiet and fraction >= MIN_ACTIVATED else math.inf
    return {
        "qrs_duration_ms": qrs,
        "activated_fraction": fraction,
        "onset_ms": onset,
        "wall_time_s": float(res.wall_s),
        "steps": int(res.steps),
        "tissue_lat": tissue,
        "purkinje_lat": purk,
        "frames": frames,
        "frame_times": np.asarray(res.vm_times),
        "domain": domain,
        "pmj": res.pmj_delays() if hasattr(res, "pmj_delays") else None,
    }


__all__ = [
    "coupled_solver",
    "coupling_mode",
    "n_pmj_cells",
    "network_activation",
    "pmj_spheres",
    "resampled_network",
    "root_spheres",
    "run_solver",
    "tissue_cell_model",
    "tissue_solver",
]
