# Where the rest-of-iteration program's memory goes on the GPU (issue 4's 50 MB a gait):
# the 11 x 11 Digit grid's programs compiled alone (bench_solve --compile-only, a chunk of
# CHUNK, default 121) with XLA's dump on, then benchmarks/xla_peaks.py keeps each large
# module's peak (the values live there and the JAX operations that made them): a few small
# files in $OUT/peaks instead of the whole dump.
source benchmarks/gpu/env.sh || exit 1
rm -rf /tmp/xd /tmp/cc-dump  # an empty compilation cache: a cached program is not dumped
HZDJAX_CACHE=/tmp/cc-dump XLA_FLAGS="--xla_dump_to=/tmp/xd --xla_dump_hlo_as_text" timeout "$(left)" python3 \
  benchmarks/bench_solve.py --robot digit --tol 1e-4 --compile-only --chunk "${CHUNK:-121}" \
  --out "$OUT/compile-dump.json" 2>&1 | tail -n 12
python3 benchmarks/xla_peaks.py /tmp/xd --min-mb "${MINMB:-100}" --top 40 --out "$OUT/peaks" | head -n 150
du -sh /tmp/xd
