# The 11 x 11 Digit grid against the 16-process IPOPT pool in the foreground, for a call with
# little device time left (gpu/scale.sh's solve step alone, no queue): bench_solve at tol 1e-4
# (cold compilation cache, --repeat, the pool on 16 points, deadline IPD s, default 150), its
# log and JSON straight into $OUT (a call cut short still returns what was written). ARGS:
# bench_solve arguments in place of --repeat (e.g. "--repeat 1 --no-profile"); FORWARD=1:
# then the same grid with --elimination forward (the CPU's; the GPU's default is two-ended),
# without the pool, its own empty cache (fwd-solve.json / .log).
source benchmarks/gpu/env.sh || exit 1
use_ipopt || exit 1
HZDJAX_CACHE=/tmp/jaxcache-pool timeout "$(left)" python3 benchmarks/bench_solve.py --robot digit \
  --tol 1e-4 --max-iter 500 ${ARGS:---repeat} --ipopt-procs 16 --ipopt-points 16 \
  --ipopt-deadline "${IPD:-150}" --out "$OUT/sc-solve.json" 2>&1 | tee "$OUT/sc-solve.log" \
  | grep -v "^  " | tail -n 60
if [ "${FORWARD:-0}" = 1 ]; then
  HZDJAX_CACHE=/tmp/jaxcache-fwd timeout "$(left)" python3 benchmarks/bench_solve.py --robot digit \
    --tol 1e-4 --max-iter 500 ${ARGS:---repeat} --elimination forward \
    --out "$OUT/fwd-solve.json" 2>&1 | tee "$OUT/fwd-solve.log" | grep -v "^  " | tail -n 40
fi
nvidia-smi --query-gpu=memory.used --format=csv,noheader
