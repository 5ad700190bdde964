# One call, three issue figures: the 11 x 11 library (runs/df: solved here by `hzdjax sweep`
# if not carried, its log, summary and library.h5 copied to $OUT), the whole-body QP at 1 kHz
# in a batch of 4096 standing robots (gpu/wbc_timing.sh), then bench_rollout on the library
# (MJX against 16 MuJoCo C processes, the PD controller) with the time left.
source benchmarks/gpu/env.sh || exit 1
library
L=$(left)
BUDGET=$(( L / 2 < 200 ? L / 2 : 200 )) bash benchmarks/gpu/wbc_timing.sh
L=$(left)
if [ "$L" -gt 120 ]; then
  timeout "$L" python3 benchmarks/bench_rollout.py runs/df --steps 20 --procs 16 --segment 3 \
    --mjx-budget $((L * 2 / 5)) --c-budget $((L / 4)) --out "$OUT/bench_rollout.json" 2>&1 \
    | tee "$OUT/bench_rollout.log" | tail -n 40
fi
