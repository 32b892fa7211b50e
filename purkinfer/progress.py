"""Progress of long work, one mechanism for the whole toolkit: a tqdm bar on a terminal, plain
log lines otherwise (``purkinfer`` logger if it has handlers, else stderr)."""

from __future__ import annotations

import logging
import sys
import time

LOG = logging.getLogger("purkinfer")


class Progress:
    """Reports steps of one task.

    ``mode``: "auto" (bar if stderr is a terminal, else log lines), "bar", "log" or "off".
    ``unit``: what a step is ("iteration", "step", ...); ``total``: the expected number of steps
    (None: unknown); ``log_every``: in log mode, one line every this many steps; ``initial``:
    steps already done (a resumed run).
    """

    def __init__(
        self,
        mode: str = "auto",
        desc: str = "purkinfer",
        total: int | None = None,
        unit: str = "iteration",
        log_every: int = 1,
        initial: int = 0,
    ):
        if mode not in ("auto", "bar", "log", "off"):
            raise ValueError(f"progress mode {mode!r}: expected auto, bar, log or off")
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "log"
        self.mode, self.desc, self.total, self.unit = mode, desc, total, unit
        self.log_every = max(1, int(log_every))
        self.count = self._initial = int(initial)
        self._bar = None
        self._t0 = time.monotonic()
        self.stage_name: str | None = None
        if mode == "bar":
            from tqdm.auto import tqdm

            self._bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, initial=self.count)

    def update(self, n: int = 1, eta: float | None = None, **fields) -> None:
        """Advance by ``n`` steps; ``fields`` (name -> value) are shown beside the count.

        ``eta``: seconds left, when the caller knows better than the steps' rate (e.g. a
        simulation budget); otherwise, with a ``total``, the estimate is the steps left times the
        mean time of the steps made by this object. Log mode writes ``desc: unit 3/10 fields
        (elapsed 42s, ETA 1m38s)``; bar mode shows a caller's ``eta`` beside the fields (tqdm
        shows its own from the rate).
        """
        self.count += n
        if self.mode == "bar":
            if eta is not None:
                fields = {**fields, "ETA": _clock(eta)}
            if fields:
                self._bar.set_postfix(fields, refresh=False)
            self._bar.update(n)
        elif self.mode == "log" and self.count % self.log_every == 0:
            elapsed = time.monotonic() - self._t0
            made = self.count - self._initial
            if eta is None and self.total and made > 0:
                eta = elapsed / made * max(0, self.total - self.count)
            of = f"/{self.total}" if self.total else ""
            words = [f"{self.desc}: {self.unit} {self.count}{of}", *(f"{k}={v}" for k, v in fields.items())]
            times = f"elapsed {_clock(elapsed)}" + ("" if eta is None else f", ETA {_clock(eta)}")
            self._emit(f"{' '.join(words)} ({times})")

    def stage(
        self, name: str, index: int | None = None, of: int | None = None, eta: float | None = None, at_least: bool = False
    ) -> str:
        """Enter the stage ``name``, the ``index``-th (1-based) of ``of`` stages when known.

        ``eta``: seconds left as the caller estimates them (``at_least``: a lower bound, shown as
        ``ETA >=1m30s``); without it, the estimate is the mean duration of the stages done so far
        times the stages left (this one included), from the time since this object was made; it
        needs ``index`` and ``of`` and one finished stage. Log mode writes one line per stage
        (``desc: stage 2/5 name (elapsed 1m03s, ETA 2m06s)``); bar mode shows the stage in the
        bar's description and a caller's ``eta`` beside it (tqdm shows the steps' own ETA); off
        mode nothing. Returns the text shown.
        """
        self.stage_name = name
        elapsed = time.monotonic() - self._t0
        of_text = f" {index}/{of}" if index is not None and of else ""
        parts = [f"elapsed {_clock(elapsed)}"]
        if eta is None and index is not None and of and index > 1:
            eta = elapsed / (index - 1) * (of - index + 1)
        if eta is not None:
            parts.append(f"ETA {'>=' if at_least else ''}{_clock(eta)}")
        text = f"stage{of_text} {name} ({', '.join(parts)})"
        if self.mode == "bar" and self._bar is not None:
            self._bar.set_description(f"{self.desc}:{of_text} {name}", refresh=False)
            self._bar.set_postfix_str(parts[-1] if eta is not None else "", refresh=True)  # no stale ETA
        elif self.mode == "log":
            self._emit(f"{self.desc}: {text}")
        return text

    def _emit(self, line: str) -> None:
        if LOG.hasHandlers() and LOG.getEffectiveLevel() <= logging.INFO:
            LOG.info(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        """Close the bar (nothing to do in log and off modes); calling it again is harmless."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _clock(seconds: float) -> str:
    """``seconds`` as ``"42s"``, ``"3m07s"`` or ``"2h05m"``."""
    s = round(max(0.0, float(seconds)))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"
