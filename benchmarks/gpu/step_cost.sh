# The cost of one control step of the library validation's batched rollout on the GPU
# (benchmarks/bench_validate_step.py): the variants compile side by side (one process each,
# XLA compiles on one core), then take turns on the GPU for the timing (flock). LIB: a
# library folder with ~121 converged gaits (default runs/df, carried: see validate.sh).
# FLAGS_CB: an extra run of the wbc variant under these XLA_FLAGS (e.g. command buffers).
source benchmarks/gpu/env.sh || exit 1
export XLA_PYTHON_CLIENT_PREALLOCATE=false
LIB=${LIB:-runs/df}
for v in ${VARIANTS:-pd wbc wbc-lean wbc-iter0 wbc-iter0-noscale}; do
  timeout "$(left)" python3 benchmarks/bench_validate_step.py "$LIB" --variant "$v" \
    --seconds "${SECS:-0.3}" --lock /tmp/step.lock --out "$OUT/step-$v.json" > "$OUT/step-$v.log" 2>&1 &
done
if [ -n "$FLAGS_CB" ]; then
  XLA_FLAGS="$FLAGS_CB" HZDJAX_CACHE=/tmp/cc-cb timeout "$(left)" python3 benchmarks/bench_validate_step.py \
    "$LIB" --variant wbc --seconds "${SECS:-0.3}" --lock /tmp/step.lock --out "$OUT/step-wbc-cb.json" \
    > "$OUT/step-wbc-cb.log" 2>&1 &
fi
wait
for f in "$OUT"/step-*.log; do echo "== $f"; tail -n 4 "$f"; done
