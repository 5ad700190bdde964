# The whole-body QP at 1 kHz in a batch of 4096 standing robots: cost per control step, residuals.
source benchmarks/gpu/env.sh || exit 1
XLA_FLAGS= timeout "$(left)" python3 benchmarks/bench_wbc.py --parts timing --batch 4096 --out "$OUT/bench_wbc_4096.json" 2>&1 | tail -n 20
