# Second call (right after gpu/call1.sh, on the same warm machine): wait for the background WBC
# validation (at most WBC_WAIT s), then bench_rollout on the library (MJX with the PD output
# controller, which is also the PD validation's figure: pass rate and tracking RMS per gait,
# against 16 MuJoCo C processes) with the time left.
source benchmarks/gpu/env.sh || exit 1
[ -f runs/df/library.h5 ] || { echo "no library: run gpu/call1.sh first"; exit 1; }
BUDGET=${WBC_WAIT:-200} bash benchmarks/gpu/wait.sh
L=$(left)
timeout "$L" python3 benchmarks/bench_rollout.py runs/df --steps 20 --procs 16 --segment 3 \
  --mjx-budget $((L * 11 / 20)) --c-budget $((L / 4)) --out "$OUT/bench_rollout.json" 2>&1 \
  | tee "$OUT/bench_rollout.log" | tail -n 45
grep -q "^exit" runs/wbc.log || { echo "WBC validation still running:"; tail -n 5 runs/wbc.log; }
cp runs/wbc.log runs/df/validation*.csv "$OUT/" 2>/dev/null
