"""ABC model choice between models inferred separately: evidence at a common tolerance, posterior
model probabilities and their Monte Carlo error.

Method. Each model (for hearts: a conduction configuration) is inferred by its own adaptive
SMC-ABC run (:class:`~purkinfer.infer.SMCABC`, or ``smc-mala``). The ABC evidence of model M at
tolerance ε is Z(ε) = P(D ≤ ε | M), the prior predictive probability that a simulation lands
within ε of the data. Iteration t of the sampler starts from a population targeting
prior × 1[D ≤ ε_{t-1}] (ε_0 = ∞: the prior), sets ε_t from it and keeps the particles with
D ≤ ε_t, so

    Z(ε_t) = ∏_{s ≤ t} f_s,   f_s = #{D ≤ ε_s in population s-1} / N,

and for any ε in [ε_t, ε_{t-1}] the same population gives Z(ε) = Z(ε_{t-1}) · #{D ≤ ε} / N (the
sampler records, per iteration, the survivors and the dropped discrepancies: see
``smc_abc._evidence_record``). Below the final tolerance ε_T the final population gives
Z(ε) = Z(ε_T) · #{D ≤ ε} / N. Every model is evaluated at one common ε (default: the largest
final tolerance of all runs, so no run extrapolates) and P(M | data) ∝ prior(M) · Z_M(ε).

Why separate runs rather than one joint model-index sampler (Toni et al. 2009): the models have
different parameter spaces (an LBBB configuration carries a bundle delay; configurations have
different candidate roots), which a joint sampler would have to bridge with trans-dimensional
moves; a joint population loses every particle of a poorly fitting model, whose probability then
reads 0 with no error estimate, whereas here each model keeps its whole population and its Z
comes with its own error however small it is; separate runs reuse the existing engine,
checkpoints and inference folders unchanged, run in parallel, and a new model needs only one
more run.

Monte Carlo error (delta method on p_M = prior_M Z_M / Σ prior Z): the variance of each model's
mean Z over its runs is the larger of (a) the variance across independent repeats (seeds) / S,
available with S ≥ 2 runs, and (b) the binomial variance of each surviving fraction (a
bootstrap over the particles of each population, in closed form:
var log Ẑ ≈ Σ_t (1 − f_t) / (N f_t)), which ignores the correlation MCMC copies leave in a
population and is therefore a lower bound. Give repeats when the error matters.

Caveat: an ABC Bayes factor compares the models' chance of fitting within ε under one
discrepancy; it is the true Bayes factor only as ε → 0 with a sufficient discrepancy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ..config import number
from ..errors import ConfigError, where
from .posterior import Posterior

#: Samplers whose history carries what the evidence needs.
EVIDENCE_SAMPLERS = ("smc-abc", "smc-mala")
_RECORD = ("tolerance", "survivors", "population", "dropped_discrepancies")


def _records(posterior: Posterior, source: str) -> list[dict]:
    if not isinstance(posterior, Posterior):
        raise ConfigError(f"{where(source, 'posterior')}: expected a Posterior, got {type(posterior).__name__}")
    if posterior.sampler not in EVIDENCE_SAMPLERS:
        raise ConfigError(
            f"{where(source, 'sampler')}: the ABC evidence needs a run of one of "
            f"{list(EVIDENCE_SAMPLERS)}, got {posterior.sampler!r}"
        )
    for i, entry in enumerate(posterior.history):
        missing = [k for k in _RECORD if k not in entry]
        if missing:
            raise ConfigError(
                f"{where(source, f'history[{i}]')}: lacks {missing}: the run was "
                "made (or resumed from a checkpoint written) before the sampler "
                "recorded its evidence; run it again"
            )
    return posterior.history


def final_tolerance(posterior: Posterior) -> float:
    """ε_T: the tolerance of the run's last iteration (inf if it made none)."""
    return float(posterior.history[-1]["tolerance"]) if posterior.history else math.inf


def log_evidence(posterior: Posterior, epsilon: float, source: str = "posterior") -> tuple[float, float]:
    """(log Z(ε), binomial variance of log Ẑ) of one SMC-ABC run at tolerance ``epsilon`` (in the
    discrepancy's units). log Z is -inf where no particle lands within ε (the variance is then
    0: nothing is known but that Z is below the resolution of the run)."""
    records = _records(posterior, source)
    log_z, var = 0.0, 0.0

    def factor(count, n):
        if count == 0:
            return -math.inf, 0.0
        f = count / n
        return math.log(f), (1.0 - f) / (n * f)

    for entry in records:
        n = int(entry["population"])
        if epsilon >= float(entry["tolerance"]):
            dropped = np.asarray(entry["dropped_discrepancies"], dtype=float)
            lf, v = factor(int(entry["survivors"]) + int((dropped <= epsilon).sum()), n)
            return log_z + lf, (var + v if lf > -math.inf else 0.0)
        lf, v = factor(int(entry["survivors"]), n)
        log_z, var = log_z + lf, var + v
    d = posterior.discrepancy.numpy()
    lf, v = factor(int((d <= epsilon).sum()), len(d))
    return log_z + lf, (var + v if lf > -math.inf else 0.0)


@dataclass
class ModelChoice:
    """Posterior model probabilities at the common tolerance ``epsilon``.

    ``probabilities`` / ``mc_error``: model -> value (probabilities sum to 1);
    ``log_evidence``: model -> log Z(ε) per run; ``evidence``: model -> mean Z over its runs
    (``log_evidence_mean``: its log, which never underflows);
    ``evidence_mc_error``: model -> its standard error; ``final_tolerances``: model -> ε_T per
    run; ``mc_error_method``: model -> "repeats" (spread over S ≥ 2 runs) or "binomial" (the
    within-run bound was larger, or S = 1); ``prior``: model -> prior probability.
    """

    probabilities: dict
    mc_error: dict
    epsilon: float
    epsilon_rule: str
    log_evidence: dict
    evidence: dict
    log_evidence_mean: dict
    evidence_mc_error: dict
    final_tolerances: dict
    mc_error_method: dict
    prior: dict

    def to_dict(self) -> dict:
        """JSON-ready form (-inf log evidence as None)."""
        out = asdict(self)
        out["log_evidence"] = {k: [None if not math.isfinite(x) else x for x in v] for k, v in self.log_evidence.items()}
        return out


def _common_epsilon(epsilon, runs: dict, source: str) -> tuple[float, str]:
    finals = [final_tolerance(p) for ps in runs.values() for p in ps]
    if epsilon is None or epsilon == "max":
        eps, rule = max(finals), "largest final tolerance of the runs"
    elif epsilon == "min":
        eps, rule = min(finals), "smallest final tolerance of the runs"
    else:
        eps = number(epsilon, source, "epsilon", positive=True)
        rule = "given"
    if not math.isfinite(eps):
        raise ConfigError(
            f"{where(source, 'epsilon')}: a run made no SMC-ABC iteration, so there "
            "is no finite common tolerance; run longer or give epsilon"
        )
    return float(eps), rule


def check_model_prior(prior, names, source: str = "model choice") -> dict:
    """``prior`` (model -> probability, or None: uniform) checked against ``names`` and normalised."""
    if prior is None:
        return {n: 1.0 / len(names) for n in names}
    if not isinstance(prior, Mapping):
        raise ConfigError(f"{where(source, 'prior')}: expected a mapping model -> probability")
    unknown, missing = set(prior) - set(names), set(names) - set(prior)
    if unknown or missing:
        raise ConfigError(
            f"{where(source, 'prior')}: expected one entry per model {names}; "
            f"unknown {sorted(unknown)}, missing {sorted(missing)}"
        )
    values = {n: number(prior[n], source, f"prior.{n}", low=0.0) for n in names}
    total = sum(values.values())
    if total <= 0:
        raise ConfigError(f"{where(source, 'prior')}: expected a positive total, got {total}")
    return {n: v / total for n, v in values.items()}


def model_probabilities(
    runs: Mapping[str, Posterior | Sequence[Posterior]],
    *,
    epsilon=None,
    prior: Mapping[str, float] | None = None,
    source: str = "model choice",
) -> ModelChoice:
    """Posterior probabilities of models from separate SMC-ABC runs (see the module docstring).

    ``runs``: model name -> its Posterior, or a list of independent repeats (seeds) of it; at
    least two models. ``epsilon``: the common tolerance (discrepancy units), ``"max"`` (default:
    the largest final tolerance of all runs) or ``"min"`` (the smallest; the other runs are
    then extended with their final populations). ``prior``: model -> prior probability
    (default uniform; normalised).
    """
    if not isinstance(runs, Mapping) or len(runs) < 2:
        raise ConfigError(
            f"{where(source, 'models')}: expected at least 2 models to compare, got "
            f"{len(runs) if isinstance(runs, Mapping) else type(runs).__name__}"
        )
    runs = {str(k): ([v] if isinstance(v, Posterior) else list(v)) for k, v in runs.items()}
    for name, ps in runs.items():
        if not ps:
            raise ConfigError(f"{where(source, f'models.{name}')}: expected at least one run")
        for i, p in enumerate(ps):
            _records(p, f"{source} {name}[{i}]")
    names = list(runs)
    pri = check_model_prior(prior, names, source)
    eps, rule = _common_epsilon(epsilon, runs, source)
    logs = {n: [log_evidence(p, eps, f"{source} {n}[{i}]") for i, p in enumerate(ps)] for n, ps in runs.items()}
    finite = [lz for n in names for lz, _ in logs[n] if math.isfinite(lz)]
    if not finite:
        raise ConfigError(
            f"{where(source, 'epsilon')}: no run of any model has a particle within ε = {eps:.6g}; choose a larger epsilon"
        )
    scale = max(finite)
    z, var, method = {}, {}, {}
    for n in names:
        zr = np.array([math.exp(lz - scale) if math.isfinite(lz) else 0.0 for lz, _ in logs[n]])
        vb = np.array([v for _, v in logs[n]])
        s = len(zr)
        binomial = float(np.sum(zr**2 * vb)) / s**2
        repeats = float(np.var(zr, ddof=1)) / s if s >= 2 else 0.0
        z[n], var[n] = float(zr.mean()), max(binomial, repeats)
        method[n] = "repeats" if s >= 2 and repeats >= binomial else "binomial"
    a = {n: pri[n] * z[n] for n in names}
    total = sum(a.values())
    p = {n: a[n] / total for n in names}
    err = {}
    for m in names:
        v = sum(((1.0 if k == m else 0.0) - p[m]) ** 2 * pri[k] ** 2 * var[k] for k in names)
        err[m] = math.sqrt(v) / total
    return ModelChoice(
        probabilities=p,
        mc_error=err,
        epsilon=eps,
        epsilon_rule=rule,
        log_evidence={n: [lz for lz, _ in logs[n]] for n in names},
        evidence={n: z[n] * math.exp(scale) for n in names},
        log_evidence_mean={n: (math.log(z[n]) + scale if z[n] > 0 else None) for n in names},
        evidence_mc_error={n: math.sqrt(var[n]) * math.exp(scale) for n in names},
        final_tolerances={n: [final_tolerance(q) for q in runs[n]] for n in names},
        mc_error_method=method,
        prior=pri,
    )
