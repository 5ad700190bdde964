# The call after one_call.sh, on the same warm machine: wait for the WBC and PD validations it
# started (their own process sessions) until this call's budget, bring back their logs and
# CSVs, then bench_rollout on the library (MJX against 16 MuJoCo C processes, PD controller)
# with the time left, if the GPU is free by then.
source benchmarks/gpu/env.sh || exit 1
while ! validations_done && [ "$(left)" -gt 20 ]; do sleep 5; done
echo "== WBC"; tail -n 30 runs/wbc.log; echo "== PD"; tail -n 30 runs/pd.log
cp runs/wbc.log runs/pd.log runs/df/validation*.csv "$OUT/" 2>/dev/null
L=$(left)
if validations_done && [ "$L" -gt 150 ]; then
  timeout "$L" python3 benchmarks/bench_rollout.py runs/df --steps 20 --procs 16 --segment 3 \
    --mjx-budget $((L * 2 / 5)) --c-budget $((L / 4)) --out "$OUT/bench_rollout.json" 2>&1 \
    | tee "$OUT/bench_rollout.log" | tail -n 40
fi
nvidia-smi --query-gpu=memory.used --format=csv,noheader
