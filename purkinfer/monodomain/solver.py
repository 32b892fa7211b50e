"""Monodomain time stepping: Godunov operator splitting of reaction and diffusion.

Each step of ``dt`` ms: (1) the ionic model advances every cell at once (Rush–Larsen, with the
stimulus current), (2) diffusion ``dV/dt = −A V`` advances V either by backward Euler
(``(I + dt·A) V⁺ = V*``, Jacobi-preconditioned CG in torch — the MonoAlg3D scheme) or by forward
Euler (allowed only below the operator's stability limit). The activation time of a cell is the
first upward crossing of ``threshold`` (mV), linearly interpolated inside the step. A step that
leaves V non-finite or outside ±``v_bound`` mV stops the run with a :class:`SimulationError` that
names the time and the cell.

Implicit diffusion is the default: it is unconditionally stable (a 0.1 mm Purkinje cable at
~1.5 S/m needs dt < 0.005 ms explicitly), it is the MonoAlg3D scheme the paper used, and at the
paper's dt it needs only a few CG iterations per step, so the ionic update dominates the step
(``experiments/benchmarks/monodomain.py`` reports the split).

Per-step overhead matters at a few thousand cells: the divergence flags and the activation-time
update ride in the same (compiled) call as the ionic step, the PCG updates its vectors in place
with one host sync per iteration, the CSR indices are int32 and the stimulus field is reused while
the set of active pulses is unchanged.

Threads: the solver leaves torch's intra-op thread count alone unless ``threads`` is given. On a
CPU below ~20 000 cells one thread is usually fastest (per-op work is too small to split, and on a
busy machine OpenMP barriers can make each small op orders of magnitude slower); pass
``threads=1`` or ``threads="auto"`` to opt in for the duration of :meth:`MonodomainSolver.run`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import ConfigError, SimulationError, where
from ..threads import thread_limits
from .cells.base import CellModel, stable_step, stiffest_rate
from .grid import VoxelGrid
from .operators import CHI, CM, Conductivity, DiffusionOperator, build_operator, csr_tensor, pcg
from .stimuli import Stimulus, StimulusSchedule
from .timeloop import digest, numerical_fault, time_loop

#: Below this many cells a CPU run keeps one thread: OpenMP synchronisation outweighs the work.
SMALL_GRID_CELLS = 20000


@dataclass
class MonodomainResult:
    """What a run returns.

    Attributes:
        activation_times: (n_cells,) ms, first upward crossing of the threshold; ``inf`` where the
            cell never activated.
        t_end: simulated time, ms.
        vm_times: (T,) ms of the stored Vm frames; vm: (T, n_cells) mV (empty unless requested).
        trace_cells: cells whose Vm was recorded every step; traces: (steps, len(trace_cells)) mV.
        state: (S, n_cells) final ionic state.
        cg_iterations: total CG iterations (implicit diffusion).
        wall_s: wall time of the run (s); steps: steps taken.
    """

    activation_times: np.ndarray
    t_end: float
    vm_times: np.ndarray
    vm: np.ndarray
    trace_cells: np.ndarray
    traces: np.ndarray
    state: torch.Tensor
    cg_iterations: int = 0
    wall_s: float = 0.0
    steps: int = 0
    timings: dict = field(default_factory=dict)

    @property
    def cell_steps_per_s(self) -> float:
        """Throughput: cells × steps per second of wall time."""
        return self.state.shape[1] * self.steps / max(self.wall_s, 1e-12)


class MonodomainSolver:
    """Monodomain on a :class:`VoxelGrid` with one ionic model for all cells.

    Args:
        grid: the voxel grid.
        cell_model: a :class:`~purkinfer.monodomain.cells.CellModel`.
        conductivity: :class:`Conductivity` (S/m) or a prebuilt :class:`DiffusionOperator`.
        stimuli: iterable of :class:`Stimulus` (µA/µF, positive depolarising).
        dt: time step, ms (default 0.01, as the paper).
        diffusion: ``"implicit"`` (backward Euler + PCG) or ``"explicit"`` (forward Euler; raises
            when dt exceeds the stability limit).
        threshold: activation threshold, mV.
        chi, cm: surface-to-volume ratio (mm⁻¹) and capacitance (µF/mm²).
        dtype: floating type of the state and of V (float64 default).
        compile: wrap the ionic step in ``torch.compile`` (fuses the ~300 elementwise ops).
        cg_rtol, cg_maxiter: PCG relative-residual tolerance and iteration cap.
        v_bound: |V| above this (mV) counts as divergence.
        threads: opt-in torch intra-op thread count during :meth:`run` (restored afterwards):
            an int, or ``"auto"`` (one thread on a CPU below 20 000 cells, else unchanged).
            Default ``None``: leave the process-wide setting alone.
        ionic_chunk: cells per ionic call. A detailed model's compiled step makes several passes
            over its ~20-40 state rows, which fall out of the CPU cache on a whole heart (TT06 and
            ToR-ORd are ~2x slower per cell above ~10^5 cells); stepping blocks of this many cells
            keeps them in cache. ``"auto"``: 32768 on a CPU for models whose cells are independent
            (not the transmural ones, whose step needs all labels), else one call. ``None``: one call.
    """

    def __init__(
        self,
        grid: VoxelGrid,
        cell_model: CellModel,
        conductivity,
        stimuli=(),
        dt: float = 0.01,
        diffusion: str = "implicit",
        threshold: float = -40.0,
        chi: float = CHI,
        cm: float = CM,
        dtype=torch.float64,
        device=None,
        compile: bool = False,
        cg_rtol: float = 1e-8,
        cg_maxiter: int = 200,
        v_bound: float = 400.0,
        threads: int | str | None = None,
        ionic_chunk: int | str | None = "auto",
    ):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"{where('MonodomainSolver', 'dt')}: expected a positive time step in ms, got {dt}")
        if diffusion not in ("implicit", "explicit"):
            raise ConfigError(f"{where('MonodomainSolver', 'diffusion')}: expected 'implicit' or 'explicit', got {diffusion!r}")
        self.grid = grid
        self.model = cell_model
        self.dt = float(dt)
        self.diffusion = diffusion
        self.threshold = float(threshold)
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        if isinstance(conductivity, DiffusionOperator):
            op = conductivity
        elif isinstance(conductivity, Conductivity):
            op = build_operator(grid, conductivity, chi=chi, cm=cm)
        else:
            raise ConfigError(
                f"{where('MonodomainSolver', 'conductivity')}: expected a Conductivity or "
                f"DiffusionOperator, got {type(conductivity).__name__}"
            )
        if op.n_cells != grid.n_cells:
            raise ConfigError(
                f"{where('MonodomainSolver', 'conductivity')}: operator has {op.n_cells} rows, grid has {grid.n_cells} cells"
            )
        self.operator = op
        if diffusion == "explicit" and self.dt > op.explicit_dt_limit:
            raise SimulationError(
                f"{where('MonodomainSolver', 'dt')}: explicit diffusion is unstable for dt={self.dt} ms; "
                f"the limit for this grid and conductivity is {op.explicit_dt_limit:.4g} ms "
                "(use diffusion='implicit' or a smaller dt)"
            )
        # Diffusion is solved in float64 (as TorchCor), whatever the ionic dtype.
        self._A = _int32_csr(op.matrix.to(device=self.device, dtype=torch.float64))
        if diffusion == "implicit":
            sysm = op.implicit_system(self.dt)
            self._M = _int32_csr(sysm.to(device=self.device, dtype=torch.float64))
            self._inv_diag = 1.0 / (1.0 + self.dt * op.diagonal.to(self.device, torch.float64))
        self.schedule = StimulusSchedule(list(stimuli), grid.n_cells, dtype=dtype, device=self.device)
        self.cg_rtol = float(cg_rtol)
        self.cg_maxiter = int(cg_maxiter)
        self.v_bound = float(v_bound)
        # The per-step elementwise work outside the ionic model (divergence flags, activation-time
        # update) is fused into two functions, compiled with the ionic step when ``compile``: at a
        # few thousand cells a step is ~0.5 ms and each eager op costs 1-2 µs of dispatch.
        self._step_fn = cell_model.step
        cell_model.prepare(self.dt, dtype, self.device)
        fused, post = _step_functions(cell_model.step, cell_model.v_index, self.dt, self.threshold, self.v_bound)
        self._fused = torch.compile(fused, dynamic=False) if compile else fused
        self._post = post
        if threads == "auto":
            threads = 1 if (self.device.type == "cpu" and grid.n_cells < SMALL_GRID_CELLS) else None
        if threads is not None and not (isinstance(threads, int) and threads >= 1):
            raise ConfigError(f"{where('MonodomainSolver', 'threads')}: expected 'auto', None or an int >= 1, got {threads!r}")
        self.threads = threads
        if ionic_chunk == "auto":
            ionic_chunk = 32768 if (self.device.type == "cpu" and cell_model.independent_cells) else None
        if ionic_chunk is not None and not (isinstance(ionic_chunk, int) and ionic_chunk >= 1):
            raise ConfigError(
                f"{where('MonodomainSolver', 'ionic_chunk')}: expected 'auto', None or an int >= 1, got {ionic_chunk!r}"
            )
        n = grid.n_cells
        # Equal blocks, the last one overlapping its neighbour (the step is a pure function of each
        # cell's state, so a cell stepped twice gets the same value): one compiled shape.
        self._chunks = (
            None
            if ionic_chunk is None or n <= 2 * ionic_chunk
            else [(a, a + ionic_chunk) for a in range(0, n - ionic_chunk, ionic_chunk)] + [(n - ionic_chunk, n)]
        )

    # ------------------------------------------------------------------ diffusion
    def _pcg(self, b: torch.Tensor, x0: torch.Tensor) -> tuple[torch.Tensor, int]:
        return pcg(self._M, b, x0, self._inv_diag, self.cg_rtol, self.cg_maxiter, "MonodomainSolver")

    def _diffuse(self, v: torch.Tensor) -> tuple[torch.Tensor, int]:
        v64 = v.to(torch.float64)
        if self.diffusion == "explicit":
            return (v64 - self.dt * (self._A @ v64)).to(v.dtype), 0
        # Start from the forward-Euler predictor: one fused matvec that saves ~1 PCG iteration per step.
        x, it = self._pcg(v64, torch.addmv(v64, self._A, v64, alpha=-self.dt))
        return x.to(v.dtype), it

    # ------------------------------------------------------------------ run
    def _ionic(self, state, i_stim, act, v_old, t_prev, new):
        """The fused ionic call (see :func:`_step_functions`); when chunked, per block of cells
        into ``new``, a buffer that is neither ``state`` nor holds ``v_old``."""
        if self._chunks is None:
            return self._fused(state, i_stim, self.dt, act, v_old, t_prev)
        act_new = torch.empty_like(act)
        per_cell = torch.is_tensor(i_stim) and i_stim.ndim == 1
        bad_diff = bad_ion = False
        for a, b in self._chunks:
            new[:, a:b], act_new[a:b], bd, bi = self._fused(
                state[:, a:b], i_stim[a:b] if per_cell else i_stim, self.dt, act[a:b], v_old[a:b], t_prev
            )
            bad_diff, bad_ion = bad_diff | bd, bad_ion | bi
        return new, act_new, bad_diff, bad_ion

    def _check_state(self, state: torch.Tensor, t0: float, t1: float, stage: str, before: torch.Tensor, i_stim) -> None:
        """Raise :class:`NumericalFault` when ``state`` (S, n) has a non-finite entry or V beyond
        ±``v_bound`` mV: the first such cell (lowest index), its variable (V first, else the first
        non-finite row) and the largest stable step estimated at ``before`` (the state the step
        started from; cells already faulty there are left out), see :meth:`stable_dt`."""
        vi = self.model.v_index
        bad = ~torch.isfinite(state)
        bad[vi] |= ~(state[vi].abs() <= self.v_bound)
        cells = bad.any(0)
        if not bool(cells.any()):
            return
        c = int(torch.nonzero(cells)[0])
        row = vi if bool(bad[vi, c]) else int(torch.nonzero(bad[:, c])[0])
        sane = torch.isfinite(before).all(0) & (before[vi].abs() <= self.v_bound)
        est, limiter = self.stable_dt(before, i_stim, sane)
        name = self.model.state_names[row] if row < len(self.model.state_names) else f"row {row}"
        ijk = self.grid.ijk[c].tolist()
        raise numerical_fault(
            self.model.name,
            t0=t0,
            t1=t1,
            cell=c,
            place=f"cell {c} (grid index {ijk}, centre {self.grid.centres[c].round(3).tolist()} mm)",
            variable="V" if row == vi else name,
            value=float(state[row, c]),
            unit=" mV" if row == vi else "",
            stage=stage,
            dt=self.dt,
            stable_dt=est,
            limiter=limiter,
        )

    def stable_dt(self, state: torch.Tensor, i_stim=0.0, valid: torch.Tensor | None = None) -> tuple[float, str]:
        """The largest stable time step (ms) estimated at ``state`` (S, n), and what sets it.

        The ionic part: ``2 / max |∂F_x/∂x|`` over the cells ``valid`` (default: the finite ones)
        and the rows of the state (:func:`~purkinfer.monodomain.cells.base.stiffest_rate`), the
        forward-Euler stability bound of the stiffest linearised rate (V's sodium current in
        practice). Implicit diffusion (backward Euler) is unconditionally stable and adds nothing;
        explicit diffusion adds its operator's largest eigenvalue bound ``2 / explicit_dt_limit``
        (Gershgorin) to that rate, the bound of forward Euler on the sum.
        """
        rate, row = stiffest_rate(self.model, state, i_stim, self.dt, valid)
        c = int(rate.argmax())
        top = float(rate[c])
        name = self.model.state_names[int(row[c])]
        limiter = f"set by {name} of cell {c}, |dF/d{name}| = {top:.3g}/ms" if top > 0 else "no stiff rate"
        if self.diffusion == "explicit":
            top += 2.0 / self.operator.explicit_dt_limit
            limiter += f", plus explicit diffusion (limit {self.operator.explicit_dt_limit:.3g} ms alone)"
        return stable_step(top), limiter

    def initial_state(self) -> torch.Tensor:
        """(S, n_cells) resting state of the cell model, in the solver's dtype and device."""
        return self.model.initial_state(self.grid.n_cells, dtype=self.dtype, device=self.device)

    def run(
        self,
        t_end: float,
        state: torch.Tensor | None = None,
        vm_every: float | None = None,
        trace_cells=None,
        check_every: int | None = None,
        progress: bool = False,
        stop_when_activated: bool = False,
        stop_when_quiet: float | None = None,
        checkpoint=None,
        checkpoint_every_s: float = 60.0,
    ) -> MonodomainResult:
        """Simulate ``t_end`` ms from ``state`` (default: the model's resting state).

        Args:
            t_end: simulated time, ms (rounded to whole steps of ``dt``).
            state: (S, n_cells) ionic state to start from (default: :meth:`initial_state`).
            vm_every: store full Vm frames every this many ms (for VTU snapshots and the ECG).
            trace_cells: cells whose Vm is recorded at every step.
            check_every: divergence check interval in steps (1 on CPU, 20 on GPUs by default).
            progress: show a progress bar on a terminal (a log line every 100 steps otherwise).
            stop_when_activated: stop as soon as every cell has activated and stimuli are over.
            stop_when_quiet: stop once stimuli are over, some cell has activated, and none has for
                this many ms (a whole heart with cells no front reaches).
            checkpoint: a file path: the run's whole state (ionic state, activation times, frames,
                traces, counters) is written there every ``checkpoint_every_s`` seconds of wall time
                (atomically), a run that finds the file continues from it (bit-identical to an
                uninterrupted run), and a finished run deletes it. The file must come from the same
                solver set-up and arguments; a mismatch is an error naming the field.
            checkpoint_every_s: wall time between checkpoint writes, s.

        The steps are driven by :func:`purkinfer.monodomain.timeloop.time_loop`, with torch's
        intra-op threads set to the solver's ``threads`` meanwhile.
        """
        with thread_limits(self.threads):
            run = _TissueRun(self, state, trace_cells, check_every)
            loop = time_loop(
                run,
                t_end,
                self.dt,
                "MonodomainSolver.run",
                vm_every=vm_every,
                progress=progress,
                stop_when_activated=stop_when_activated,
                stop_when_quiet=stop_when_quiet,
                checkpoint=checkpoint,
                checkpoint_every_s=checkpoint_every_s,
            )
        n = self.grid.n_cells
        return MonodomainResult(
            activation_times=run.act.cpu().numpy(),
            t_end=loop.steps * self.dt,
            vm_times=np.asarray(loop.frame_t),
            vm=np.asarray(loop.frames) if loop.frames else np.zeros((0, n)),
            trace_cells=np.zeros(0, np.int64) if run.tcells is None else run.tcells.cpu().numpy(),
            traces=np.asarray(run.traces) if run.traces else np.zeros((0, 0)),
            state=run.state,
            cg_iterations=loop.cg_iterations,
            wall_s=loop.wall_s,
            steps=loop.steps,
            timings=loop.timings,
        )


class _TissueRun:
    """The state of one :meth:`MonodomainSolver.run`, advanced step by step by
    :func:`~purkinfer.monodomain.timeloop.time_loop` (see its module docstring for the methods).

    The activation-time update and the divergence flag of step k-1's diffusion are computed inside
    step k's (compiled) ionic call, one call per step; the update is idempotent, so it is applied
    once more (eagerly) wherever the up-to-date times are needed (:meth:`waiting`, :meth:`finish`).
    """

    def __init__(self, solver: MonodomainSolver, state, trace_cells, check_every: int | None):
        self.solver = solver
        model, n = solver.model, solver.grid.n_cells
        if state is None:
            state = solver.initial_state()
        else:
            state = torch.as_tensor(state, dtype=solver.dtype, device=solver.device).clone()
            model.check_state(state, "initial state")
            if state.shape[1] != n:
                raise SimulationError(f"{where('initial state', 'state')}: expected {n} cells, got {state.shape[1]}")
        self.label, self.t_last, self.quiet_cells = "monodomain", solver.schedule.t_last, n
        self.vi = model.v_index
        self.check_every = check_every or (1 if solver.device.type == "cpu" else 20)
        self.state = state
        self.act = torch.full((n,), math.inf, dtype=torch.float64, device=solver.device)
        self.tcells = (
            None if trace_cells is None else torch.as_tensor(np.asarray(trace_cells), dtype=torch.int64, device=solver.device)
        )
        self.traces = []
        self.t_prev = torch.zeros((), dtype=torch.float64, device=solver.device)
        self.v_old = state[self.vi].to(torch.float64)  # V at the start of the previous step (none yet: no crossing)
        self.v64 = self.v_old
        self.check_prev = False
        self.pending = None
        self.last_ok = 0.0
        # Chunked: three state buffers in turn (step k writes the one that neither its input nor the
        # V of step k-1 lives in); a fresh whole-heart state every step costs as much again in page
        # faults as the ionic arithmetic.
        self.ring = None if solver._chunks is None else [torch.empty_like(state) for _ in range(3)]

    def advance(self, k: int, last: bool) -> tuple[float, float, int]:
        sv, vi, dt = self.solver, self.vi, self.solver.dt
        t = k * dt
        v_prev = self.state[vi].to(torch.float64)  # a view for float64: the ionic step returns a new state
        i_stim = sv.schedule.current(t)
        t0 = time.perf_counter()
        new = None if self.ring is None else self.ring[k % 3]
        before = self.state  # not overwritten by this step (a fresh tensor, or another ring buffer)
        self.state, self.act, bad_diff, bad_ion = sv._ionic(self.state, i_stim, self.act, self.v_old, self.t_prev, new)
        t1 = time.perf_counter()
        if self.check_prev:
            if bool(bad_diff):
                sv._check_state(before, self.last_ok, k * dt, "diffusion", before, i_stim)
            self.last_ok = k * dt
        # Flags of unchecked steps accumulate (on the device, no sync), so no fault goes unseen.
        self.pending = bad_ion if self.pending is None else self.pending | bad_ion
        checking = (k + 1) % self.check_every == 0 or last
        if checking:
            if bool(self.pending):
                # Before diffusion, so a NaN is reported at the cell that produced it (one implicit
                # solve would spread it everywhere).
                sv._check_state(self.state, self.last_ok, (k + 1) * dt, "the ionic step", before, i_stim)
            self.pending = None
        v_new, it = sv._diffuse(self.state[vi])
        self.state[vi] = v_new
        t2 = time.perf_counter()
        self.v64 = v_new.to(torch.float64)
        self.t_prev.fill_(t)
        self.v_old = v_prev
        self.check_prev = checking
        if self.tcells is not None:
            self.traces.append(self.v64[self.tcells].cpu().numpy().copy())
        return t1 - t0, t2 - t1, it

    def frame(self) -> np.ndarray:
        return self.state[self.vi].detach().cpu().numpy().copy()

    def waiting(self) -> tuple[torch.Tensor, torch.Tensor]:
        act_now, _ = self.solver._post(self.act, self.v_old, self.v64, self.t_prev)
        waiting = torch.isinf(act_now)
        return waiting, waiting

    def signature(self, n_steps: int, vm_stride: int | None) -> dict:
        sv = self.solver
        return {
            "n_cells": sv.grid.n_cells,
            "dt": sv.dt,
            "n_steps": n_steps,
            "vm_stride": vm_stride,
            "model": sv.model.name,
            "state_shape": tuple(self.state.shape),
            "threshold": sv.threshold,
            "trace_cells": None if self.tcells is None else self.tcells.cpu().numpy().tolist(),
            "conductivity": digest(sv._A.values()),
            "stimuli": digest(sv.schedule.cells, sv.schedule.start, sv.schedule.end, sv.schedule.amplitude),
        }

    def snapshot(self) -> dict:
        return {
            "state": self.state,
            "act": self.act,
            "v_old": self.v_old,
            "t_prev": float(self.t_prev),
            "check_prev": self.check_prev,
            "last_ok": self.last_ok,
            "pending": self.pending,
            "traces": self.traces,
        }

    def restore(self, saved: dict) -> None:
        self.state, self.act, self.v_old = saved["state"], saved["act"], saved["v_old"]
        self.t_prev.fill_(saved["t_prev"])
        self.check_prev, self.last_ok, self.traces = saved["check_prev"], saved["last_ok"], saved["traces"]
        self.pending = saved.get("pending")
        self.v64 = self.state[self.vi].to(torch.float64)

    def finish(self, steps: int) -> None:
        sv, model = self.solver, self.solver.model
        if steps:
            self.act, bad_diff = sv._post(self.act, self.v_old, self.v64, self.t_prev)
            if self.check_prev and bool(bad_diff):
                sv._check_state(self.state, self.last_ok, steps * sv.dt, "diffusion", self.state, 0.0)
        model.check_state(self.state, f"{model.name} state at t={steps * sv.dt:.3f} ms")


def _int32_csr(m: torch.Tensor) -> torch.Tensor:
    """The same CSR matrix with int32 row/column indices where they fit: the CPU mat-vec is ~30 %
    faster (same products, same summation order, bit-identical result)."""
    if m.layout != torch.sparse_csr or m.values().numel() >= 2**31 - 1 or m.shape[0] >= 2**31 - 1:
        return m
    return csr_tensor(m.crow_indices().to(torch.int32), m.col_indices().to(torch.int32), m.values(), m.shape)


def _step_functions(step, vi: int, dt: float, thr: float, v_bound: float):
    """The fused elementwise work of a time step (constants bound here so ``torch.compile`` sees them).

    ``post(act, v_prev, v_new, t)`` -> (activation times (n,) ms with the first upward crossing of
    ``thr`` between ``v_prev`` and ``v_new`` over [t, t + dt] added, linearly interpolated; 0-dim
    bool: some ``v_new`` non-finite or beyond ±``v_bound``). ``t`` is a 0-dim float64 tensor, so a
    compiled function is not re-specialised per step. Idempotent in ``act``.

    ``fused(state, i_stim, dt, act, v_prev, t)`` -> (state after one ionic step, ``post`` of the
    previous step with ``v_new`` = the incoming V, the ionic step's own fault flag: a non-finite
    entry anywhere in the new state, or V beyond ±``v_bound``).
    """

    def post(act, v_prev, v_new, t):
        new = torch.isinf(act) & (v_new >= thr) & (v_prev < thr)
        frac = ((thr - v_prev) / (v_new - v_prev)).clamp(0.0, 1.0)
        return torch.where(new, t + dt * frac, act), (~(v_new.abs() <= v_bound)).any()

    def fused(state, i_stim, dt_, act, v_prev, t):
        act, bad_prev = post(act, v_prev, state[vi].to(torch.float64), t)
        new = step(state, i_stim, dt_)
        return new, act, bad_prev, (~(new[vi].abs() <= v_bound)).any() | ~torch.isfinite(new).all()

    return fused, post


def simulate(
    grid: VoxelGrid, cell_model: CellModel, conductivity, stimuli: list[Stimulus], t_end: float, **kwargs
) -> MonodomainResult:
    """One-call convenience: build a :class:`MonodomainSolver` and run it for ``t_end`` ms.
    Keyword arguments go to the solver, or to :meth:`MonodomainSolver.run` for ``vm_every``,
    ``trace_cells``, ``check_every``, ``progress``, ``stop_when_activated``."""
    run_keys = {
        "vm_every",
        "trace_cells",
        "check_every",
        "progress",
        "stop_when_activated",
        "stop_when_quiet",
        "state",
        "checkpoint",
        "checkpoint_every_s",
    }
    run_kw = {k: kwargs.pop(k) for k in list(kwargs) if k in run_keys}
    return MonodomainSolver(grid, cell_model, conductivity, stimuli, **kwargs).run(t_end, **run_kw)
