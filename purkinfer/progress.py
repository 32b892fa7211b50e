"""Progress of long work, one mechanism for the whole toolkit: a tqdm bar on a terminal, plain
log lines otherwise (``purkinfer`` logger if it has handlers, else stderr)."""

from __future__ import annotations

import logging
import sys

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
        self.count = int(initial)
        self._bar = None
        if mode == "bar":
            from tqdm.auto import tqdm

            self._bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, initial=self.count)

    def update(self, n: int = 1, **fields) -> None:
        """Advance by ``n`` steps; ``fields`` (name -> value) are shown beside the count."""
        self.count += n
        if self.mode == "bar":
            if fields:
                self._bar.set_postfix(fields, refresh=False)
            self._bar.update(n)
        elif self.mode == "log" and self.count % self.log_every == 0:
            text = " ".join(f"{k}={v}" for k, v in fields.items())
            of = f"/{self.total}" if self.total else ""
            line = f"{self.desc}: {self.unit} {self.count}{of} {text}".rstrip()
            if LOG.hasHandlers() and LOG.getEffectiveLevel() <= logging.INFO:
                LOG.info(line)
            else:
                print(line, file=sys.stderr, flush=True)

    def close(self) -> None:
        """Close the bar (nothing to do in log and off modes); calling it again is harmless."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
