# A short GPU call (BUDGET s, for when little device time is left): bench_solve on the 11 x 11
# Digit grid without IPOPT (the solver's wall time with compilation, gaits per second, peak
# device memory per gait), then the whole-body QP at 1 kHz in a batch of 4096 standing robots
# with the time left (gpu/wbc_timing.sh).
source benchmarks/gpu/env.sh || exit 1
timeout $(( $(left) - 20 )) python3 benchmarks/bench_solve.py --robot digit --tol 1e-4 \
  --max-iter 500 --hessian-chunk 8 --no-profile --out "$OUT/bench_solve.json" 2>&1 \
  | tee "$OUT/bench_solve.log" | tail -n 40
L=$(left)
[ "$L" -gt 90 ] && BUDGET=$(( L - 10 )) bash benchmarks/gpu/wbc_timing.sh 2>&1 | tee "$OUT/wbc_timing.log" | tail -n 25
nvidia-smi --query-gpu=memory.used --format=csv,noheader
