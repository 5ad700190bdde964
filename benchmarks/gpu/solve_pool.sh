# The 11 x 11 Digit grid against the 16-process IPOPT pool in the foreground, for a call with
# little device time left (gpu/scale.sh's solve step alone, no queue): bench_solve at tol 1e-4
# (cold compilation cache, --repeat, the pool on 16 points, deadline IPD s, default 150), its
# log and JSON straight into $OUT (a call cut short still returns what was written). ARGS:
# bench_solve arguments in place of --repeat (e.g. "--repeat 1 --no-profile"); FORWARD=1:
# then the same grid with --elimination forward (the CPU's; the GPU's default is two-ended),
# without the pool, its own empty cache (fwd-solve.json / .log).
source benchmarks/gpu/env.sh || exit 1
use_ipopt || exit 1
solve_grid sc-solve pool ${ARGS:---repeat} --ipopt-procs 16 --ipopt-points 16 \
  --ipopt-deadline "${IPD:-150}"
[ "${FORWARD:-0}" = 1 ] && solve_grid fwd-solve fwd ${ARGS:---repeat} --elimination forward
nvidia-smi --query-gpu=memory.used --format=csv,noheader
