# The whole-body QP validation (hzdjax validate --controller wbc, 20 steps) of a carried 11 x 11
# library in one call: runs/df, or runs/df-h200-nogap (the 2026-12-17 H200 library, before the
# foot-gap constraint) copied there; the CSV and heatmaps come back in $OUT.
source benchmarks/gpu/env.sh || exit 1
[ -f runs/df/library.h5 ] || cp -r runs/df-h200-nogap runs/df || { echo "carry a library"; exit 1; }
export XLA_PYTHON_CLIENT_PREALLOCATE=false
timeout $(( $(left) - 15 )) python3 -m hzdjax.cli validate runs/df --steps 20 --controller wbc \
  2>&1 | tee "$OUT/validate_wbc.log" | tail -n 40
cp runs/df/validation_wbc.csv runs/df/heatmap_*_wbc.png "$OUT/" 2>/dev/null
