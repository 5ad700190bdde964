# The 11 x 11 Digit grid against the 16-process IPOPT pool in the foreground, for a call with
# little device time left (gpu/scale.sh's solve step alone, no queue): bench_solve at tol 1e-4
# (cold compilation cache, --repeat, the pool on 16 points, deadline IPD s, default 150), its
# log and JSON straight into $OUT (a call cut short still returns what was written).
source benchmarks/gpu/env.sh || exit 1
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .ipopt/*.whl || exit 1
mkdir -p /tmp/ipopt && tar xJf .ipopt/lib.tar.xz -C /tmp/ipopt || exit 1
export LD_LIBRARY_PATH=/tmp/ipopt/lib:$LD_LIBRARY_PATH
timeout "$(left)" python3 benchmarks/bench_solve.py --robot digit --tol 1e-4 --max-iter 500 \
  --repeat --ipopt-procs 16 --ipopt-points 16 --ipopt-deadline "${IPD:-150}" \
  --out "$OUT/sc-solve.json" 2>&1 | tee "$OUT/sc-solve.log" | grep -v "^  " | tail -n 60
nvidia-smi --query-gpu=memory.used --format=csv,noheader
