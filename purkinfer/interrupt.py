"""SIGTERM as a request to stop at the next safe point, with the place and the checkpoint named.

A batch scheduler (Slurm, PBS) sends SIGTERM some seconds before it kills a job. While
:func:`sigterm_handling` is active (``purkinfer``'s command line activates it for the duration of
every command), SIGTERM does not end the process at once:

* inside a :func:`safe_points` block (the monodomain time loop), the signal only sets a flag; the
  loop looks at it with :func:`pending` after each step, writes its checkpoint and raises
  :class:`Terminated` through :func:`stop`;
* anywhere else, the handler raises :class:`Terminated` at once. Code outside the time loops keeps
  its state in files written atomically (the inference writes its checkpoint after every
  iteration), so what is on disk is complete at any moment.

:class:`Terminated` derives from :class:`BaseException`, like :class:`KeyboardInterrupt`, so the
``except Exception`` handlers that turn a job's failure into a table row do not swallow it. It
names where the run stopped (the innermost :func:`context` and the loop's own detail) and the
checkpoint that holds the work done. A second SIGTERM while a stop is pending raises at once.

Without :func:`sigterm_handling` (plain Python use), nothing changes: the process keeps its own
SIGTERM disposition and :func:`pending` is always False.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "Place",
    "Terminated",
    "begin_safe_points",
    "context",
    "end_safe_points",
    "pending",
    "safe_points",
    "sigterm_handling",
    "stop",
]

#: The signal number received and not yet acted on (None: none).
_received: int | None = None
#: How many :func:`safe_points` blocks are open (the handler defers while any is).
_deferring = 0
#: The open :func:`context` entries, outermost first.
_places: list[Place] = []


class Terminated(BaseException):
    """The run stopped because the process received a termination signal.

    Attributes:
        signal_name: the signal's name (``"SIGTERM"``).
        where: where the run stopped (e.g. ``"MonodomainSolver.run step 412 of 3000 (t = 20.6 ms)"``).
        checkpoint: the file or folder that holds the finished work (None: nothing is kept).
    """

    def __init__(self, signal_name: str, where: str, checkpoint: Path | None):
        self.signal_name, self.where, self.checkpoint = signal_name, where, checkpoint
        super().__init__(f"stopped by {signal_name} at {where}")


def _name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _place(detail: str | None = None, checkpoint=None) -> tuple[str, Path | None]:
    """Where the run is (the open contexts' descriptions, then ``detail``) and its checkpoint
    (``checkpoint`` when given, else the innermost context's that has one)."""
    where = ", ".join([p.where for p in _places if p.where] + ([detail] if detail else []))
    if checkpoint is None:
        checkpoint = next((p.checkpoint for p in reversed(_places) if p.checkpoint is not None), None)
    return where or "a point between its checkpoints", None if checkpoint is None else Path(checkpoint)


def _handler(signum, frame):
    global _received
    if _deferring and _received is None:
        _received = signum  # the time loop stops at its next step boundary
        return
    _received = None
    raise Terminated(_name(signum), *_place())


@contextmanager
def sigterm_handling():
    """Make SIGTERM stop the run at its next safe point inside the block (see the module docstring);
    the previous handler is restored after. In a thread other than the main one (where Python
    cannot install signal handlers) the block changes nothing."""
    global _received
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _handler)
    _received = None
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        _received = None


class Place:
    """One open :func:`context`: ``where`` (text; the code inside may update it, e.g. with the
    iteration it has reached) and ``checkpoint`` (a path or None)."""

    def __init__(self, where: str, checkpoint):
        self.where, self.checkpoint = where, None if checkpoint is None else Path(checkpoint)


@contextmanager
def context(where: str = "", checkpoint=None):
    """Describe the work inside the block for a stop's message: ``where`` (e.g. ``"inference"``)
    and ``checkpoint``, the file or folder its finished work is kept in (None: the outer
    context's). Yields the :class:`Place`, whose ``where`` the block may update."""
    place = Place(where, checkpoint)
    _places.append(place)
    try:
        yield place
    finally:
        _places.remove(place)


def begin_safe_points() -> None:
    """From now until the matching :func:`end_safe_points`, a SIGTERM only sets the flag
    :func:`pending` reads: the code checks it at its safe points and calls :func:`stop` there."""
    global _deferring
    _deferring += 1


def end_safe_points() -> None:
    """End the span :func:`begin_safe_points` began."""
    global _deferring
    _deferring = max(0, _deferring - 1)


@contextmanager
def safe_points():
    """:func:`begin_safe_points` ... :func:`end_safe_points` as a block."""
    begin_safe_points()
    try:
        yield
    finally:
        end_safe_points()


def pending() -> bool:
    """True when a termination signal arrived inside a :func:`safe_points` block and is waiting to
    be acted on."""
    return _received is not None


def stop(detail: str, checkpoint=None) -> None:
    """Raise :class:`Terminated` for the pending signal: ``detail`` says where inside the current
    context (e.g. the time step), ``checkpoint`` the file just written (None: the context's)."""
    global _received
    signum, _received = _received, None
    raise Terminated(_name(signum if signum is not None else signal.SIGTERM), *_place(detail, checkpoint))
