# The 11 x 11 Digit library (runs/df, carried or solved here first) validated on the GPU:
# the WBC validation in its own process session (it outlives a time-limited call while the
# machine stays up: benchmarks/gpu/wait.sh in the next call waits for it), then, with the
# time left, the PD validation and bench_rollout (MJX against 16 MuJoCo C processes).
source benchmarks/gpu/env.sh || exit 1
library
start_wbc
BUDGET=$(left) bash benchmarks/gpu/wait.sh
grep -q "^exit" runs/wbc.log || exit 0
L=$(left)
if [ -z "$SKIP_PD" ] && [ "$L" -gt 150 ]; then  # SKIP_PD=1: the PD validation is at hand
  timeout "$L" python3 -m hzdjax.cli validate runs/df --steps 20 --controller pd 2>&1 | tee "$OUT/validate_pd.log" | tail -n 12
  cp runs/df/validation.csv "$OUT/" 2>/dev/null
fi
L=$(left)
if [ "$L" -gt 120 ]; then
  timeout "$L" python3 benchmarks/bench_rollout.py runs/df --steps 20 --procs 16 --segment 3 \
    --mjx-budget $((L / 3)) --c-budget $((L / 4)) --out "$OUT/bench_rollout.json" 2>&1 | tee "$OUT/bench_rollout.log" | tail -n 40
fi
