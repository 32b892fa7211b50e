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

import hashlib
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import ConfigError, SimulationError, where
from ..progress import Progress
from .cells.base import CellModel
from .grid import VoxelGrid
from .operators import CHI, CM, Conductivity, DiffusionOperator, build_operator, pcg
from .stimuli import Stimulus, StimulusSchedule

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

    def __init__(self, grid: VoxelGrid, cell_model: CellModel, conductivity, stimuli=(),
                 dt: float = 0.01, diffusion: str = "implicit", threshold: float = -40.0,
                 chi: float = CHI, cm: float = CM, dtype=torch.float64, device=None,
                 compile: bool = False, cg_rtol: float = 1e-8, cg_maxiter: int = 200,
                 v_bound: float = 400.0, threads: int | str | None = None, ionic_chunk: int | str | None = "auto"):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"{where('MonodomainSolver', 'dt')}: expected a positive time step in ms, got {dt}")
        if diffusion not in ("implicit", "explicit"):
            raise ConfigError(f"{where('MonodomainSolver', 'diffusion')}: expected 'implicit' or 'explicit', "
                              f"got {diffusion!r}")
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
            raise ConfigError(f"{where('MonodomainSolver', 'conductivity')}: expected a Conductivity or "
                              f"DiffusionOperator, got {type(conductivity).__name__}")
        if op.n_cells != grid.n_cells:
            raise ConfigError(f"{where('MonodomainSolver', 'conductivity')}: operator has {op.n_cells} rows, "
                              f"grid has {grid.n_cells} cells")
        self.operator = op
        if diffusion == "explicit" and self.dt > op.explicit_dt_limit:
            raise SimulationError(
                f"{where('MonodomainSolver', 'dt')}: explicit diffusion is unstable for dt={self.dt} ms; "
                f"the limit for this grid and conductivity is {op.explicit_dt_limit:.4g} ms "
                "(use diffusion='implicit' or a smaller dt)")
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
        fused, post = _step_functions(cell_model.step, cell_model.v_index, self.dt, self.threshold,
                                      self.v_bound)
        self._fused = torch.compile(fused, dynamic=False) if compile else fused
        self._post = post
        if threads == "auto":
            threads = 1 if (self.device.type == "cpu" and grid.n_cells < SMALL_GRID_CELLS) else None
        if threads is not None and not (isinstance(threads, int) and threads >= 1):
            raise ConfigError(f"{where('MonodomainSolver', 'threads')}: expected 'auto', None or an int >= 1, "
                              f"got {threads!r}")
        self.threads = threads
        if ionic_chunk == "auto":
            ionic_chunk = 32768 if (self.device.type == "cpu" and cell_model.independent_cells) else None
        if ionic_chunk is not None and not (isinstance(ionic_chunk, int) and ionic_chunk >= 1):
            raise ConfigError(f"{where('MonodomainSolver', 'ionic_chunk')}: expected 'auto', None or an int >= 1, "
                              f"got {ionic_chunk!r}")
        n = grid.n_cells
        # Equal blocks, the last one overlapping its neighbour (the step is a pure function of each
        # cell's state, so a cell stepped twice gets the same value): one compiled shape.
        self._chunks = None if ionic_chunk is None or n <= 2 * ionic_chunk else \
            [(a, a + ionic_chunk) for a in range(0, n - ionic_chunk, ionic_chunk)] + [(n - ionic_chunk, n)]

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
            new[:, a:b], act_new[a:b], bd, bi = self._fused(state[:, a:b], i_stim[a:b] if per_cell else i_stim,
                                                            self.dt, act[a:b], v_old[a:b], t_prev)
            bad_diff, bad_ion = bad_diff | bd, bad_ion | bi
        return new, act_new, bad_diff, bad_ion

    def _check_v(self, v: torch.Tensor, t0: float, t1: float, stage: str) -> None:
        bad = ~(v.abs() <= self.v_bound)
        if bool(bad.any()):
            cell = int(torch.nonzero(bad)[0])
            raise SimulationError(
                f"{where(self.model.name, 'V')}: simulation diverged between t={t0:.3f} and t={t1:.3f} ms "
                f"at cell {cell} (centre {self.grid.centres[cell].round(3).tolist()} mm, V={float(v[cell]):.4g} mV, "
                f"after {stage}); reduce dt or check the conductivities, stimulus and state")

    def initial_state(self) -> torch.Tensor:
        return self.model.initial_state(self.grid.n_cells, dtype=self.dtype, device=self.device)

    def run(self, t_end: float, *args, **kwargs) -> MonodomainResult:
        """Simulate ``t_end`` ms; see :meth:`_run` for the arguments."""
        if self.threads is None or self.threads == torch.get_num_threads():
            return self._run(t_end, *args, **kwargs)
        before = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            return self._run(t_end, *args, **kwargs)
        finally:
            torch.set_num_threads(before)

    def _run(self, t_end: float, state: torch.Tensor | None = None, vm_every: float | None = None,
            trace_cells=None, check_every: int | None = None, progress: bool = False,
            stop_when_activated: bool = False, stop_when_quiet: float | None = None,
            checkpoint=None, checkpoint_every_s: float = 60.0) -> MonodomainResult:
        """Simulate ``t_end`` ms from ``state`` (default: the model's resting state).

        Args:
            vm_every: store full Vm frames every this many ms (for VTU snapshots and the ECG).
            trace_cells: cells whose Vm is recorded at every step.
            check_every: divergence check interval in steps (1 on CPU, 20 on GPUs by default).
            stop_when_activated: stop as soon as every cell has activated and stimuli are over.
            stop_when_quiet: stop once stimuli are over, some cell has activated, and none has for
                this many ms (a whole heart with cells no front reaches).
            checkpoint: a file path: the run's whole state (ionic state, activation times, frames,
                traces, counters) is written there every ``checkpoint_every_s`` seconds of wall time
                (atomically), a run that finds the file continues from it (bit-identical to an
                uninterrupted run), and a finished run deletes it. The file must come from the same
                solver set-up and arguments; a mismatch is an error naming the field.
        """
        if not (math.isfinite(t_end) and t_end > 0):
            raise ConfigError(f"{where('MonodomainSolver.run', 't_end')}: expected a positive time in ms, got {t_end}")
        model, dt, n = self.model, self.dt, self.grid.n_cells
        if state is None:
            state = self.initial_state()
        else:
            state = torch.as_tensor(state, dtype=self.dtype, device=self.device).clone()
            model.check_state(state, "initial state")
            if state.shape[1] != n:
                raise SimulationError(f"{where('initial state', 'state')}: expected {n} cells, got {state.shape[1]}")
        vi = model.v_index
        n_steps = round(t_end / dt)
        check_every = check_every or (1 if self.device.type == "cpu" else 20)
        act = torch.full((n,), math.inf, dtype=torch.float64, device=self.device)
        vm_stride = None if not vm_every else max(1, round(vm_every / dt))
        frames, frame_t = [], []
        tcells = None if trace_cells is None else torch.as_tensor(np.asarray(trace_cells), dtype=torch.int64,
                                                                   device=self.device)
        traces = []
        if vm_stride:
            frames.append(state[vi].detach().cpu().numpy().copy())
            frame_t.append(0.0)
        cg_total = 0
        t_ion = t_diff = 0.0
        wall0 = time.perf_counter()
        last_ok = 0.0
        # progress=True: a bar on a terminal, a log line every 100 steps otherwise
        bar = Progress("auto", desc="monodomain", total=n_steps, unit="step", log_every=100) if progress else None
        steps = 0
        quiet = Quiet(n)
        # The activation-time update and the divergence flag of step k-1's diffusion are computed
        # inside step k's (compiled) ionic call, one call per step; the update is idempotent, so
        # it is applied once more (eagerly) wherever the up-to-date times are needed.
        t_prev = torch.zeros((), dtype=torch.float64, device=self.device)
        v_old = state[vi].to(torch.float64)  # V at the start of the previous step (none yet: no crossing)
        v64 = v_old
        check_prev = False
        k_start = 0
        signature = None
        if checkpoint is not None:
            signature = {"n_cells": n, "dt": dt, "n_steps": n_steps, "vm_stride": vm_stride, "model": model.name,
                         "state_shape": tuple(state.shape), "threshold": self.threshold,
                         "trace_cells": None if tcells is None else tcells.cpu().numpy().tolist(),
                         "conductivity": _digest(self._A.values()),
                         "stimuli": _digest(self.schedule.cells, self.schedule.start, self.schedule.end,
                                            self.schedule.amplitude)}
        if checkpoint is not None and Path(checkpoint).is_file():
            saved = _load_checkpoint(Path(checkpoint), signature)
            k_start, state, act, v_old = saved["k"] + 1, saved["state"], saved["act"], saved["v_old"]
            t_prev.fill_(saved["t_prev"])
            check_prev, last_ok, cg_total, steps = saved["check_prev"], saved["last_ok"], saved["cg_total"], saved["steps"]
            frames, frame_t, traces = saved["frames"], saved["frame_t"], saved["traces"]
            quiet.count, quiet.since = saved["quiet"]
            t_ion, t_diff = saved["timings"]
            v64 = state[vi].to(torch.float64)
            if bar is not None:
                bar.update(k_start)
        saved_at = time.perf_counter()
        ring = None if self._chunks is None else [torch.empty_like(state) for _ in range(3)]
        for k in range(k_start, n_steps):
            t = k * dt
            v_prev = state[vi].to(torch.float64)  # a view for float64: the ionic step returns a new state
            i_stim = self.schedule.current(t)
            t0 = time.perf_counter()
            # Chunked: three state buffers in turn (step k writes the one that neither its input nor
            # the V of step k-1 lives in); a fresh whole-heart state every step costs as much again
            # in page faults as the ionic arithmetic.
            new = None if ring is None else ring[k % 3]
            state, act, bad_diff, bad_ion = self._ionic(state, i_stim, act, v_old, t_prev, new)
            t1 = time.perf_counter()
            if check_prev:
                if bool(bad_diff):
                    self._check_v(v_prev, last_ok, k * dt, "diffusion")
                last_ok = k * dt
            checking = (k + 1) % check_every == 0 or k == n_steps - 1
            if checking and bool(bad_ion):
                # Before diffusion, so a NaN is reported at the cell that produced it (one implicit
                # solve would spread it everywhere).
                self._check_v(state[vi], last_ok, (k + 1) * dt, "the ionic step")
            v_new, it = self._diffuse(state[vi])
            state[vi] = v_new
            t_diff += time.perf_counter() - t1
            t_ion += t1 - t0
            cg_total += it
            steps += 1
            v64 = v_new.to(torch.float64)
            t_prev.fill_(t)
            v_old = v_prev
            check_prev = checking
            if tcells is not None:
                traces.append(v64[tcells].cpu().numpy().copy())
            if vm_stride and (k + 1) % vm_stride == 0:
                frames.append(v_new.detach().cpu().numpy().copy())
                frame_t.append((k + 1) * dt)
            if bar is not None and (k + 1) % 100 == 0:
                bar.update(100)
            if (stop_when_activated or stop_when_quiet) and t > self.schedule.t_last and (k + 1) % 50 == 0:
                act_now, _ = self._post(act, v_old, v64, t_prev)
                waiting = torch.isinf(act_now)
                if stop_when_activated and not bool(waiting.any()):
                    break
                if stop_when_quiet and quiet.update(int(waiting.sum()), t) >= stop_when_quiet:
                    break
            if checkpoint is not None and time.perf_counter() - saved_at >= checkpoint_every_s:
                _save_checkpoint(Path(checkpoint), {
                    "signature": signature, "k": k, "state": state, "act": act, "v_old": v_old,
                    "t_prev": float(t_prev), "check_prev": check_prev, "last_ok": last_ok, "cg_total": cg_total,
                    "steps": steps, "frames": frames, "frame_t": frame_t, "traces": traces,
                    "quiet": (quiet.count, quiet.since), "timings": (t_ion, t_diff)})
                saved_at = time.perf_counter()
        if steps:
            act, bad_diff = self._post(act, v_old, v64, t_prev)
            if check_prev and bool(bad_diff):
                self._check_v(v64, last_ok, steps * dt, "diffusion")
        if bar is not None:
            bar.close()
        model.check_state(state, f"{model.name} state at t={steps * dt:.3f} ms")
        wall = time.perf_counter() - wall0
        if checkpoint is not None:
            Path(checkpoint).unlink(missing_ok=True)
        return MonodomainResult(
            activation_times=act.cpu().numpy(), t_end=steps * dt,
            vm_times=np.asarray(frame_t), vm=np.asarray(frames) if frames else np.zeros((0, n)),
            trace_cells=np.zeros(0, np.int64) if tcells is None else tcells.cpu().numpy(),
            traces=np.asarray(traces) if traces else np.zeros((0, 0)),
            state=state, cg_iterations=cg_total, wall_s=wall, steps=steps,
            timings={"ionic_s": t_ion, "diffusion_s": t_diff})


def _digest(*tensors) -> str:
    """A fingerprint of tensors' values (the operator, the stimuli) for checkpoint signatures."""
    h = hashlib.sha1()
    for t in tensors:
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _save_checkpoint(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(data, tmp)
    os.replace(tmp, path)


def _load_checkpoint(path: Path, signature: dict) -> dict:
    try:
        data = torch.load(path, weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same error to the user
        raise ConfigError(f"{where(str(path), 'checkpoint')}: cannot read the monodomain checkpoint ({exc}); "
                          "delete it to start the run afresh") from None
    saved = data.get("signature", {}) if isinstance(data, dict) else {}
    for key, value in signature.items():
        if saved.get(key) != value:
            raise ConfigError(f"{where(str(path), key)}: the checkpoint was written by another run ({key} = "
                              f"{saved.get(key)!r}, this run {value!r}); delete it or use another path")
    return data


class Quiet:
    """How long (ms) the count of cells still waiting to activate has not changed, counted from the
    first activation (a front still on its way, e.g. along a Purkinje network, is not quiet)."""

    def __init__(self, n_cells: int):
        self.n, self.count, self.since = n_cells, -1, 0.0

    def update(self, waiting: int, t: float) -> float:
        if waiting >= self.n:
            return 0.0
        if waiting != self.count:
            self.count, self.since = waiting, t
        return t - self.since


def _int32_csr(m: torch.Tensor) -> torch.Tensor:
    """The same CSR matrix with int32 row/column indices where they fit: the CPU mat-vec is ~30 %
    faster (same products, same summation order, bit-identical result)."""
    if m.layout != torch.sparse_csr or m.values().numel() >= 2**31 - 1 or m.shape[0] >= 2**31 - 1:
        return m
    return torch.sparse_csr_tensor(m.crow_indices().to(torch.int32), m.col_indices().to(torch.int32),
                                   m.values(), m.shape)


def _step_functions(step, vi: int, dt: float, thr: float, v_bound: float):
    """The fused elementwise work of a time step (constants bound here so ``torch.compile`` sees them).

    ``post(act, v_prev, v_new, t)`` -> (activation times (n,) ms with the first upward crossing of
    ``thr`` between ``v_prev`` and ``v_new`` over [t, t + dt] added, linearly interpolated; 0-dim
    bool: some ``v_new`` non-finite or beyond ±``v_bound``). ``t`` is a 0-dim float64 tensor, so a
    compiled function is not re-specialised per step. Idempotent in ``act``.

    ``fused(state, i_stim, dt, act, v_prev, t)`` -> (state after one ionic step, ``post`` of the
    previous step with ``v_new`` = the incoming V, the ionic step's own divergence flag).
    """

    def post(act, v_prev, v_new, t):
        new = torch.isinf(act) & (v_new >= thr) & (v_prev < thr)
        frac = ((thr - v_prev) / (v_new - v_prev)).clamp(0.0, 1.0)
        return torch.where(new, t + dt * frac, act), (~(v_new.abs() <= v_bound)).any()

    def fused(state, i_stim, dt_, act, v_prev, t):
        act, bad_prev = post(act, v_prev, state[vi].to(torch.float64), t)
        new = step(state, i_stim, dt_)
        return new, act, bad_prev, (~(new[vi].abs() <= v_bound)).any()

    return fused, post


def simulate(grid: VoxelGrid, cell_model: CellModel, conductivity, stimuli: list[Stimulus], t_end: float,
             **kwargs) -> MonodomainResult:
    """One-call convenience: build a :class:`MonodomainSolver` and run it for ``t_end`` ms.
    Keyword arguments go to the solver, or to :meth:`MonodomainSolver.run` for ``vm_every``,
    ``trace_cells``, ``check_every``, ``progress``, ``stop_when_activated``."""
    run_keys = {"vm_every", "trace_cells", "check_every", "progress", "stop_when_activated", "stop_when_quiet", "state",
                "checkpoint", "checkpoint_every_s"}
    run_kw = {k: kwargs.pop(k) for k in list(kwargs) if k in run_keys}
    return MonodomainSolver(grid, cell_model, conductivity, stimuli, **kwargs).run(t_end, **run_kw)
