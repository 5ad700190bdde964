# Throughput against batch size on the GPU machine, queued one after the other in their own
# process session (they outlive a time-limited call while the machine stays up; logs and
# JSON in runs/sc-*; call again on the same warm machine to wait and collect):
#   linalg: the KKT factorisation's dense kernels at batches 121 and 484 (bench_linalg.py);
#   solve:  the 11 x 11 Digit grid (tol 1e-4, the sweep's NLP and hessian_chunk), a warm
#           repeat with the tail batch ready, the programs' memory analysis, and a
#           16-process IPOPT pool on 16 of its points (issue 4's 30x line);
#   lib:    sweeps/digit_library.yaml (1,331 gaits) in chunks of ${LIBCHUNK:-666} (issue 5);
#           solver.stream as the config resolves it (on: one batch of that many slots kept
#           full), or LIBSTREAM=true / false.
# SKIPSOLVE=1: the library alone; SKIPLINALG=1: no linalg.
source benchmarks/gpu/env.sh || exit 1
mkdir -p runs
if [ ! -f runs/sc.pid ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .ipopt/*.whl || exit 1
  mkdir -p /tmp/ipopt && tar xJf .ipopt/lib.tar.xz -C /tmp/ipopt || exit 1
  setsid nohup bash -c "
    export LD_LIBRARY_PATH=/tmp/ipopt/lib:\$LD_LIBRARY_PATH
    if [ -z \"${SKIPSOLVE}\" ]; then
    [ -z \"${SKIPLINALG}\" ] && { timeout 120 python3 benchmarks/bench_linalg.py --batch 121 484 \
      --out runs/sc-linalg.json > runs/sc-linalg.log 2>&1; echo \"exit \$?\" >> runs/sc-linalg.log; }
    timeout 600 python3 benchmarks/bench_solve.py --robot digit --tol 1e-4 --max-iter 500 \
      --repeat --ipopt-procs 16 --ipopt-points 16 --ipopt-deadline ${IPD:-200} \
      --out runs/sc-solve.json > runs/sc-solve.log 2>&1; echo \"exit \$?\" >> runs/sc-solve.log
    fi
    t0=\$(date +%s)
    cfg=sweeps/digit_library.yaml
    if [ -n \"${LIBSTREAM}\" ]; then
      sed 's/max_iter: 500}/max_iter: 500, stream: ${LIBSTREAM}}/' \$cfg > runs/lib-stream.yaml
      grep -q 'stream: ${LIBSTREAM}' runs/lib-stream.yaml && cfg=runs/lib-stream.yaml
    fi
    timeout 900 python3 -m hzdjax.cli sweep \$cfg --out runs/lib \
      --chunk ${LIBCHUNK:-666} > runs/sc-lib.log 2>&1; echo \"exit \$?\" >> runs/sc-lib.log
    echo \"sweep wall \$(( \$(date +%s) - t0 )) s\" >> runs/sc-lib.log
    echo done > runs/sc.done" > /dev/null 2>&1 &
  echo $! > runs/sc.pid
fi
while [ ! -f runs/sc.done ] && [ "$(left)" -gt 15 ]; do sleep 5; done
for f in runs/sc-*.log; do [ -f "$f" ] && { echo "== $f"; tail -n 40 "$f"; }; done
mkdir -p "$OUT/lib"
cp runs/sc-*.log runs/sc-*.json "$OUT/" 2>/dev/null
cp runs/lib/summary.csv runs/lib/config.resolved.yaml runs/lib/*.png "$OUT/lib/" 2>/dev/null
nvidia-smi --query-gpu=memory.used --format=csv,noheader
