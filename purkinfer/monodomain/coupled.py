"""Tissue + Purkinje monodomain coupled at the Purkinje–myocardial junctions (PMJs).

Both domains share one vector of potentials ``V = [V_tissue (n_t), V_purkinje (n_p)]`` (mV) and
one sparse system, built once. Each step of ``dt`` ms (Godunov splitting, as the tissue solver):

1. every tissue cell and every Purkinje element advances its own ionic model by one Rush–Larsen
   step (``V*``);
2. diffusion and PMJ current, backward Euler in one Jacobi-PCG solve::

       (D + dt·K) V⁺ = D·V* + dt·J·V*                  (explicit coupling, the paper / MonoAlg3D)
       (D + dt·K − dt·diag J) V⁺ = D·V* + dt·(J − diag J)·V*   (``coupling="semi-implicit"``)
       (D + dt·(K − J)) V⁺ = D·V*                      (``coupling="implicit"``, conservative only)

   with ``I_pmj = J·V`` (below), ``K = K_tissue ⊕ K_purkinje`` (mS, zero row sums, see
   :func:`~purkinfer.monodomain.operators.stiffness_matrix` and :class:`PurkinjeDomain`) and
   ``D = diag(χ·Cm·vol)`` the membrane capacitance of each cell/element (µF; χ mm⁻¹, Cm µF/mm²,
   vol mm³: ``dx³`` for a tissue cube, :attr:`PurkinjeDomain.volume` for an element).

PMJ current (paper eq. of §2.7): terminal element ``p`` of PMJ ``k`` is linked to ``N_k`` tissue
cells ``t_j`` through ``R_k`` (kΩ), i.e. conductance ``g_k = 1/R_k`` mS. The current of one link is
``I_kj = (V_p − V_tj)/R_k`` (mV/kΩ = µA); it enters tissue cell ``t_j`` and leaves the terminal:
``I_pmj[t_j] = +I_kj`` and ``I_pmj[p] = −Σ_j I_kj`` — charge is conserved (``pmj_current=
"conservative"``, default; ``I_pmj = −L_pmj V`` with ``L_pmj`` the weighted Laplacian of the links).
In dV/dt terms a current ``I`` µA on a cell of capacitance ``χ·Cm·vol`` µF is ``I/(χ·Cm·vol)``
mV/ms: the same link current moves a 0.1 mm Purkinje element (1.4e-3 µF) 125× faster than a
0.5 mm tissue cube (0.175 µF).

``pmj_current="monoalg3d"`` reproduces MonoAlg3D_C (``compute_pmj_current_purkinje_to_tissue``):
the terminal loses ``Σ_j I_kj`` as above, but EVERY linked tissue cell receives the whole sum
``Σ_j I_kj`` (the tissue side gains ``N_k×`` what the terminal gives; not charge-conserving). The
paper's R_PMJ = 500 kΩ, N_PMJ = 60 were calibrated in that scheme; with conservative currents the
same values are a far weaker junction (see :func:`purkinfer.monodomain.calibration.pmj_delay`).

Explicit coupling is stable when every eigenvalue of ``I + dt·D⁻¹J`` on each PMJ's (N+1)-cell
block has modulus ≤ 1 (a 0.1 mm terminal with N·g/C large limits dt); the semi-implicit form takes
each cell's own conductance to its links (the diagonal of J) into the matrix, which keeps it
symmetric positive definite and bounds the terminal's update (its new V is a weighted mean of its
old V and its tissue's), and is checked the same way with ``(D − dt·diag J)⁻¹(D + dt·(J − diag J))``;
both checks run at construction. The implicit form is always stable.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
import torch

from ..errors import ConfigError, SimulationError, where
from ..threads import thread_limits
from .cells import get_cell_model
from .cells.base import CellModel, stable_step, stiffest_rate
from .grid import VoxelGrid
from .operators import CHI, CM, Conductivity, csr_tensor, pcg, stiffness_matrix
from .purkinje import PurkinjeDomain
from .solver import SMALL_GRID_CELLS
from .stimuli import Stimulus, StimulusSchedule
from .timeloop import digest, numerical_fault, round_down, time_loop

#: Paper §2.7 defaults.
R_PMJ = 500.0  # kΩ
N_PMJ = 60


class UnstableCouplingError(SimulationError):
    """The PMJ current's explicit part is unstable at this dt and R_PMJ (raised at construction)."""


@dataclass(frozen=True, eq=False)
class PMJLinks:
    """Which tissue cells each PMJ drives.

    Attributes:
        terminal: (P,) Purkinje element of each PMJ.
        r_pmj: (P,) kΩ; n_pmj: (P,) number of linked tissue cells.
        pmj: (L,) PMJ index of each link; cell: (L,) tissue cell of each link.
    """

    terminal: np.ndarray
    r_pmj: np.ndarray
    n_pmj: np.ndarray
    pmj: np.ndarray
    cell: np.ndarray

    @property
    def n(self) -> int:
        """Number of PMJs P."""
        return len(self.terminal)

    @property
    def conductance(self) -> np.ndarray:
        """(L,) mS per link."""
        return 1.0 / self.r_pmj[self.pmj]

    def cells_of(self, k: int) -> np.ndarray:
        """(n_k,) tissue cells linked to PMJ ``k``."""
        return self.cell[self.pmj == k]


def link_pmjs(domain: PurkinjeDomain, grid: VoxelGrid, r_pmj=R_PMJ, n_pmj=N_PMJ, terminals=None) -> PMJLinks:
    """Link each PMJ terminal to its ``n_pmj`` nearest tissue cells not yet taken by another PMJ
    (each tissue cell belongs to one PMJ, as MonoAlg3D since 2022).

    Args:
        domain: the resampled Purkinje tree whose terminals are linked.
        grid: the tissue voxel grid (its cell centres, mm, give the nearest cells).
        r_pmj: kΩ, scalar or (P,) per PMJ (default 500, paper).
        n_pmj: scalar or (P,) per PMJ (default 60, paper).
        terminals: (P,) elements to couple (default ``domain.pmj_elements``).
    """
    term = domain.pmj_elements if terminals is None else np.asarray(terminals, dtype=np.int64).ravel()
    p = len(term)
    if p == 0:
        raise ConfigError(f"{where(domain.name, 'is_pmj')}: the Purkinje domain has no PMJ to couple")
    if term.min() < 0 or term.max() >= domain.n_elements:
        raise ConfigError(f"{where('link_pmjs', 'terminals')}: element indices outside [0, {domain.n_elements})")
    r = np.broadcast_to(np.asarray(r_pmj, dtype=np.float64), (p,)).copy()
    n = np.broadcast_to(np.asarray(n_pmj), (p,)).astype(np.int64)
    if not np.all(np.isfinite(r) & (r > 0)):
        raise ConfigError(f"{where('link_pmjs', 'r_pmj')}: expected positive resistances in kΩ, got {r_pmj}")
    if np.any(n < 1) or n.sum() > grid.n_cells:
        raise ConfigError(
            f"{where('link_pmjs', 'n_pmj')}: expected >= 1 cells per PMJ and at most {grid.n_cells} in all, got {n_pmj}"
        )
    taken = np.zeros(grid.n_cells, bool)
    pmj_idx, cells = [], []
    for k in range(p):
        want = int(n[k])
        kq = min(grid.n_cells, want + int(taken.sum()) + 1)
        while True:
            _d, idx = grid.nearest_cells(domain.points[term[k]], kq)
            free = idx[~taken[idx]]
            if len(free) >= want or kq == grid.n_cells:
                break
            kq = min(grid.n_cells, 2 * kq)
        free = free[:want]
        taken[free] = True
        pmj_idx.append(np.full(len(free), k, np.int64))
        cells.append(free.astype(np.int64))
    return PMJLinks(term.astype(np.int64), r, n, np.concatenate(pmj_idx), np.concatenate(cells))


def transitional_patches(grid: VoxelGrid, links: PMJLinks) -> VoxelGrid:
    """``grid`` with every PMJ's linked tissue cells taken out of its fast endocardial layer.

    The linked cells become normal myocardium: the transitional cells between a Purkinje fibre
    and the fast layer it feeds. A terminal then drives cells coupled to their neighbours at the
    myocardium's conductivity (the faces to the layer at the harmonic mean of the two), not the
    layer's, so the sink it sees is the myocardium's: the junction delay is longer at a given
    fraction of the block threshold. The patch fires and excites the layer around it as tissue
    excites tissue.
    """
    endo = np.asarray(grid.endocardium, bool).copy()
    endo[links.cell] = False
    return replace(grid, endocardium=endo)


@dataclass
class CoupledResult:
    """What :meth:`CoupledSolver.run` returns.

    Attributes:
        tissue_activation: (n_t,) ms (inf = never); purkinje_activation: (n_p,) ms.
        vm_times: (T,) ms; vm_tissue: (T, n_t) mV; vm_purkinje: (T, n_p) mV (empty unless asked).
        tissue_state: (S_t, n_t); purkinje_state: (S_p, n_p) final ionic states.
        links: the PMJ links; t_end ms; steps; cg_iterations; wall_s.
    """

    tissue_activation: np.ndarray
    purkinje_activation: np.ndarray
    vm_times: np.ndarray
    vm_tissue: np.ndarray
    vm_purkinje: np.ndarray
    tissue_state: torch.Tensor
    purkinje_state: torch.Tensor
    links: PMJLinks
    t_end: float
    steps: int = 0
    cg_iterations: int = 0
    wall_s: float = 0.0
    timings: dict = field(default_factory=dict)
    purkinje: PurkinjeDomain | None = None

    @property
    def cell_steps_per_s(self) -> float:
        """Throughput: (tissue cells + Purkinje elements) × steps per second of wall time."""
        n = self.tissue_state.shape[1] + self.purkinje_state.shape[1]
        return n * self.steps / max(self.wall_s, 1e-12)

    def pmj_delays(self, purkinje: PurkinjeDomain | None = None) -> dict[str, np.ndarray]:
        """Per-PMJ activation times and delays (as MonoAlg3D's ``pmj_delay.csv``), arrays of length P.

        Keys: ``terminal`` element; ``purkinje_lat`` (terminal element, ms); ``upstream_lat`` (its parent
        element, ms — the Purkinje arrival at the junction: a strongly loaded terminal may only
        fire after its tissue); ``tissue_lat`` (mean over the linked cells, nan unless all fired);
        ``first_tissue_lat``; ``direction``: 'anterograde' (the branch fired before its tissue),
        'retrograde' (the tissue first), 'blocked' (the branch fired, its tissue never did) or
        'inactive'; ``delay`` ms: anterograde ``tissue_lat − upstream_lat``, retrograde
        ``purkinje_lat − first_tissue_lat`` (the terminal fires as soon as its nearest cells do,
        often before their mean), nan otherwise; ``blocked`` bool.
        ``purkinje`` is the domain (for the parent elements; default: the solver's, kept on the
        result)."""
        links = self.links
        dom = purkinje if purkinje is not None else self.purkinje
        pk = self.purkinje_activation[links.terminal]
        par = dom.parent[links.terminal] if dom is not None else links.terminal
        up = np.where(par >= 0, self.purkinje_activation[np.maximum(par, 0)], pk)
        tis = np.full(links.n, np.nan)
        first = np.full(links.n, np.nan)
        for k in range(links.n):
            t = self.tissue_activation[links.cells_of(k)]
            if np.all(np.isfinite(t)):
                tis[k] = t.mean()
            if np.any(np.isfinite(t)):
                first[k] = t[np.isfinite(t)].min()
        direction = np.full(links.n, "inactive", dtype=object)
        delay = np.full(links.n, np.nan)
        branch = np.fmin(up, pk)
        fired = np.isfinite(branch)
        ante = fired & np.isfinite(first) & (branch <= first)
        retro = fired & np.isfinite(first) & (branch > first)
        blocked = fired & ~np.isfinite(first)
        delay[ante] = tis[ante] - up[ante]
        delay[retro] = pk[retro] - first[retro]
        direction[ante] = "anterograde"
        direction[retro] = "retrograde"
        direction[blocked] = "blocked"
        return {
            "terminal": links.terminal.copy(),
            "purkinje_lat": pk,
            "upstream_lat": up,
            "tissue_lat": tis,
            "first_tissue_lat": first,
            "delay": delay,
            "direction": direction.astype(str),
            "blocked": blocked,
        }


class CoupledSolver:
    """Tissue (:class:`VoxelGrid`) + Purkinje (:class:`PurkinjeDomain`) monodomain, PMJ-coupled.

    Args:
        grid, tissue_model, conductivity: the tissue (as :class:`MonodomainSolver`); ``grid=None``
            (with ``tissue_model`` and ``conductivity`` None) simulates the Purkinje domain alone.
        purkinje: the resampled Purkinje tree (its σ is used).
        purkinje_model: ionic model of the elements (default Trovato 2020).
        links: :class:`PMJLinks` (default :func:`link_pmjs` with ``r_pmj``, ``n_pmj``).
        r_pmj, n_pmj: kΩ and cells per PMJ when ``links`` is None (scalars or per PMJ).
        stimuli: tissue :class:`Stimulus` list (cells of ``grid``); purkinje_stimuli: Stimulus list
            whose ``cells`` are Purkinje elements (see :mod:`purkinfer.monodomain.stimuli`).
        dt: ms; threshold: activation threshold, mV; chi mm⁻¹; cm µF/mm².
        coupling: ``"explicit"`` (PMJ current on the right-hand side, paper), ``"semi-implicit"``
            (the links' diagonal in the matrix, the rest on the right-hand side; stable for far
            lower R_PMJ) or ``"implicit"`` (all in the matrix; ``pmj_current="conservative"`` only).
        pmj_current: ``"conservative"`` or ``"monoalg3d"`` (see the module docstring).
        compile: ``torch.compile`` the two ionic steps.
    """

    def __init__(
        self,
        grid: VoxelGrid,
        tissue_model: CellModel,
        conductivity: Conductivity,
        purkinje: PurkinjeDomain,
        purkinje_model: CellModel | None = None,
        links: PMJLinks | None = None,
        r_pmj=R_PMJ,
        n_pmj=N_PMJ,
        stimuli=(),
        purkinje_stimuli=(),
        dt: float = 0.01,
        threshold: float = -40.0,
        chi: float = CHI,
        cm: float = CM,
        coupling: str = "explicit",
        pmj_current: str = "monoalg3d",
        dtype=torch.float64,
        device=None,
        compile: bool = False,
        cg_rtol: float = 1e-8,
        cg_maxiter: int = 400,
        v_bound: float = 400.0,
    ):
        src = "CoupledSolver"
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"{where(src, 'dt')}: expected a positive time step in ms, got {dt}")
        if coupling not in ("explicit", "semi-implicit", "implicit"):
            raise ConfigError(f"{where(src, 'coupling')}: expected 'explicit', 'semi-implicit' or 'implicit', got {coupling!r}")
        if pmj_current not in ("conservative", "monoalg3d"):
            raise ConfigError(f"{where(src, 'pmj_current')}: expected 'conservative' or 'monoalg3d', got {pmj_current!r}")
        if coupling == "implicit" and pmj_current != "conservative":
            raise ConfigError(
                f"{where(src, 'coupling')}: the implicit coupling needs pmj_current='conservative' "
                "(the MonoAlg3D current is not symmetric)"
            )
        if grid is not None and not isinstance(conductivity, Conductivity):
            raise ConfigError(f"{where(src, 'conductivity')}: expected a Conductivity, got {type(conductivity).__name__}")
        for name, value in (("chi", chi), ("cm", cm)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"{where(src, name)}: expected a positive number, got {value}")
        self.grid, self.purkinje = grid, purkinje
        if grid is None:  # the Purkinje domain alone
            tissue_model = tissue_model or _NoTissue()
        self.tissue_model = tissue_model
        self.purkinje_model = purkinje_model or get_cell_model("trovato")
        self.dt, self.threshold, self.v_bound = float(dt), float(threshold), float(v_bound)
        self.coupling, self.pmj_current = coupling, pmj_current
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.cg_rtol, self.cg_maxiter = float(cg_rtol), int(cg_maxiter)
        if grid is None:
            links = PMJLinks(
                np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
            )
        self.links = links if links is not None else link_pmjs(purkinje, grid, r_pmj, n_pmj)
        nt, npk = (0 if grid is None else grid.n_cells), purkinje.n_elements
        self.n_tissue, self.n_purkinje = nt, npk
        cap = chi * cm * np.concatenate([np.full(nt, grid.cell_volume if nt else 0.0), purkinje.volume])  # µF
        self.capacitance = cap
        blocks = ([stiffness_matrix(grid, conductivity)] if nt else []) + [purkinje.stiffness()]
        k = sp.block_diag(blocks, format="csr")
        j = self._injection_matrix()  # µA per mV: I_pmj = J V
        self.explicit_amplification = 1.0
        self._pmj_blocks = []
        if coupling == "implicit":
            system = sp.diags(cap) + self.dt * (k - j)
            self._J = None
        else:
            jd = sp.diags(j.diagonal()) if coupling == "semi-implicit" else sp.csr_matrix(j.shape)
            jo = (j - jd).tocsr()
            system = sp.diags(cap) + self.dt * k - self.dt * jd
            if self.links.n:
                self._check_explicit_stability(j, jd.tocsr(), cap)
            self._J = _matvec(jo, self.device)
        system = system.tocsr()
        self._operator_digest = digest(torch.from_numpy(system.data), torch.from_numpy(cap))
        inv_diag = torch.as_tensor(1.0 / system.diagonal(), dtype=torch.float64, device=self.device)
        # Without the implicit off-diagonal links the system is block diagonal: the tissue and the
        # network are solved apart, so that the stiff 0.1 mm cable's many PCG iterations are
        # iterations over its elements only, not over the whole heart.
        cuts = [0, nt, nt + npk] if coupling != "implicit" and nt else [0, nt + npk]
        self._blocks = [
            (slice(a, b), _matvec(system[a:b, a:b], self.device, threads=b - a >= SMALL_GRID_CELLS), inv_diag[a:b])
            for a, b in itertools.pairwise(cuts)
        ]
        self._cap = torch.as_tensor(cap, dtype=torch.float64, device=self.device)
        self.schedule_t = StimulusSchedule(list(stimuli), nt, dtype=dtype, device=self.device)
        self.schedule_p = StimulusSchedule(list(purkinje_stimuli), npk, dtype=dtype, device=self.device)
        self.tissue_model.prepare(self.dt, dtype, self.device)
        self.purkinje_model.prepare(self.dt, dtype, self.device)
        step_t, step_p = self.tissue_model.step, self.purkinje_model.step
        self._step_t = torch.compile(step_t, dynamic=False) if compile else step_t
        self._step_p = torch.compile(step_p, dynamic=False) if compile else step_p

    # ------------------------------------------------------------------ assembly
    def _injection_matrix(self) -> sp.csr_matrix:
        """``J`` (n, n) mS with ``I_pmj = J V`` µA (positive = into the cell)."""
        links, nt = self.links, self.n_tissue
        g = links.conductance
        term = nt + links.terminal[links.pmj]
        cell = links.cell
        n = nt + self.n_purkinje
        if self.pmj_current == "conservative":
            rows = np.concatenate([cell, cell, term, term])
            cols = np.concatenate([term, cell, term, cell])
            vals = np.concatenate([g, -g, -g, g])
        else:
            # Terminal as conservative; each linked cell gets the terminal's whole outflow
            # g·Σ_j (V_p − V_tj): + g·N at the terminal column, −g at every linked cell's column.
            rows, cols, vals = [term, term], [term, cell], [-g, g]
            for kk in range(links.n):
                sel = np.flatnonzero(links.pmj == kk)
                cs = cell[sel]
                gk = 1.0 / links.r_pmj[kk]
                p = nt + links.terminal[kk]
                rows += [cs, np.repeat(cs, len(cs))]
                cols += [np.full(len(cs), p), np.tile(cs, len(cs))]
                vals += [np.full(len(cs), gk * len(cs)), np.full(len(cs) ** 2, -gk)]
            rows, cols, vals = (np.concatenate(x) for x in (rows, cols, vals))
        return sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()

    def _coupling_blocks(self, j: sp.csr_matrix, jd: sp.csr_matrix, cap: np.ndarray) -> list:
        """Per PMJ: (C, J, diag part of J) dense on its (N+1) cells (terminal first)."""
        links, nt = self.links, self.n_tissue
        blocks = []
        for kk in range(links.n):
            idx = np.concatenate([[nt + links.terminal[kk]], links.cells_of(kk)])
            blocks.append((cap[idx], j[idx][:, idx].toarray(), jd[idx][:, idx].toarray()))
        return blocks

    def _amplification(self, dt: float) -> tuple[float, int]:
        """Largest modulus of the PMJ update's eigenvalues at ``dt`` over the PMJs, and its PMJ."""
        worst, worst_k = 0.0, -1
        for kk, (c, jb, jdb) in enumerate(self._pmj_blocks):
            lhs = np.diag(c) - dt * jdb
            rhs = np.diag(c) + dt * (jb - jdb)
            amp = float(np.abs(np.linalg.eigvals(np.linalg.solve(lhs, rhs))).max())
            if amp > worst:
                worst, worst_k = amp, kk
        return worst, worst_k

    def coupling_dt_limit(self) -> float:
        """The largest dt (ms) at which the PMJ current's explicit part is stable (``inf`` for the
        implicit coupling or without PMJs).

        Explicit: the update of a PMJ block is ``I + dt·C⁻¹J``; an eigenvalue ``μ`` of ``C⁻¹J``
        keeps ``|1 + dt·μ| ≤ 1`` exactly while ``dt ≤ −2·Re μ / |μ|²``, so the limit is that bound's
        minimum over the blocks' eigenvalues. Semi-implicit: ``(C − dt·diag J)⁻¹(C + dt·(J − diag J))``
        is not linear in dt; the limit is found by bisection on the amplification (to 0.1 %).
        """
        if self.coupling == "implicit" or not self.links.n:
            return math.inf
        if self.coupling == "explicit":
            limit = math.inf
            for c, jb, _jdb in self._pmj_blocks:
                mu = np.linalg.eigvals(jb / c[:, None])
                mu = mu[np.abs(mu) > 1e-12 * max(1.0, float(np.abs(mu).max()))]
                if mu.size:
                    limit = min(limit, float(np.min(np.maximum(-2.0 * mu.real, 0.0) / np.abs(mu) ** 2)))
            return limit
        lo, hi = 0.0, self.dt
        while self._amplification(hi)[0] <= 1.0 + 1e-9:
            lo, hi = hi, 2.0 * hi
            if hi > 1e6:
                return math.inf
        while hi - lo > 1e-3 * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self._amplification(mid)[0] <= 1.0 + 1e-9 else (lo, mid)
        return lo

    def _check_explicit_stability(self, j: sp.csr_matrix, jd: sp.csr_matrix, cap: np.ndarray) -> None:
        links = self.links
        self._pmj_blocks = self._coupling_blocks(j, jd, cap)
        worst, worst_k = self._amplification(self.dt)
        self.explicit_amplification = worst
        if worst > 1.0 + 1e-9:
            other = (
                "coupling='semi-implicit' (or 'implicit' with pmj_current='conservative')"
                if self.coupling == "explicit"
                else "coupling='implicit' with pmj_current='conservative'"
            )
            limit = self.coupling_dt_limit()
            raise UnstableCouplingError(
                f"{where('CoupledSolver', 'dt')}: the {self.coupling} PMJ current is unstable at dt={self.dt} ms "
                f"(amplification {worst:.3g} > 1 at PMJ {worst_k}, R={links.r_pmj[worst_k]:g} kΩ, "
                f"N={links.n_pmj[worst_k]}; the largest stable dt is {round_down(limit):.3g} ms); "
                f"use a smaller dt, a larger R_PMJ or {other}"
            )

    # ------------------------------------------------------------------ diffusion
    def _pcg(self, b: torch.Tensor, x0: torch.Tensor) -> tuple[torch.Tensor, int]:
        """Solve each diagonal block; returns (x, PCG iterations summed over the blocks)."""
        xs, its = [], 0
        for rows, op, inv_diag in self._blocks:
            x, it = pcg(op, b[rows], x0[rows], inv_diag, self.cg_rtol, self.cg_maxiter, "CoupledSolver")
            xs.append(x)
            its += it
        return (xs[0] if len(xs) == 1 else torch.cat(xs)), its

    # ------------------------------------------------------------------ run
    def _locate(self, i: int) -> str:
        if i < self.n_tissue:
            return f"tissue cell {i} (grid index {self.grid.ijk[i].tolist()}, centre {self.grid.centres[i].round(3).tolist()} mm)"
        e = i - self.n_tissue
        node = int(self.purkinje.network_node[e]) if e < len(self.purkinje.network_node) else -1
        at = f", network node {node}" if node >= 0 else ""
        return f"Purkinje element {e} (at {self.purkinje.points[e].round(3).tolist()} mm{at})"

    def _check_states(self, st, spk, v: torch.Tensor, t0: float, t1: float, stage: str, before, stims) -> None:
        """Raise :class:`NumericalFault` when a tissue or Purkinje state has a non-finite entry or
        the potentials ``v`` (n_t + n_p) leave ±``v_bound`` mV: the first such cell (tissue first),
        its variable and the largest stable step estimated at ``before`` = (tissue, Purkinje) states
        the step started from (see :meth:`stable_dt`)."""
        nt = self.n_tissue
        ok = (v.abs() <= self.v_bound).all() & torch.isfinite(st).all() & torch.isfinite(spk).all()
        if bool(ok):
            return
        found = None
        for off, model, state, vd in ((0, self.tissue_model, st, v[:nt]), (nt, self.purkinje_model, spk, v[nt:])):
            bad = ~torch.isfinite(state)
            bad_v = ~(vd.abs() <= self.v_bound)
            cells = bad.any(0) | bad_v
            if bool(cells.any()):
                c = int(torch.nonzero(cells)[0])
                if bool(bad_v[c]):
                    found = (off + c, "V", float(vd[c]), " mV", model)
                else:
                    row = int(torch.nonzero(bad[:, c])[0])
                    name = model.state_names[row]
                    found = (off + c, "V" if row == model.v_index else name, float(state[row, c]), "", model)
                break
        i, var, value, unit, model = found
        est, limiter = self.stable_dt(before, stims)
        raise numerical_fault(
            "CoupledSolver",
            t0=t0,
            t1=t1,
            cell=i,
            place=self._locate(i),
            variable=var if var != "V" else "V",
            value=value,
            unit=" mV" if var == "V" else unit,
            stage=stage,
            dt=self.dt,
            stable_dt=est,
            limiter=f"{limiter}; {model.name} at the fault",
        )

    def stable_dt(self, states, stims=(0.0, 0.0)) -> tuple[float, str]:
        """The largest stable time step (ms) estimated at ``states`` = (tissue (S_t, n_t), Purkinje
        (S_p, n_p)), and what sets it: the smaller of each cell model's forward-Euler bound
        ``2 / max |∂F_x/∂x|`` (:func:`~purkinfer.monodomain.cells.base.stiffest_rate`, over the cells
        whose state is finite and within ±``v_bound``) and the PMJ coupling's limit
        (:meth:`coupling_dt_limit`); the implicit diffusion is unconditionally stable."""
        best, why = self.coupling_dt_limit(), "the PMJ coupling"
        for label, model, state, stim, place in (
            ("tissue", self.tissue_model, states[0], stims[0], "tissue cell"),
            ("Purkinje", self.purkinje_model, states[1], stims[1], "Purkinje element"),
        ):
            if state.shape[1] == 0:
                continue
            sane = torch.isfinite(state).all(0) & (state[model.v_index].abs() <= self.v_bound)
            rate, row = stiffest_rate(model, state, stim, self.dt, sane)
            c = int(rate.argmax())
            est = stable_step(float(rate[c]))
            if est < best:
                name = model.state_names[int(row[c])]
                best, why = est, f"set by {name} of {place} {c}, |dF/d{name}| = {float(rate[c]):.3g}/ms"
        return best, why if math.isfinite(best) else "no stiff rate"

    def initial_state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Resting states ``(tissue (S_t, n_t), Purkinje (S_p, n_p))`` of the two cell models, in the
        solver's dtype and device.
        """
        st = self.tissue_model.initial_state(self.n_tissue, dtype=self.dtype, device=self.device)
        sp_ = self.purkinje_model.initial_state(self.n_purkinje, dtype=self.dtype, device=self.device)
        return st, sp_

    def run(
        self,
        t_end: float,
        state=None,
        vm_every: float | None = None,
        progress: bool = False,
        stop_when_activated: bool = False,
        threads: int | None = None,
        stop_when_quiet: float | None = None,
        checkpoint=None,
        checkpoint_every_s: float = 60.0,
    ) -> CoupledResult:
        """Simulate ``t_end`` ms from ``state`` = (tissue (S_t, n_t), Purkinje (S_p, n_p)) (default:
        resting states). ``vm_every`` ms: store Vm frames; ``stop_when_activated``: stop once every
        tissue cell and element has activated and stimuli are over; ``stop_when_quiet``: stop once
        stimuli are over, some tissue cell has activated and none has for this many ms (whatever the
        Purkinje branches do); ``threads``: torch intra-op threads for this run only (default: leave the
        process setting alone); ``checkpoint``: a file the run's whole state is written to every
        ``checkpoint_every_s`` s of wall time and continued from, bit-identically, by a run that
        finds it (as :meth:`MonodomainSolver.run`; deleted when the run finishes). The steps are
        driven by :func:`purkinfer.monodomain.timeloop.time_loop`."""
        if threads is not None and not (isinstance(threads, int) and threads >= 1):
            raise ConfigError(f"{where('CoupledSolver.run', 'threads')}: expected None or an int >= 1, got {threads!r}")
        with thread_limits(threads):
            run = _CoupledRun(self, state)
            loop = time_loop(
                run,
                t_end,
                self.dt,
                "CoupledSolver.run",
                vm_every=vm_every,
                progress=progress,
                stop_when_activated=stop_when_activated,
                stop_when_quiet=stop_when_quiet,
                checkpoint=checkpoint,
                checkpoint_every_s=checkpoint_every_s,
            )
        nt = self.n_tissue
        a = run.act.cpu().numpy()
        fr = np.asarray(loop.frames) if loop.frames else np.zeros((0, nt + self.n_purkinje))
        return CoupledResult(
            a[:nt],
            a[nt:],
            np.asarray(loop.frame_t),
            fr[:, :nt],
            fr[:, nt:],
            run.st,
            run.spk,
            self.links,
            loop.steps * self.dt,
            loop.steps,
            loop.cg_iterations,
            loop.wall_s,
            loop.timings,
            self.purkinje,
        )


class _CoupledRun:
    """The state of one :meth:`CoupledSolver.run`, advanced step by step by
    :func:`~purkinfer.monodomain.timeloop.time_loop` (see its module docstring for the methods):
    both ionic states, the shared potentials ``v`` (n_t + n_p) mV and the activation times."""

    def __init__(self, solver: CoupledSolver, state):
        self.solver = solver
        mt, mp = solver.tissue_model, solver.purkinje_model
        nt, npk = solver.n_tissue, solver.n_purkinje
        if state is None:
            st, spk = solver.initial_state()
        else:
            st = torch.as_tensor(state[0], dtype=solver.dtype, device=solver.device).clone()
            spk = torch.as_tensor(state[1], dtype=solver.dtype, device=solver.device).clone()
            mt.check_state(st, "initial tissue state")
            mp.check_state(spk, "initial Purkinje state")
            if st.shape[1] != nt or spk.shape[1] != npk:
                raise SimulationError(
                    f"{where('initial state', 'state')}: expected {nt} tissue cells and {npk} "
                    f"Purkinje elements, got {st.shape[1]} and {spk.shape[1]}"
                )
        self.label = "coupled monodomain"
        self.t_last = max(solver.schedule_t.t_last, solver.schedule_p.t_last)
        self.quiet_cells = nt  # the quiet rule watches the tissue only
        self.vt, self.vp = mt.v_index, mp.v_index
        self.st, self.spk = st, spk
        self.act = torch.full((nt + npk,), math.inf, dtype=torch.float64, device=solver.device)
        self.v = torch.cat([st[self.vt].to(torch.float64), spk[self.vp].to(torch.float64)])

    def advance(self, k: int, last: bool) -> tuple[float, float, int]:
        sv, vt, vp = self.solver, self.vt, self.vp
        nt, dt, thr = sv.n_tissue, sv.dt, sv.threshold
        t = k * dt
        t0 = time.perf_counter()
        before = (self.st, self.spk)  # the step returns new tensors: these stay the states it started from
        stims = (sv.schedule_t.current(t), sv.schedule_p.current(t))
        self.st = sv._step_t(self.st, stims[0], dt)
        self.spk = sv._step_p(self.spk, stims[1], dt)
        vstar = torch.cat([self.st[vt].to(torch.float64), self.spk[vp].to(torch.float64)])
        t1 = time.perf_counter()
        sv._check_states(self.st, self.spk, vstar, t, t + dt, "the ionic step", before, stims)
        b = sv._cap * vstar
        if sv._J is not None:
            b = b + dt * sv._J(vstar)
        v_new, it = sv._pcg(b, vstar)
        if not bool((v_new.abs() <= sv.v_bound).all()):
            sv._check_states(self.st, self.spk, v_new, t, t + dt, "diffusion and PMJ coupling", before, stims)
        self.st[vt] = v_new[:nt].to(self.st.dtype)
        self.spk[vp] = v_new[nt:].to(self.spk.dtype)
        v = self.v
        new = torch.isinf(self.act) & (v_new >= thr) & (v < thr)
        frac = ((thr - v) / (v_new - v)).clamp(0.0, 1.0)
        self.act = torch.where(new, t + dt * frac, self.act)
        self.v = v_new
        return t1 - t0, time.perf_counter() - t1, it

    def frame(self) -> np.ndarray:
        return self.v.cpu().numpy().copy()

    def waiting(self) -> tuple[torch.Tensor, torch.Tensor]:
        waiting = torch.isinf(self.act)
        return waiting, waiting[: self.solver.n_tissue]

    def signature(self, n_steps: int, vm_stride: int | None) -> dict:
        sv = self.solver
        return {
            "n_tissue": sv.n_tissue,
            "n_purkinje": sv.n_purkinje,
            "dt": sv.dt,
            "n_steps": n_steps,
            "vm_stride": vm_stride,
            "models": (sv.tissue_model.name, sv.purkinje_model.name),
            "threshold": sv.threshold,
            "operator": sv._operator_digest,
            "stimuli": digest(
                *(getattr(sch, f) for sch in (sv.schedule_t, sv.schedule_p) for f in ("cells", "start", "end", "amplitude"))
            ),
        }

    def snapshot(self) -> dict:
        return {"st": self.st, "spk": self.spk, "act": self.act, "v": self.v}

    def restore(self, saved: dict) -> None:
        self.st, self.spk, self.act, self.v = saved["st"], saved["spk"], saved["act"], saved["v"]

    def finish(self, steps: int) -> None:
        sv = self.solver
        mt, mp = sv.tissue_model, sv.purkinje_model
        mt.check_state(self.st, f"{mt.name} tissue state at t={steps * sv.dt:.3f} ms")
        mp.check_state(self.spk, f"{mp.name} Purkinje state at t={steps * sv.dt:.3f} ms")


class _NoTissue(CellModel):
    """Placeholder tissue model of a Purkinje-only run (no cells)."""

    name = "no tissue"
    state_names = ("V",)

    def initial_state(self, n_cells, dtype=None, device=None):
        return torch.zeros(1, n_cells, dtype=dtype or torch.float64, device=device)

    def step(self, state, i_stim, dt):
        return state


def _matvec(m: sp.csr_matrix, device, threads: bool = False):
    """``v -> m @ v`` for float64 vectors on ``device``. On a CPU, unless ``threads``, it is scipy's
    single-threaded CSR product on the tensor's memory: torch's CSR product splits even a 60-row
    matrix across OpenMP threads, which on a loaded 2-core machine made each product ~400x slower
    than one thread; a whole heart's tissue block (``threads``) takes torch's threaded product."""
    m = m.tocsr()
    m.sum_duplicates()
    m.sort_indices()
    if torch.device(device).type == "cpu" and not threads:
        return lambda v: torch.from_numpy(m @ v.contiguous().numpy())
    t = _torch_csr(m, device)
    return lambda v: t @ v


def _torch_csr(m: sp.csr_matrix, device) -> torch.Tensor:
    m = m.tocsr()
    m.sum_duplicates()
    m.sort_indices()
    idx = torch.int32 if m.nnz < 2**31 - 1 else torch.int64
    return csr_tensor(
        torch.from_numpy(m.indptr.astype(np.int64)).to(idx),
        torch.from_numpy(m.indices.astype(np.int64)).to(idx),
        torch.from_numpy(m.data.astype(np.float64)),
        m.shape,
    ).to(device)


__all__ = ["N_PMJ", "R_PMJ", "CoupledResult", "CoupledSolver", "PMJLinks", "Stimulus", "link_pmjs", "transitional_patches"]
