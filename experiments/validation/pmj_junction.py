"""Block threshold of a transitional-patch PMJ on the cable-into-slab set-up at the twin's calibrated 0.5 mm
conductivities (Bueno-Orovio endo tissue, Trovato 2020 cable, semi-implicit coupling, dt 0.05 ms, layer factor 3.33).

    NPMJ=60 python experiments/validation/pmj_junction.py LAYER LO HI [R ...]

``LAYER``: fast-layer cubes under the junction (2: the twin's; 4: the worst local load of the bench's hearts);
``LO`` / ``HI`` kΩ: an R that conducts and one that blocks (both run; ``LO_KNOWN=1`` skips ``LO``). R_block is
bisected on log R to 5 %, then one run at 0.8 × the largest R that conducts; each extra ``R`` is run first.
One JSON line per run on stdout (docs/validation/pmj.md)."""

import json
import math
import os
import sys
import time

from purkinfer.monodomain import Conductivity
from purkinfer.monodomain.calibration import pmj_delay

#: S/m: calibrate("bueno_orovio:endo", {fibre 0.65, sheet 0.45, normal 0.35, purkinje 2.0 m/s}, 0.5, 0.05,
#: purkinje_model="trovato2020").
CALIBRATED = {"fibre": 0.19653454, "sheet": 0.12402795, "normal": 0.08971244, "purkinje": 2.04825328}


def main(argv):
    n = int(os.environ.get("NPMJ", "60"))
    layer, lo, hi = int(argv[0]), float(argv[1]), float(argv[2])
    dx, c = 0.5, CALIBRATED
    slab = (max(6.0, 4 * dx),) * 2 + (max(3.0, (layer + 3) * dx),)
    sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], endo_factor=3.33, endo_isotropic=True)
    kw = {
        "tissue_model": "bueno_orovio:endo",
        "purkinje_model": "trovato2020",
        "conductivity": sigma,
        "purkinje_sigma": c["purkinje"],
        "dx": dx,
        "purkinje_dx": 0.1,
        "slab": slab,
        "endo_layer": layer,
        "transitional": True,
        "coupling": "semi-implicit",
        "dt": 0.05,
        "t_end": 60.0,
    }

    def run(r, tag):
        t0 = time.time()
        x = pmj_delay(r, n, **kw)
        row = {"layer": layer, "n": n, "tag": tag, "r": round(r, 1), "delay_ms": x.delay_ms, "blocked": x.blocked}
        print(json.dumps({**row, "s": round(time.time() - t0, 1)}), flush=True)
        return x

    for r in argv[3:]:
        run(float(r), "extra")
    a, b = lo, hi
    if run(b, "hi").delay_ms is not None:
        raise SystemExit(f"pmj_junction: error: {b:g} kΩ conducts; give a larger HI")
    if not os.environ.get("LO_KNOWN") and run(a, "lo").delay_ms is None:
        raise SystemExit(f"pmj_junction: error: {a:g} kΩ does not conduct; give a smaller LO")
    while b / a > 1.05:
        m = math.sqrt(a * b)
        if run(m, "bisect").delay_ms is not None:
            a = m
        else:
            b = m
    print(json.dumps({"layer": layer, "n": n, "r_block_lo": a, "r_block_hi": b}), flush=True)
    run(0.8 * a, "0.8xR_block")


if __name__ == "__main__":
    main(sys.argv[1:])
