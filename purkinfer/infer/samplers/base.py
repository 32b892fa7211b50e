"""The sampler interface, stopping rules, the registry and the run loop (with checkpoints)."""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ...config import number
from ...errors import ConfigError, SimulationError, where
from ...progress import Progress
from ..checkpoint import check_identity, load_checkpoint, save_checkpoint
from ..moves import RootKernel
from ..posterior import Posterior
from ..problem import Problem

SAMPLERS: dict[str, type[Sampler]] = {}


def register(cls):
    """Class decorator: make a sampler available by its ``name``."""
    SAMPLERS[cls.name] = cls
    return cls


def make_sampler(name: str, options: dict | None = None, source: str = "recipe") -> Sampler:
    """Build a registered sampler from a name and an options dict (validated)."""
    if name not in SAMPLERS:
        raise ConfigError(f"{where(source, 'sampler.name')}: unknown sampler {name!r}; expected one of {sorted(SAMPLERS)}")
    cls = SAMPLERS[name]
    options = dict(options or {})
    stop = options.pop("stop", None)
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "stop"}
    unknown = set(options) - allowed
    if unknown:
        raise ConfigError(
            f"{where(source, 'sampler')}: unknown option(s) {sorted(unknown)} for {name!r}; allowed: {sorted(allowed)}"
        )
    stop_rule = stop if isinstance(stop, StopRule) else StopRule.from_dict(stop or {}, source)
    return cls(stop=stop_rule, **options)


def _positive(value, name, source, integer=False, allow_none=False):
    return number(value, source, name, integer=integer, positive=True, allow_none=allow_none)


def _fraction(value, name, source, open_right=False):
    ok = isinstance(value, (int, float)) and 0 <= value <= 1 and not (open_right and value == 1)
    if not ok:
        raise ConfigError(f"{where(source, name)}: expected a number in [0, 1{')' if open_right else ']'}, got {value!r}")
    return float(value)


@dataclass
class StopRule:
    """When to stop. Any rule that fires stops the run; None disables a rule.

    ``target_discrepancy``: the tolerance to reach; ``min_unique_fraction``: stop when fewer
    unique particles remain (SMC-ABC degeneracy); ``max_iterations``; ``max_time_s`` (wall time,
    cumulative across resumes); ``max_simulations`` (simulation budget).
    """

    target_discrepancy: float | None = None
    min_unique_fraction: float | None = None
    max_iterations: int | None = None
    max_time_s: float | None = None
    max_simulations: int | None = None

    @classmethod
    def from_dict(cls, d: dict, source: str = "recipe") -> StopRule:
        """Stopping rule from a recipe's ``[stop]`` table, validated.

        Args:
            d: rule fields (the dataclass's field names; the others are an error).
            source: where the table comes from (for error messages).

        Raises:
            ConfigError: for unknown keys, out-of-range values, or when no rule is set.
        """
        allowed = set(cls.__dataclass_fields__)
        unknown = set(d) - allowed
        if unknown:
            raise ConfigError(f"{where(source, 'stop')}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        rule = cls(**d)
        src = f"{source} [stop]"
        if rule.target_discrepancy is not None and not (
            isinstance(rule.target_discrepancy, (int, float)) and rule.target_discrepancy >= 0
        ):
            raise ConfigError(f"{where(src, 'target_discrepancy')}: expected >= 0")
        if rule.min_unique_fraction is not None:
            _fraction(rule.min_unique_fraction, "min_unique_fraction", src)
        _positive(rule.max_iterations, "max_iterations", src, integer=True, allow_none=True)
        _positive(rule.max_time_s, "max_time_s", src, allow_none=True)
        _positive(rule.max_simulations, "max_simulations", src, integer=True, allow_none=True)
        if all(v is None for v in asdict(rule).values()):
            raise ConfigError(f"{where(src, 'stop')}: no stopping rule set; the run would never end")
        return rule

    def reason(self, state: dict, tolerance: float, unique: float) -> str | None:
        """Why the run stops now, or None to go on (the first rule that fires, in field order).

        Args:
            state: the sampler state (reads ``iteration``, ``elapsed_s`` in s and ``simulations``).
            tolerance: the sampler's current tolerance (:meth:`Sampler.current_tolerance`).
            unique: fraction of distinct particles (:func:`unique_fraction`).
        """
        if self.target_discrepancy is not None and tolerance <= self.target_discrepancy:
            return f"tolerance {tolerance:.4g} <= target {self.target_discrepancy:.4g}"
        if self.min_unique_fraction is not None and unique < self.min_unique_fraction:
            return f"unique fraction {unique:.3f} < {self.min_unique_fraction:.3f}"
        if self.max_iterations is not None and state["iteration"] >= self.max_iterations:
            return f"iteration limit {self.max_iterations}"
        if self.max_time_s is not None and state["elapsed_s"] >= self.max_time_s:
            return f"time limit {self.max_time_s:.0f} s"
        if self.max_simulations is not None and state["simulations"] >= self.max_simulations:
            return f"simulation budget {self.max_simulations}"
        return None


def unique_fraction(theta: torch.Tensor) -> float:
    """Fraction of distinct rows of ``theta`` (N, P)."""
    if theta.shape[0] == 0:
        return 0.0
    return float(torch.unique(theta, dim=0).shape[0]) / theta.shape[0]


class Sampler:
    """Base class. A sampler keeps all its evolving state in a dict of tensors and plain Python
    values (so it checkpoints), and draws random numbers only from the generator it is given."""

    name = ""

    def __init__(self, stop: StopRule | dict):
        self.stop = stop if isinstance(stop, StopRule) else StopRule.from_dict(dict(stop or {}), self.name)

    def options(self) -> dict:
        """The sampler's settings (recorded in checkpoints and summaries)."""
        out = {k: v for k, v in vars(self).items() if not k.startswith("_") and k != "stop"}
        out["stop"] = asdict(self.stop)
        return out

    def initial_state(self, problem: Problem, generator: torch.Generator) -> dict:
        """Draw the initial population; each sampler implements it.

        Args:
            problem: the inference problem (prior, simulator, discrepancy).
            generator: the only random source the sampler may use.

        Returns:
            The state dict: at least ``theta`` (N, D + K) float64 and ``discrepancy`` (N,), plus what
            the sampler carries between iterations (e.g. ``tolerance``, ``weights``). :func:`run` adds
            ``iteration``, ``history``, ``simulations`` and ``elapsed_s``.
        """
        raise NotImplementedError

    def iterate(self, problem: Problem, state: dict, generator: torch.Generator) -> dict:
        """Advance ``state`` by one iteration in place; returns the history entry fields."""
        raise NotImplementedError

    def current_tolerance(self, state: dict) -> float:
        """The tolerance the stopping rule compares with the target."""
        return float(state.get("tolerance", math.inf))

    def stop_reason(self, state: dict) -> str | None:
        """Why the run stops now, or None: :attr:`stop` applied to the current tolerance and unique fraction."""
        return self.stop.reason(state, self.current_tolerance(state), unique_fraction(state["theta"]))

    def root_kernel(self, problem: Problem, probabilities: dict | None) -> RootKernel | None:
        """The root-set proposal kernel of ``problem`` (None when it infers no roots).

        Args:
            problem: gives the root-set prior and the candidates' neighbours (for the "move" proposal).
            probabilities: add / remove / move / swap probabilities (None: the kernel's defaults).
        """
        if problem.layout.n_roots == 0:
            return None
        return RootKernel(problem.prior.roots, problem.root_neighbours, probabilities)

    def posterior(self, problem: Problem, state: dict) -> Posterior:
        """The :class:`Posterior` of ``state``: its particles, weights (uniform when the state has none;
        normalised otherwise), history and run counters, with the problem's candidate labels and times.
        """
        w = state.get("weights")
        n = state["theta"].shape[0]
        w = torch.full((n,), 1.0 / n, dtype=torch.float64) if w is None else w / w.sum()
        return Posterior(
            layout=problem.layout,
            theta=state["theta"].clone(),
            discrepancy=state["discrepancy"].clone(),
            weights=w.clone(),
            history=list(state["history"]),
            sampler=self.name,
            simulations=int(state["simulations"]),
            iterations=int(state["iteration"]),
            wall_time_s=float(state["elapsed_s"]),
            stop_reason=state.get("stop_reason", ""),
            tolerance=float(state.get("tolerance", math.inf)),
            candidate_nodes=problem.root_labels,
            candidate_times=problem.root_times,
            fixed=dict(problem.fixed),
            non_finite_initial=int(state.get("non_finite_initial", 0)),
        )


def population_weights(roots: torch.Tensor, informed: float) -> torch.Tensor:
    """Candidate weights for add/swap proposals: a mixture of uniform and the population's
    inclusion frequencies, ``(1 - informed)/K + informed * freq/Σfreq`` (strictly positive)."""
    k = roots.shape[1]
    uniform = torch.full((k,), 1.0 / k, dtype=torch.float64)
    counts = roots.to(torch.float64).sum(0)
    if informed <= 0 or counts.sum() <= 0:
        return uniform
    return (1.0 - informed) * uniform + informed * counts / counts.sum()


def run(
    problem: Problem,
    sampler: Sampler,
    seed: int = 0,
    *,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: str = "auto",
    callback: Callable[[dict], None] | None = None,
    identity: dict | None = None,
) -> Posterior:
    """Run ``sampler`` on ``problem`` until a stopping rule fires.

    ``checkpoint``: file written atomically after the initial population and after every
    iteration; ``resume``: continue from it (same sampler options, seed and layout required)
    — the result then equals an uninterrupted run's exactly. ``callback(state)`` runs after
    each iteration (after the checkpoint is written). ``identity``: extra fields that must match
    on resume (e.g. the recipe and target). Returns the :class:`Posterior`.

    All of the sampler's randomness comes from one ``torch.Generator`` seeded with ``seed``
    (saved in the checkpoint); process-wide generators are neither reseeded nor used. The stop
    rule is not part of a checkpoint's identity: resuming a finished run with a looser rule
    extends it (the result equals one run with that rule from the start). Runs with
    ``max_time_s`` are not reproducible (the time rule depends on the machine); every other rule
    is.
    """
    options = {k: v for k, v in sampler.options().items() if k != "stop"}
    ident = {
        "sampler": sampler.name,
        "options": repr(options),
        "seed": int(seed),
        "layout": repr(problem.layout),
        **(identity or {}),
    }
    generator = torch.Generator().manual_seed(int(seed))
    state = None
    if resume:
        if checkpoint is None:
            raise ConfigError(f"{where('run', 'resume')}: resume needs a checkpoint path")
        if Path(checkpoint).is_file():
            payload = load_checkpoint(checkpoint)
            check_identity(payload, ident, checkpoint)
            state = payload["state"]
            generator.set_state(payload["generator"])
    rule = sampler.stop
    done = 0 if state is None else int(state["iteration"])
    bar = Progress(progress, desc=sampler.name, total=rule.max_iterations, initial=done)
    try:
        if state is None:
            bar.stage("initial population")
            start = time.perf_counter()
            sims0 = problem.simulations
            state = sampler.initial_state(problem, generator)
            state["non_finite_initial"] = _check_population(state["discrepancy"], problem.name)
            state.setdefault("iteration", 0)
            state.setdefault("history", [])
            state["simulations"] = problem.simulations - sims0
            state["elapsed_s"] = time.perf_counter() - start
            _save(checkpoint, ident, state, generator)
            bar.stage("iterations")
        since = {k: state[k] for k in ("iteration", "simulations", "elapsed_s")}  # this session's iterations begin
        while True:
            reason = sampler.stop_reason(state)
            if reason is not None:
                break
            start = time.perf_counter()
            sims0 = problem.simulations
            entry = sampler.iterate(problem, state, generator)
            state["iteration"] += 1
            state["simulations"] += problem.simulations - sims0
            state["elapsed_s"] += time.perf_counter() - start
            entry = {
                "iteration": state["iteration"],
                **entry,
                "unique_fraction": unique_fraction(state["theta"]),
                "simulations": int(state["simulations"]),
                "wall_time_s": float(state["elapsed_s"]),
            }
            state["history"].append(entry)
            _save(checkpoint, ident, state, generator)
            budget = f"/{rule.max_simulations}" if rule.max_simulations else ""
            bar.update(
                1,
                eta=remaining_time(rule, state, since),
                eps=f"{entry.get('tolerance', math.nan):.4g}",
                acc=f"{entry.get('acceptance', math.nan):.2f}",
                uniq=f"{entry['unique_fraction']:.2f}",
                sims=f"{entry['simulations']}{budget}",
            )
            if callback is not None:
                callback(state)
    finally:
        bar.close()
    state["stop_reason"] = reason
    return sampler.posterior(problem, state)


def remaining_time(rule: StopRule, state: dict, start: dict) -> float | None:
    """Seconds left of a run, or None when no rule with a known end is set or nothing is done yet.

    ``state`` and ``start`` hold ``iteration``, ``simulations`` and ``elapsed_s`` (s) now and when
    the iterations of this session began. Per rule: ``max_iterations`` and ``max_simulations``:
    what is left of them at the rate of this session's iterations (the initial population, with
    its start-up costs, is left out); ``max_time_s``: the time left of it. The estimate is the
    smallest (the rule that fires first). ``target_discrepancy`` and ``min_unique_fraction`` have
    no known end; they may stop the run sooner.
    """
    spent = float(state["elapsed_s"]) - float(start["elapsed_s"])
    left = []
    for key, limit in (("iteration", rule.max_iterations), ("simulations", rule.max_simulations)):
        made = state[key] - start[key]
        if limit and made > 0:
            left.append(max(0, limit - state[key]) * spent / made)
    if rule.max_time_s:
        left.append(rule.max_time_s - float(state["elapsed_s"]))
    return max(0.0, min(left)) if left else None


def _check_population(d: torch.Tensor, name: str) -> int:
    """Stop a run whose initial population cannot be ranked (every discrepancy non-finite, or all
    equal); returns how many particles have a non-finite discrepancy (they are never accepted)."""
    finite = torch.isfinite(d)
    if not finite.any():
        raise SimulationError(
            f"{where(name, 'discrepancy')}: every particle of the initial population has a "
            f"non-finite discrepancy ({d.numel()} of {d.numel()}): the target cannot be compared "
            "with the simulations; check its sampling rate, its leads and the simulation window"
        )
    if d.numel() > 1 and bool((d[finite] == d[finite][0]).all()) and bool(finite.all()):
        raise SimulationError(
            f"{where(name, 'discrepancy')}: every particle of the initial population has the same "
            f"discrepancy {float(d[0]):.6g}: the target carries no information the discrepancy "
            "can use (is it flat, or cut outside its QRS?)"
        )
    return int((~finite).sum())


def _save(checkpoint, ident, state, generator):
    if checkpoint is None:
        return
    save_checkpoint(checkpoint, {"identity": ident, "state": state, "generator": generator.get_state()})
