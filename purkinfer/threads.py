"""Thread settings of torch and numba, owned in one place.

Every job and solver that pins its thread counts goes through :func:`set_threads` or
:func:`thread_limits`, so the rule (torch's intra-op pool, numba's per-thread count clipped to
its launched pool) is written once.
"""

from __future__ import annotations

from contextlib import contextmanager


def set_threads(torch_threads: int | None = None, numba_threads: int | None = None) -> tuple[int, int]:
    """Set torch's intra-op threads and numba's threads (this Python thread's); ``None`` leaves
    that count unchanged. Numba's count is clipped to ``[1, NUMBA_NUM_THREADS]``.

    Returns the previous ``(torch, numba)`` counts, for :func:`set_threads` to restore.
    """
    import numba
    import torch

    before = (torch.get_num_threads(), numba.get_num_threads())
    if torch_threads is not None and torch.get_num_threads() != torch_threads:
        torch.set_num_threads(torch_threads)
    if numba_threads is not None:
        numba.set_num_threads(max(1, min(numba_threads, numba.config.NUMBA_NUM_THREADS)))
    return before


@contextmanager
def thread_limits(torch_threads: int | None = None, numba_threads: int | None = None):
    """Inside the block torch (and numba) run with the given thread counts (``None``:
    unchanged); the previous counts are restored when it ends, also on error."""
    if torch_threads is None and numba_threads is None:
        yield
        return
    before = set_threads(torch_threads, numba_threads)
    try:
        yield
    finally:
        set_threads(before[0], before[1] if numba_threads is not None else None)
