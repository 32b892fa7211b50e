"""The monodomain time loop, written once for every solver: frames, progress, the stop rules,
checkpoints and resumes.

A solver hands :func:`time_loop` a *stepper*, the per-run state of its own equations, which
advances one step at a time; the loop counts the steps, stores the Vm frames, shows progress,
stops a run early by the activation rules and writes and reads the checkpoint of the whole run
(the loop's counters and the stepper's state together), so a run continued from its checkpoint is
bit-identical to an uninterrupted one.

A stepper has:

* ``label`` (progress-bar text), ``t_last`` (ms, the end of the last stimulus pulse) and
  ``quiet_cells`` (how many cells the quiet rule watches);
* ``advance(k, last) -> (ionic_s, diffusion_s, cg_iterations)``: step ``k`` over
  ``[k·dt, (k+1)·dt]`` (``last``: it is the run's final step), with its wall time split into the
  ionic and the diffusion part;
* ``frame() -> (n,) ndarray``: the potentials (mV) to store now;
* ``waiting() -> (mask, quiet mask)``: bool tensors of the cells not yet activated, all of them
  and those the quiet rule counts;
* ``signature(n_steps, vm_stride) -> dict``: what a checkpoint must match to be continued;
  ``snapshot() -> dict`` and ``restore(saved)``: its state in and out of a checkpoint;
* ``finish(steps)``: the checks of the run's end (after the last step, or a stop).
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .. import interrupt
from ..errors import ConfigError, SimulationError, where
from ..progress import Progress
from ..writes import load_torch, save_torch


class NumericalFault(SimulationError):
    """A monodomain run stopped at the step where its state left the finite (or ±``v_bound`` mV)
    range, with what is known of the fault.

    Attributes:
        t0, t1: ms, the window of steps in which the fault appeared (one step when every step is
            checked, the CPU default).
        cell: index of the faulting cell in its domain; place: text naming it (index, grid position
            or Purkinje element and network node, centre in mm).
        variable: the state variable (``"V"`` or the cell model's name of the row); value: its value.
        stage: ``"the ionic step"`` or the diffusion part of the step.
        dt: the run's step, ms; stable_dt: the largest stable step estimated for the state just
            before the fault, ms (see :func:`~purkinfer.monodomain.cells.base.stiffest_rate`);
            limiter: what sets that estimate.
    """

    def __init__(self, message: str, **detail):
        super().__init__(message)
        for key in ("t0", "t1", "cell", "place", "variable", "value", "stage", "dt", "stable_dt", "limiter"):
            setattr(self, key, detail.get(key))


def numerical_fault(source: str, **d) -> NumericalFault:
    """Build the :class:`NumericalFault` of a run (keyword arguments: its attributes, plus ``unit``
    of the value). The message says whether the estimated stable step is below the run's dt (the
    step is too large: rerun at most at the estimate, rounded down to 3 significant figures) or not
    (the cause lies elsewhere: parameters, conductivities, stimuli, state)."""
    est, dt = d["stable_dt"], d["dt"]
    shown = round_down(est)
    if est < dt:
        advice = (
            f"the largest stable step is estimated at {shown:.3g} ms ({d['limiter']}), below this run's dt={dt:g} ms: "
            f"rerun with dt <= {shown:.3g} ms"
        )
    else:
        advice = (
            f"the largest stable step is estimated at {shown:.3g} ms ({d['limiter']}), not below this run's dt={dt:g} ms, "
            "so the step is not the cause: check the cell model's parameters, the conductivities, stimuli and state"
        )
    message = (
        f"{where(source, d['variable'])}: simulation diverged between t={d['t0']:.3f} and t={d['t1']:.3f} ms at "
        f"{d['place']}, {d['variable']}={d['value']:.4g}{d.get('unit', '')} (after {d['stage']}); {advice}"
    )
    detail = {k: v for k, v in d.items() if k != "unit"}
    return NumericalFault(message, **detail)


def round_down(x: float) -> float:
    """``x`` rounded down to 3 significant figures (a step printed for the user to copy stays at or
    below the estimate); inf stays inf."""
    if not math.isfinite(x) or x <= 0:
        return x
    scale = 10.0 ** (math.floor(math.log10(x)) - 2)
    return math.floor(x / scale) * scale


@dataclass
class LoopRecord:
    """What the loop itself records of a run.

    Attributes:
        steps: steps taken (``t_end = steps · dt``); cg_iterations: PCG iterations summed.
        frames: Vm frames (each (n,) mV) at ``frame_t`` (ms).
        wall_s: wall time of the run, s; timings: ``{"ionic_s", "diffusion_s"}`` summed.
    """

    steps: int
    cg_iterations: int
    frames: list
    frame_t: list
    wall_s: float
    timings: dict = field(default_factory=dict)


def time_loop(
    stepper,
    t_end: float,
    dt: float,
    owner: str,
    *,
    vm_every: float | None = None,
    progress: bool = False,
    stop_when_activated: bool = False,
    stop_when_quiet: float | None = None,
    checkpoint=None,
    checkpoint_every_s: float = 60.0,
) -> LoopRecord:
    """Run ``stepper`` (see the module docstring) for ``t_end`` ms in steps of ``dt`` ms.

    Args:
        stepper: the solver's per-run state, with the methods the module docstring lists.
        t_end: simulated time, ms (rounded to whole steps).
        dt: time step, ms.
        owner: the run's name in error messages (e.g. ``"MonodomainSolver.run"``).
        vm_every: store a Vm frame every this many ms (and one at t = 0).
        progress: a bar on a terminal, a log line every 100 steps otherwise.
        stop_when_activated: stop once stimuli are over and every cell has activated.
        stop_when_quiet: stop once stimuli are over, some watched cell has activated and none has
            for this many ms (see :class:`Quiet`); both rules are checked every 50 steps.
        checkpoint: a file path: the run's whole state is written there every
            ``checkpoint_every_s`` s of wall time (atomically), a run that finds the file continues
            from it, and a finished run deletes it. A file from another set-up (its signature
            differs) is a :class:`ConfigError` naming the field.
        checkpoint_every_s: wall time between checkpoint writes, s (0: after every step).

    Under :func:`purkinfer.interrupt.sigterm_handling` (the command line's), a SIGTERM stops the
    run at the next step boundary: the checkpoint is written there and
    :class:`~purkinfer.interrupt.Terminated` raised, naming the step and the checkpoint.

    Raises:
        OutputError: the checkpoint cannot be written (full disk, read-only folder); the previous
            checkpoint stays complete.
    """
    if not (math.isfinite(t_end) and t_end > 0):
        raise ConfigError(f"{where(owner, 't_end')}: expected a positive time in ms, got {t_end}")
    every = checkpoint_every_s
    if not (isinstance(every, (int, float)) and math.isfinite(every) and every >= 0):
        raise ConfigError(f"{where(owner, 'checkpoint_every_s')}: expected a finite number of seconds >= 0, got {every!r}")
    n_steps = round(t_end / dt)
    stride = None if not vm_every else max(1, round(vm_every / dt))
    frames, frame_t = [], []
    if stride:
        frames.append(stepper.frame())
        frame_t.append(0.0)
    bar = Progress("auto", desc=stepper.label, total=n_steps, unit="step", log_every=100) if progress else None
    cg_total = steps = 0
    quiet = Quiet(stepper.quiet_cells)
    t_ion = t_diff = 0.0
    wall0 = time.perf_counter()
    k_start, signature = 0, None
    if checkpoint is not None:
        signature = stepper.signature(n_steps, stride)
        if Path(checkpoint).is_file():
            saved = _load_checkpoint(Path(checkpoint), signature)
            k_start = saved["k"] + 1
            stepper.restore(saved)
            frames, frame_t, cg_total, steps = saved["frames"], saved["frame_t"], saved["cg_total"], saved["steps"]
            quiet.count, quiet.since = saved["quiet"]
            t_ion, t_diff = saved["timings"]
            if bar is not None:
                bar.update(k_start)
    saved_at = time.perf_counter()
    interrupt.begin_safe_points()  # a SIGTERM now waits for the next step boundary
    try:
        for k in range(k_start, n_steps):
            t = k * dt
            ionic_s, diffusion_s, iterations = stepper.advance(k, k == n_steps - 1)
            t_ion += ionic_s
            t_diff += diffusion_s
            cg_total += iterations
            steps += 1
            if stride and (k + 1) % stride == 0:
                frames.append(stepper.frame())
                frame_t.append((k + 1) * dt)
            if bar is not None and (k + 1) % 100 == 0:
                bar.update(100)
            if (stop_when_activated or stop_when_quiet) and t > stepper.t_last and (k + 1) % 50 == 0:
                waiting, watched = stepper.waiting()
                if stop_when_activated and not bool(waiting.any()):
                    break
                if stop_when_quiet and quiet.update(int(watched.sum()), t) >= stop_when_quiet:
                    break
            stopping = interrupt.pending()  # a SIGTERM under purkinfer's command line: stop at this boundary
            if checkpoint is not None and (stopping or time.perf_counter() - saved_at >= checkpoint_every_s):
                _save_checkpoint(
                    Path(checkpoint),
                    {
                        "signature": signature,
                        "k": k,
                        **stepper.snapshot(),
                        "frames": frames,
                        "frame_t": frame_t,
                        "cg_total": cg_total,
                        "steps": steps,
                        "quiet": (quiet.count, quiet.since),
                        "timings": (t_ion, t_diff),
                    },
                )
                saved_at = time.perf_counter()
            if stopping:
                interrupt.stop(f"{owner} step {k + 1} of {n_steps} (t = {(k + 1) * dt:.6g} ms)", checkpoint)
        stepper.finish(steps)
    finally:
        interrupt.end_safe_points()
        if bar is not None:
            bar.close()
    if checkpoint is not None:
        Path(checkpoint).unlink(missing_ok=True)
    return LoopRecord(steps, cg_total, frames, frame_t, time.perf_counter() - wall0, {"ionic_s": t_ion, "diffusion_s": t_diff})


class Quiet:
    """How long (ms) the count of cells still waiting to activate has not changed, counted from the
    first activation (a front still on its way, e.g. along a Purkinje network, is not quiet)."""

    def __init__(self, n_cells: int):
        self.n, self.count, self.since = n_cells, -1, 0.0

    def update(self, waiting: int, t: float) -> float:
        """Record that ``waiting`` watched cells are still waiting at ``t`` ms; returns how long (ms) that
        count has been unchanged (0 while no watched cell has activated).
        """
        if waiting >= self.n:
            return 0.0
        if waiting != self.count:
            self.count, self.since = waiting, t
        return t - self.since


def digest(*tensors) -> str:
    """A fingerprint of tensors' values (the operator, the stimuli) for checkpoint signatures."""
    h = hashlib.sha1()
    for t in tensors:
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


#: Format tag of a monodomain checkpoint (a weights-only payload, read with ``weights_only=True``).
CHECKPOINT_FORMAT = "purkinfer-monodomain-checkpoint-1"
#: Key of the one-entry dict that carries a numpy array (as a tensor) through a checkpoint.
_NUMPY_TAG = "__numpy__"


def _plain(value):
    """``value`` as a weights-only payload: tensors and plain Python values (numpy arrays become a
    ``{"__numpy__": tensor}`` entry, numpy scalars Python numbers), so the file can be read with
    ``torch.load(weights_only=True)``, which refuses every pickled object."""
    if isinstance(value, torch.Tensor) or value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise TypeError("a numpy array of Python objects cannot go into a weights-only checkpoint")
        return {_NUMPY_TAG: torch.from_numpy(np.ascontiguousarray(value).copy())}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_plain(v) for v in value)
    raise TypeError(f"{type(value).__name__} cannot go into a weights-only checkpoint")


def _unplain(value):
    """The inverse of :func:`_plain`: ``{"__numpy__": tensor}`` entries back to numpy arrays."""
    if isinstance(value, dict):
        if set(value) == {_NUMPY_TAG} and isinstance(value[_NUMPY_TAG], torch.Tensor):
            return value[_NUMPY_TAG].numpy()
        return {k: _unplain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_unplain(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_unplain(v) for v in value)
    return value


def _save_checkpoint(path: Path, data: dict) -> None:
    """Write the run's state ``data`` atomically to ``path`` as a weights-only payload (a full disk
    or read-only folder is an OutputError, and the last checkpoint stays intact)."""
    save_torch(path, {"format": CHECKPOINT_FORMAT, **_plain(data)})


def _load_checkpoint(path: Path, signature: dict) -> dict:
    """The state written by :func:`_save_checkpoint`, read with ``weights_only=True`` (a file that
    carries any pickled object, which could run code when loaded, is refused), checked against the
    run's ``signature``."""
    data = load_torch(path, CHECKPOINT_FORMAT, ConfigError, "monodomain checkpoint")
    saved = data.get("signature", {})
    for key, value in signature.items():
        if saved.get(key) != value:
            raise ConfigError(
                f"{where(str(path), key)}: the checkpoint was written by another run ({key} = "
                f"{saved.get(key)!r}, this run {value!r}); delete it or use another path"
            )
    return _unplain(data)
