# Two jobs queued on one GPU, one after the other, in their own process session (they outlive
# a time-limited call while the machine stays up): the WBC validation of the 11 x 11 library
# (runs/df, carried; runs/wbc.log), then bench_solve on the 11 x 11 Digit grid against an IPOPT
# reference (REF, default the tol 1e-8 one in benchmarks/results; TOL, INERTIA; no IPOPT pool;
# runs/solve.log, runs/bench_solve.json). Call it again in the next call on the same warm
# machine: it starts nothing twice, waits for the queue until this call's budget and copies
# what exists into $OUT.
source benchmarks/gpu/env.sh || exit 1
library
REF=${REF:-benchmarks/results/ipopt-ref-digit-11x11-tol1e-8.json}
if [ ! -f runs/queue.pid ]; then
  setsid nohup bash -c "
    python3 -m hzdjax.cli validate runs/df --steps 20 --controller wbc > runs/wbc.log 2>&1
    echo \"exit \$?\" >> runs/wbc.log
    cp runs/df/validation*.csv runs/ 2>/dev/null
    python3 benchmarks/bench_solve.py --robot digit --tol ${TOL:-1e-8} --max-iter 500 \
      --hessian-chunk 8 --inertia ${INERTIA:-inertia} --ipopt-ref $REF \
      --out runs/bench_solve.json > runs/solve.log 2>&1
    echo \"exit \$?\" >> runs/solve.log" > /dev/null 2>&1 &
  echo $! > runs/queue.pid
fi
while ! grep -q "^exit" runs/solve.log 2>/dev/null && [ "$(left)" -gt 15 ]; do sleep 5; done
for f in runs/wbc.log runs/solve.log; do [ -f "$f" ] && { echo "== $f"; tail -n 30 "$f"; }; done
cp runs/wbc.log runs/solve.log runs/bench_solve.json runs/validation*.csv runs/df/*.png "$OUT/" 2>/dev/null
nvidia-smi --query-gpu=memory.used --format=csv,noheader
