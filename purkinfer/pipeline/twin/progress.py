"""The stages of a twin a person can follow (:class:`TwinStages`): grid and calibration, each
configuration's monodomain runs (the endocardial factor being tried, and the RV ratio where the
ventricle balance runs), then outputs, exports and the report; each with the elapsed time and an
estimate of the time left."""

from __future__ import annotations

import time

from ...progress import Progress

#: What ``progress`` may be for a twin: off, stages only (``auto``, ``bar``, ``log``), or stages
#: and the monodomain time loop's bar with one line per run's result (``steps``).
PROGRESS_MODES = ("off", "auto", "bar", "log", "steps")


def progress_modes(progress) -> tuple[str, bool]:
    """(stage display mode for :class:`~purkinfer.progress.Progress`, per-step display on?) of a
    twin's ``progress``: False / None / ``"off"`` silent; True or ``"steps"``: stages (``auto``)
    and each run's time-step bar and result line; ``"auto"``, ``"bar"``, ``"log"``: stages only."""
    if progress is None or progress is False:
        return "off", False
    if progress is True:
        return "auto", True
    if progress not in PROGRESS_MODES:
        raise ValueError(f"twin progress {progress!r}: expected one of {PROGRESS_MODES} or a bool")
    if progress == "steps":
        return "auto", True
    return progress, False


class TwinStages:
    """One twin's stages on a :class:`~purkinfer.progress.Progress` (a bar with one step per
    configuration on a terminal, one line per stage otherwise).

    The remaining time during the monodomain runs is (runs left) × (mean seconds per run so far):
    runs left = the current configuration's expected runs less those it made, plus the expected
    runs of each configuration still to come, where a configuration's expected runs is the mean
    number of runs of the configurations finished so far. Before the first configuration
    finishes, the current one's runs so far plus one stand in for that mean, so the estimate is a
    lower bound (shown ``ETA >=``). The mean run time mixes configurations: a network run costs
    more than a roots run, so early estimates are low when networks follow. A run read back from a
    checkpointed search or a finished configuration counts with its recorded wall time.
    """

    def __init__(self, mode: str, desc: str, configurations):
        self.mode, self.desc = mode, desc
        self.configurations = list(configurations)
        self.finished_runs: list[int] = []  # runs of each finished configuration
        self.run_seconds: list[float] = []
        self.current: str | None = None
        self.current_runs = 0
        self._progress: Progress | None = None
        self._run_started: float | None = None

    @property
    def progress(self) -> Progress:
        """The :class:`~purkinfer.progress.Progress` (made on first use: its clock starts then)."""
        if self._progress is None:
            self._progress = Progress(self.mode, desc=self.desc, total=len(self.configurations) or None, unit="configuration")
        return self._progress

    def stage(self, name: str) -> str:
        """Enter a stage outside the monodomain runs (``"grid and calibration"``, ``"outputs and
        figures"``, ...); its ETA is that of the runs still to come, none when none are."""
        eta = self.eta()
        if eta is None or eta[0] <= 0:
            return self.progress.stage(name)
        return self.progress.stage(name, eta=eta[0], at_least=eta[1])

    def configuration(self, name: str) -> None:
        """Start the configuration ``name`` (its runs are counted from 0)."""
        self.current, self.current_runs = name, 0

    def run(self, factor: float, rv_ratio: float = 1.0) -> str:
        """Enter the next monodomain run of the current configuration, at endocardial factor
        ``factor`` and RV ratio ``rv_ratio``."""
        index = self.configurations.index(self.current) + 1 if self.current in self.configurations else None
        of = f" {index}/{len(self.configurations)}" if index else ""
        where = f"{self.current}{of}: " if self.current is not None else ""
        rv = f", RV ratio {rv_ratio:.3g}" if rv_ratio != 1.0 else ""
        name = f"{where}monodomain run {self.current_runs + 1}, endocardial factor {factor:.3g}{rv}"
        eta = self.eta()
        self._run_started = time.monotonic()
        return self.progress.stage(name, eta=None if eta is None else eta[0], at_least=bool(eta and eta[1]))

    def run_done(self, recorded_s: float | None = None) -> None:
        """The run entered last finished: its time is the time since :meth:`run`, or
        ``recorded_s`` for one read back from disk."""
        if recorded_s is not None:
            self.run_seconds.append(float(recorded_s))
        elif self._run_started is not None:
            self.run_seconds.append(time.monotonic() - self._run_started)
        self._run_started = None
        self.current_runs += 1

    def configuration_done(self, runs: int, recorded_s=()) -> None:
        """The current configuration finished after ``runs`` runs; ``recorded_s``: the run times
        of a configuration read back finished (none of its runs went through :meth:`run`)."""
        self.run_seconds.extend(float(s) for s in recorded_s)
        self.finished_runs.append(int(runs))
        self.current, self.current_runs = None, 0
        if self.progress.mode == "bar":  # the bar counts configurations; log mode has the stage lines
            self.progress.update(1)

    def _left_after_current(self) -> int:
        """Configurations after the current one (all not yet finished when none is running)."""
        done = len(self.finished_runs) + (self.current is not None)
        return max(0, len(self.configurations) - done)

    def eta(self) -> tuple[float, bool] | None:
        """(seconds left, lower bound?) of the monodomain runs (see the class docstring), or None
        before any run has a time."""
        if not self.run_seconds:
            return None
        floor = not self.finished_runs
        expected = sum(self.finished_runs) / len(self.finished_runs) if self.finished_runs else self.current_runs + 1
        here = max(expected - self.current_runs, 1.0) if self.current is not None else 0.0
        runs_left = here + expected * self._left_after_current()
        return runs_left * sum(self.run_seconds) / len(self.run_seconds), floor

    def finish(self) -> None:
        """The last stage line (``done``, with the total elapsed time) and the bar closed."""
        self.stage("done")
        self.progress.close()


__all__ = ["PROGRESS_MODES", "TwinStages", "progress_modes"]
