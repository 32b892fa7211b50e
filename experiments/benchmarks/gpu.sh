#!/usr/bin/env bash
# Every benchmark that has a CUDA path, on one GPU, < 10 min in all: the GPU tests (CUDA against
# CPU), the batched Eikonal and the whole forward model on DTI004, soft-DTW, the Niederer-slab
# throughput (TT06 vs TorchCor, ToR-ORd beside it), a coupled Purkinje cable + slab run (PMJ
# delay), and the whole-heart monodomain on a short window. Each step has its own time limit so
# one slow step cannot eat the others; results go to $OUT (default ./out/gpu), one JSON line per
# benchmark in results.jsonl.
#
#   bash experiments/benchmarks/gpu.sh            # from the repository root
#   OUT=/tmp/x HEART_T_END=20 bash experiments/benchmarks/gpu.sh
set -u
OUT=${OUT:-out/gpu}
HEART_T_END=${HEART_T_END:-10}          # ms of the whole-heart run (150 = one QRS; ~minutes)
PY=${PYTHON:-python}
mkdir -p "$OUT"
: > "$OUT/results.jsonl"
export PYTHONUNBUFFERED=1

"$PY" - <<'EOF' | tee "$OUT/env.txt"
import torch
print("torch", torch.__version__, "cuda", torch.version.cuda, "available", torch.cuda.is_available())
if torch.cuda.is_available():
    print("device", torch.cuda.get_device_name(0))
EOF
if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "no CUDA device: nothing to do" | tee -a "$OUT/env.txt"
    exit 1
fi

run() {  # run <name> <seconds> <command...>: last stdout line (the JSON) into results.jsonl
    local name=$1 limit=$2
    shift 2
    echo "== $name (limit ${limit}s)"
    local t0=$SECONDS
    timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
    local rc=$?
    echo "   rc=$rc in $((SECONDS - t0)) s; log $OUT/$name.log"
    tail -n 1 "$OUT/$name.log" | grep '^{' >> "$OUT/results.jsonl" || echo "   (no JSON line)"
    tail -n 4 "$OUT/$name.log"
}

# 0. The CUDA paths against the CPU ones (tests marked gpu).
echo "== gpu tests"
timeout 180 "$PY" -m pytest -q -m gpu tests/test_gpu.py > "$OUT/gpu_tests.log" 2>&1
echo "   rc=$?; log $OUT/gpu_tests.log"
tail -n 3 "$OUT/gpu_tests.log"

# 1. The inference's kernels: Eikonal and the whole forward model (baselines on the CPU), soft-DTW.
run eikonal 120 "$PY" experiments/benchmarks/eikonal.py --device cuda --baseline-sims 32 --json
run forward 120 "$PY" experiments/benchmarks/forward.py --device cuda --baseline-sims 16 --json
run soft_dtw 90 "$PY" experiments/benchmarks/soft_dtw.py --device cuda --json

# 2. Niederer slab at 0.5 and 0.2 mm (the 0.2 mm slab has 52 500 cells: enough to fill a GPU a little).
run slab_dx0.5 150 "$PY" experiments/benchmarks/monodomain.py --device cuda --dx 0.5 --t-end 20 --json
run slab_dx0.2 150 "$PY" experiments/benchmarks/monodomain.py --device cuda --dx 0.2 --t-end 10 --json

# 3. Coupled Trovato cable + TT06 slab on the GPU: the anterograde PMJ delay at the paper's values.
run pmj_delay 120 "$PY" - <<'EOF'
import json, time, warnings
warnings.filterwarnings("ignore")
from purkinfer.monodomain.calibration import pmj_delay
rows = {}
for r in (500.0, 1000.0):
    t0 = time.perf_counter()
    res = pmj_delay(r, 60, compile=True, device="cuda")
    rows[str(r)] = {"delay_ms": res.delay_ms, "blocked": res.blocked, "wall_s": time.perf_counter() - t0}
    print(r, rows[str(r)], flush=True)
print(json.dumps({"metric": "PMJ anterograde delay (Trovato cable -> TT06 slab, N=60)", "unit": "ms",
                  "ours": rows["500.0"]["delay_ms"], "baselines": {}, "ratios": {}, "config": rows}))
EOF

# 4. Whole heart (DTI004 0.5 mm, ToR-ORd endo, root spheres) on a short window; TorchCor beside it.
run heart_dx0.5 240 "$PY" experiments/benchmarks/monodomain_heart.py --device cuda --dx 0.5 \
    --t-end "$HEART_T_END" --json

echo "results: $OUT/results.jsonl"
cat "$OUT/results.jsonl"
