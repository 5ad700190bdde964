# Where an iteration's device time goes (gpu/iter_trace.py: the split programs' kernels by
# source line, the default elimination), then the tail compaction's batch A/B
# (gpu/tail_ab.py: TAILS, default 16 32 64 0, REPS solves each); logs and JSON into $OUT.
# SKIPTRACE=1 / SKIPTAIL=1 leave a part out.
source benchmarks/gpu/env.sh || exit 1
if [ "${SKIPTRACE:-0}" != 1 ]; then
  HZDJAX_CACHE=/tmp/jaxcache-trace timeout "$(left)" python3 benchmarks/gpu/iter_trace.py \
    --warm 8 --iters 3 --top 50 --out "$OUT/trace.json" --save-hlo "$OUT/hlo" 2>&1 | tee "$OUT/trace.log" | tail -n 160
fi
if [ "${SKIPTAIL:-0}" != 1 ]; then
  HZDJAX_CACHE=/tmp/jaxcache-tail timeout "$(left)" python3 benchmarks/gpu/tail_ab.py \
    --tails ${TAILS:-16 32 64 0} --reps "${REPS:-2}" --out "$OUT/tail.json" 2>&1 \
    | tee "$OUT/tail.log" | grep -v "^W1" | tail -n 30
fi
