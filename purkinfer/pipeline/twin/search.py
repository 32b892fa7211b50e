"""The twin's searches, as plain functions of a run: the endocardial factor k that gives the
clinical QRS duration, and the RV layer's ratio r (its factor is r·k) that gives both ventricles'
endocardium the same lag behind the Eikonal.

A run is a dict with at least ``qrs_duration_ms`` (inf: the tissue did not all activate); the
searches add ``factor`` (k), ``run`` (its number, from 1) and, for the balance, ``rv_ratio`` and
``layer_lags``. ``simulate(k)`` (:func:`endo_factor_search`) or ``simulate(k, r)``
(:func:`balanced_factor_search`) makes one run.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .options import BALANCE_MIN_GAIN, BALANCE_STEPS, BALANCE_TOL_MS, RV_RATIO_BOUNDS


def endo_factor_search(simulate, target_ms: float, k0: float, bounds, tol: float, max_runs: int, log=None):
    """Find the endocardial factor k whose QRS duration (decreasing in k) is ``target_ms`` ± ``tol``.

    ``simulate(k)`` returns a dict with ``qrs_duration_ms`` (inf: the tissue did not all activate).
    From ``k0``: until the target is bracketed, secant extrapolation on log k through the last two
    runs (the first step by the ratio of durations squared: the endocardial speed grows as √k), each
    step ×1.2–×8; once bracketed, regula falsi on log k (Illinois variant), bisection when it stalls.
    Returns (runs, best run): the run closest to the target; stops after ``max_runs`` runs or at a
    bound that cannot be passed (the caller reports ``qrs_matched = False``)."""
    lo_k, hi_k = bounds
    runs, pts = [], []  # pts: (log k, QRS - target) of runs that activated the whole tissue
    slow = fast = None  # bracketing points: QRS too long / too short
    k, side = float(min(max(k0, lo_k), hi_k)), 0
    for i in range(max_runs):
        r = simulate(k)
        r.setdefault("run", i + 1)
        r["factor"] = k
        runs.append(r)
        if log:
            log(r)
        q = r["qrs_duration_ms"]
        err = q - target_ms
        if abs(err) <= tol:
            break
        lk = math.log(k)
        if math.isfinite(err):
            pts.append((lk, err))
        if err > 0:
            slow = (lk, err)
            if side == 1 and fast is not None:
                fast = (fast[0], fast[1] / 2)
            side = 1
        else:
            fast = (lk, err)
            if side == -1 and slow is not None and math.isfinite(slow[1]):
                slow = (slow[0], slow[1] / 2)
            side = -1
        if slow is not None and fast is not None:
            (a, fa), (b, fb) = slow, fast
            x = a + fa * (b - a) / (fa - fb) if math.isfinite(fa) else 0.5 * (a + b)
            if not (min(a, b) < x < max(a, b)) or abs(b - a) < 1e-3:
                x = 0.5 * (a + b)
            k = math.exp(x)
            continue
        if (err > 0 and k >= hi_k) or (err < 0 and k <= lo_k):
            break  # the bound cannot be passed
        if len(pts) >= 2 and pts[-1][1] != pts[-2][1]:
            (a, fa), (b, fb) = pts[-2], pts[-1]
            step = math.exp(b - fb * (b - a) / (fb - fa) - lk)
        else:
            step = (q / target_ms) ** 2 if math.isfinite(q) else 4.0
        step = min(max(step, 1.2), 8.0) if err > 0 else max(min(step, 1 / 1.2), 1 / 8.0)
        k = min(max(k * step, lo_k), hi_k)
    best = min(runs, key=lambda r: abs(r["qrs_duration_ms"] - target_ms))
    return runs, best


def balanced_factor_search(
    simulate: Callable[[float, float], dict],
    target_ms: float,
    k0: float,
    bounds,
    tol: float,
    max_runs: int,
    lags: Callable[[dict], dict] | None = None,
    log=None,
) -> tuple[list, dict]:
    """The endocardial factor k (:func:`endo_factor_search` on the QRS duration, ``target_ms`` ±
    ``tol``, from ``k0`` within ``bounds``) and, given ``lags``, the RV layer's ratio r.

    ``simulate(k, r)`` makes one run at LV factor k and RV ratio r; each (k, r) is run once.
    ``lags(run)`` returns ms ``{"lv", "rv", "rv_lat"}``: how far each ventricle's endocardium lags
    the Eikonal's, and the run's mean RV endocardial LAT; None: one factor for both ventricles
    (r = 1). With ``lags``: the factor search at r = 1, then updates of r, each followed by a
    factor search from the best k, while the RV lags the Eikonal more or less than the LV does by
    more than :data:`BALANCE_TOL_MS`. The first update assumes the RV's LAT scales as 1/√r (the
    layer's speed grows as √factor), the next ones are secant steps on log r, within
    :data:`RV_RATIO_BOUNDS`. An update is kept only when its search matches the QRS and cuts the
    lag difference by at least :data:`BALANCE_MIN_GAIN`; otherwise the layer's factor has no grip
    on the RV's timing (a thin layer on a coarse grid hardly conducts as a layer) and the last
    kept result stands. At most :data:`BALANCE_STEPS` updates and ``max_runs`` runs in all;
    ``log(run)`` is called once per new run. Returns (runs in order, best run; the kept one
    carries ``layer_lags``)."""
    memo: dict[tuple[float, float], dict] = {}
    runs: list[dict] = []

    def search(k, r):
        def once(k):
            if (k, r) not in memo:
                run = memo[(k, r)] = simulate(k, r)
                run["rv_ratio"] = r
                run["run"] = len(runs) + 1
                runs.append(run)
                if log:
                    log(run)
            return memo[(k, r)]

        budget = max_runs - len(runs) + ((k, r) in memo)
        return endo_factor_search(once, target_ms, k, bounds, tol, budget)[1]

    best = search(float(k0), 1.0)
    if lags is None:
        return runs, best
    gaps = best["layer_lags"] = lags(best)
    pts = [(0.0, gaps["rv"] - gaps["lv"])]  # (log r, RV lag - LV lag) of the kept results
    for _ in range(BALANCE_STEPS):
        g = pts[-1][1]
        if not math.isfinite(g) or abs(g) <= BALANCE_TOL_MS or len(runs) >= max_runs:
            break
        if len(pts) >= 2 and pts[-1][1] != pts[-2][1]:
            (a, ga), (b, gb) = pts[-2], pts[-1]
            r = math.exp(b - gb * (b - a) / (gb - ga))
        else:
            t = gaps["rv_lat"]
            r = best["rv_ratio"] * (t / max(t - g, 0.5 * t)) ** 2
        r = float(min(max(r, RV_RATIO_BOUNDS[0]), RV_RATIO_BOUNDS[1]))
        trial = search(best["factor"], r)
        trial_gaps = lags(trial)
        g_trial = trial_gaps["rv"] - trial_gaps["lv"]
        matched = abs(trial["qrs_duration_ms"] - target_ms) <= tol
        if not (matched and abs(g_trial) <= (1.0 - BALANCE_MIN_GAIN) * abs(g)):
            break
        best, gaps = trial, trial_gaps
        best["layer_lags"] = gaps
        pts.append((math.log(r), g_trial))
    return runs, best


__all__ = ["balanced_factor_search", "endo_factor_search"]
