# The 11 x 11 Digit grid against the 16-process IPOPT pool in the foreground, for a call with
# little device time left (gpu/scale.sh's solve step alone, no queue): bench_solve at tol 1e-4
# (cold compilation cache, --repeat, the pool on 16 points, deadline IPD s, default 150), its
# log and JSON straight into $OUT (a call cut short still returns what was written).
source benchmarks/gpu/env.sh || exit 1
use_ipopt || exit 1
timeout "$(left)" python3 benchmarks/bench_solve.py --robot digit --tol 1e-4 --max-iter 500 \
  --repeat --ipopt-procs 16 --ipopt-points 16 --ipopt-deadline "${IPD:-150}" \
  --out "$OUT/sc-solve.json" 2>&1 | tee "$OUT/sc-solve.log" | grep -v "^  " | tail -n 60
nvidia-smi --query-gpu=memory.used --format=csv,noheader
