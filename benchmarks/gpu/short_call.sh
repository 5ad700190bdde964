# A short GPU call (BUDGET s, 2026-12-20, when little device time is left): the 11 x 11 library
# solved here by `hzdjax sweep` (cold compilation cache), then the whole-body QP at 1 kHz in a
# batch of 4096 standing robots with the GPU to itself, then, with what is left, the WBC
# validation (20 steps) in the foreground until the budget (its log comes back either way).
source benchmarks/gpu/env.sh || exit 1
library
BUDGET=$(( $(left) - 20 )) bash benchmarks/gpu/wbc_timing.sh 2>&1 | tee "$OUT/wbc_timing.log" | tail -n 25
L=$(left)
if [ "$L" -gt 60 ]; then
  XLA_PYTHON_CLIENT_PREALLOCATE=false timeout $(( L - 10 )) python3 -m hzdjax.cli validate runs/df \
    --steps 20 --controller wbc > "$OUT/validate_wbc.log" 2>&1
  tail -n 30 "$OUT/validate_wbc.log"; cp runs/df/validation_wbc.csv "$OUT/" 2>/dev/null
fi
