"""Soft-DTW speed: purkinfer vs pysdtw vs tslearn's SoftDTWLossPyTorch, same inputs, same run.

Workload (issue 4): a population of B particles x L leads, each lead aligned on its own against
the target lead: B·L univariate pairs of T x T samples, gamma = 1. Times forward alone and
forward + backward (gradient w.r.t. the simulated signals), min over repeats after a warm-up.

    python experiments/benchmarks/soft_dtw.py                      # 512 x 12 x 150, 2 threads
    python experiments/benchmarks/soft_dtw.py --json               # last line: one JSON object
    python experiments/benchmarks/soft_dtw.py --device cuda        # ours on the GPU (baselines
                                                                   # on the CPU unless --gpu-baselines)

The JSON metric is forward+backward throughput in DP cells per second (higher is better);
``ratios`` are speed-ups of ours over each baseline. Seconds for every variant are in ``config``.
Baselines: ``pip install ".[bench]"`` (pysdtw, tslearn).
"""

from __future__ import annotations

import argparse
import json
import os
import time

CPU_SECONDS: dict[str, float] = {}


def _timeit(fn, repeats, key):
    """Min wall time over repeats; the process CPU time (all threads) of that run goes to
    CPU_SECONDS[key] — on a shared machine it shows the work done, independent of contention."""
    best = float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if wall < best:
            best, CPU_SECONDS[key] = wall, cpu
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--leads", type=int, default=12)
    ap.add_argument("--length", type=int, default=150)
    ap.add_argument("--gamma", type=float, default=1.0)
    ap.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--gpu-baselines", action="store_true", help="pysdtw with use_cuda=True")
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    import numba
    import torch

    from purkinfer.discrepancy import soft_dtw

    torch.set_num_threads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    dtype = getattr(torch, args.dtype)
    dev = torch.device(args.device)
    gen = torch.Generator().manual_seed(0)
    b, leads, t = args.batch, args.leads, args.length
    x = torch.randn(b, leads, t, generator=gen, dtype=dtype)
    y = torch.randn(1, leads, t, generator=gen, dtype=dtype)
    cells = b * leads * t * t

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    def ours_fwd(xx, yy):
        with torch.no_grad():
            soft_dtw(xx, yy, args.gamma)
        sync()

    def ours_fwd_bwd(xx, yy):
        xg = xx.detach().requires_grad_()
        soft_dtw(xg, yy, args.gamma).sum().backward()
        sync()

    xd, yd = x.to(dev), y.to(dev)
    ours_fwd(xd[:2], yd)
    ours_fwd_bwd(xd[:2], yd)
    seconds = {
        "ours_fwd": _timeit(lambda: ours_fwd(xd, yd), args.repeats, "ours_fwd"),
        "ours_fwd_bwd": _timeit(lambda: ours_fwd_bwd(xd, yd), args.repeats, "ours_fwd_bwd"),
    }
    with torch.no_grad():
        ours_val = soft_dtw(xd, yd, args.gamma).cpu().reshape(-1)

    baselines, agreement = {}, {}
    if not args.no_baselines:
        # Both libraries take (pairs, time, dim) and return one value per pair.
        xp = x.reshape(b * leads, t, 1)
        yp = y.expand(b, leads, t).reshape(b * leads, t, 1).contiguous()
        candidates = {}
        try:
            import pysdtw

            use_cuda = bool(args.gpu_baselines and torch.cuda.is_available())
            candidates["pysdtw"] = (
                pysdtw.SoftDTW(gamma=args.gamma, use_cuda=use_cuda),
                torch.device("cuda" if use_cuda else "cpu"),
            )
        except ImportError:
            print("pysdtw not installed; skipped")
        try:
            from tslearn.metrics import SoftDTWLossPyTorch

            candidates["tslearn"] = (SoftDTWLossPyTorch(gamma=args.gamma), torch.device("cpu"))
        except ImportError:
            print("tslearn not installed; skipped")
        for name, (fn, bdev) in candidates.items():
            xb, yb = xp.to(bdev), yp.to(bdev)

            def fwd(xx=xb, yy=yb, fn=fn, bdev=bdev):
                with torch.no_grad():
                    out = fn(xx, yy)
                if bdev.type == "cuda":
                    torch.cuda.synchronize()
                return out

            def fwd_bwd(xx=xb, yy=yb, fn=fn, bdev=bdev):
                xg = xx.detach().requires_grad_()
                fn(xg, yy).sum().backward()
                if bdev.type == "cuda":
                    torch.cuda.synchronize()

            fwd(xb[:2], yb[:2])
            fwd_bwd(xb[:2], yb[:2])
            seconds[f"{name}_fwd"] = _timeit(fwd, args.repeats, f"{name}_fwd")
            seconds[f"{name}_fwd_bwd"] = _timeit(fwd_bwd, args.repeats, f"{name}_fwd_bwd")
            ref = fwd().detach().cpu().reshape(-1).to(torch.float64)
            agreement[name] = float(((ours_val.double() - ref).abs() / ref.abs().clamp_min(1e-12)).max())
            baselines[name] = cells / seconds[f"{name}_fwd_bwd"]

    ours = cells / seconds["ours_fwd_bwd"]
    load = os.getloadavg()
    print(
        f"soft-DTW {b} x {leads} leads x {t}x{t}, gamma {args.gamma}, {args.dtype}, "
        f"device {dev}, {args.threads} threads, load average {load[0]:.2f}"
    )
    print(
        f"{'':>10} {'forward s':>10} {'fwd+bwd s':>10} {'fwd x':>7} {'fwd+bwd x':>9} "
        f"{'fwd cpu-s':>10} {'f+b cpu-s':>10} {'max rel diff':>13}"
    )
    for name in ["ours", *baselines]:
        f, fb = seconds[f"{name}_fwd"], seconds[f"{name}_fwd_bwd"]
        rf = f / seconds["ours_fwd"]
        rfb = fb / seconds["ours_fwd_bwd"]
        diff = agreement.get(name, 0.0)
        print(
            f"{name:>10} {f:10.3f} {fb:10.3f} {rf:7.2f} {rfb:9.2f} "
            f"{CPU_SECONDS[name + '_fwd']:10.3f} {CPU_SECONDS[name + '_fwd_bwd']:10.3f} "
            f"{diff:13.2e}"
        )
    print("(x = baseline wall time / ours; cpu-s = process CPU time over all threads; max rel diff = values vs ours)")
    if args.json:
        print(
            json.dumps(
                {
                    "metric": "soft-DTW forward+backward throughput",
                    "unit": "DP cells per second (higher is better)",
                    "ours": ours,
                    "baselines": baselines,
                    "ratios": {k: ours / v for k, v in baselines.items()},
                    "config": {
                        "batch": b,
                        "leads": leads,
                        "length": t,
                        "gamma": args.gamma,
                        "dtype": args.dtype,
                        "device": str(dev),
                        "threads": args.threads,
                        "repeats": args.repeats,
                        "seconds": seconds,
                        "cpu_seconds": dict(CPU_SECONDS),
                        "forward_ratios": {k: seconds[f"{k}_fwd"] / seconds["ours_fwd"] for k in baselines},
                        "max_rel_value_diff": agreement,
                        "load_average_1min": load[0],
                    },
                }
            )
        )


if __name__ == "__main__":
    main()
