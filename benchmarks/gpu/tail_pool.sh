# The tail compaction's batch chosen by an A/B on this machine (gpu/tail_ab.py: TAILS, default
# 16 32 64, REPS warm solves each, every T's programs compiled first), then issue 4's run
# (bench_solve at tol 1e-4, cold cache, ARGS default "--repeat 1 --no-profile", the 16-process
# IPOPT pool on 16 points, deadline IPD s) with the fastest T (--tail); logs and JSON in $OUT.
source benchmarks/gpu/env.sh || exit 1
use_ipopt || exit 1
HZDJAX_CACHE=/tmp/jaxcache-tail timeout "$(( $(left) - ${KEEP:-250} ))" python3 benchmarks/gpu/tail_ab.py \
  --tails ${TAILS:-16 32 64} --reps "${REPS:-2}" --out "$OUT/tail.json" 2>&1 \
  | tee "$OUT/tail.log" | grep -v "^W1" | tail -n 20
T=$(python3 -c "
import json, statistics as s, sys
try:
    rows = json.load(open('$OUT/tail.json'))['rows']
except Exception:
    sys.exit(print(16))
ts = sorted({r['tail'] for r in rows})
print(min(ts, key=lambda t: s.median(r['wall_s'] for r in rows if r['tail'] == t)))")
echo "the tail batch for the run: $T"
solve_grid sc-solve pool ${ARGS:---repeat 1 --no-profile} --tail "$T" --ipopt-procs 16 \
  --ipopt-points 16 --ipopt-deadline "${IPD:-150}"
