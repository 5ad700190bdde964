# One GPU call with what matters most when only one fits (2026-12-20): the 11 x 11 library
# solved here by `hzdjax sweep` (cold compilation cache), then its two validations (WBC and
# PD, 20 steps) started side by side in their own process sessions, then the whole-body QP at
# 1 kHz in a batch of 4096 standing robots in the foreground: it shares the GPU with the two
# validations, so its cost per control step is an upper bound. Then waiting for both
# validations with the time left, and bench_rollout if time is still left. Everything comes
# back in $OUT/all.tar.gz (the logs, CSVs, JSON, summary, library.h5), the CSVs and the
# timing JSON also as files.
source benchmarks/gpu/env.sh || exit 1
library
export XLA_PYTHON_CLIENT_PREALLOCATE=false
start_validation wbc
start_validation pd
L=$(left); B=$(( L - 60 < 300 ? L - 60 : 300 ))
BUDGET=$B bash benchmarks/gpu/wbc_timing.sh 2>&1 | tee "$OUT/wbc_timing.log" | tail -n 25
while ! validations_done && [ "$(left)" -gt 25 ]; do sleep 5; done
echo "== WBC"; tail -n 30 runs/wbc.log; echo "== PD"; tail -n 30 runs/pd.log
L=$(left)
if validations_done && [ "$L" -gt 150 ]; then  # bench_rollout (finish.sh's) with the time left
  timeout "$L" python3 benchmarks/bench_rollout.py runs/df --steps 20 --procs 16 --segment 3 \
    --mjx-budget $((L * 2 / 5)) --c-budget $((L / 4)) --out "$OUT/bench_rollout.json" 2>&1 \
    | tee "$OUT/bench_rollout.log" | tail -n 40
fi
mkdir -p runs/pack && cp runs/wbc.log runs/pd.log runs/df/validation*.csv runs/df/heatmap_*.png "$OUT"/*.log "$OUT"/*.json "$OUT"/*.csv "$OUT"/*.yaml runs/pack/ 2>/dev/null
rm -f "$OUT"/*.csv "$OUT"/*.yaml "$OUT"/wbc_timing.log
tar czf "$OUT/all.tar.gz" -C runs pack
cp runs/df/validation*.csv "$OUT/" 2>/dev/null; ls -la "$OUT"
nvidia-smi --query-gpu=memory.used --format=csv,noheader
