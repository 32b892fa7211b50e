"""How well do our Laplace/trajectory-distance coordinates agree with the ones DTI004 ships?

Computes ``ab, rt, tm, tv`` on DTI004 from our tetrahedralisation of its node cloud and its LV/RV
endocardial masks only (the shipped coordinates are not used as input; the base is detected as
the basal plane), then compares with the shipped fields:

* ``ab``: median and 90th percentile of |Δab|;
* ``rt``: circular (periodic) median and 90th percentile of |Δrt|;
* ``tv``: share of nodes with the same ventricle;
* ``tm``: Pearson correlation, overall and outside the septum (shipped rt < 2/3).

``tm`` is computed twice: with Cobiveco's septal convention (tm 0 on the mid-septal surface) and
with the LV-septum convention that the shipped field follows (tm 1 at the LV endocardium down to 0
at the RV septal endocardium). Usage::

    python experiments/coordinates_dti004.py [--json]

With ``--json`` the last line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def agreement(ours: dict, heart) -> dict:
    """Agreement figures between computed coordinates ``ours`` and the shipped ones of ``heart``."""
    dab = np.abs(ours["ab"] - heart.ab)
    drt = np.abs(ours["rt"] - heart.rt)
    drt = np.minimum(drt, 1.0 - drt)
    free = heart.rt < 2.0 / 3.0
    return {
        "ab_median_abs_diff": float(np.median(dab)),
        "ab_p90_abs_diff": float(np.percentile(dab, 90)),
        "rt_circular_median_abs_diff": float(np.median(drt)),
        "rt_circular_p90_abs_diff": float(np.percentile(drt, 90)),
        "tv_agreement_percent": float(100.0 * np.mean(ours["tv"] == heart.tv)),
        "tm_pearson": float(np.corrcoef(ours["tm"], heart.tm)[0, 1]),
        "tm_pearson_free_walls": float(np.corrcoef(ours["tm"][free], heart.tm[free])[0, 1]),
        "tm_median_abs_diff": float(np.median(np.abs(ours["tm"] - heart.tm))),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = parser.parse_args(argv)

    from purkinfer.geometry.coordinates import ventricular_coordinates
    from purkinfer.subjects import data_root, load_subject

    folder = data_root() / "camps-dti004-biv-clinical-ecg"
    if not folder.is_dir():
        print(f"DTI004 not found at {folder}", file=sys.stderr)
        return 1
    heart = load_subject("dti004").heart
    results = {}
    for septum in ("cobiveco", "lv"):
        t0 = time.perf_counter()
        ours = ventricular_coordinates(
            heart.nodes, heart.tetrahedra, heart.lv_endocardium, heart.rv_endocardium, septum=septum, source=heart.source
        )
        results[septum] = {**agreement(ours, heart), "seconds": round(time.perf_counter() - t0, 2)}
    load = os.getloadavg()[0]
    print(f"DTI004: {heart.n_nodes} nodes, {heart.n_tetrahedra} tetrahedra (our mesh); load average {load:.1f}")
    print(f"{'figure':34s} {'septum=cobiveco':>16s} {'septum=lv':>12s}")
    for key in results["cobiveco"]:
        print(f"{key:34s} {results['cobiveco'][key]:16.4f} {results['lv'][key]:12.4f}")
    if args.json:
        print(
            json.dumps(
                {
                    "subject": "dti004",
                    "nodes": heart.n_nodes,
                    "tetrahedra": heart.n_tetrahedra,
                    "load_average": load,
                    "results": results,
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
