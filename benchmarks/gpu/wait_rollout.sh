# The call after validate.sh, on the same warm machine: wait for its WBC validation until this
# call's budget (wait.sh), then bench_rollout on the library (MJX against 16 MuJoCo C
# processes, PD controller) with the time left, once the GPU is free.
source benchmarks/gpu/env.sh || exit 1
BUDGET=$(left) bash benchmarks/gpu/wait.sh
L=$(left)
if grep -q "^exit" runs/wbc.log && [ "$L" -gt 150 ]; then
  timeout "$L" python3 benchmarks/bench_rollout.py runs/df --steps 20 --procs 16 --segment 3 \
    --mjx-budget $((L * 2 / 5)) --c-budget $((L / 4)) --out "$OUT/bench_rollout.json" 2>&1 \
    | tee "$OUT/bench_rollout.log" | tail -n 40
fi
