# bench_rollout.py on the GPU machine (issue 6: MJX against 16 MuJoCo C processes, same
# controller): the 11 x 11 library (runs/df; solved here first if not carried, ~150 s), then,
# queued one after the other in their own process session (they outlive a time-limited call
# while the machine stays up; logs runs/ro-*.log, JSON runs/ro-*.json):
#   wbc-c8: the walking QP, 8 rollouts a gait (968), both sides time-boxed (throughput);
#   pd:     the HZD output PD, one rollout a gait, until every gait has fallen or walked 20
#           steps (the pass rate and throughput of the plain library run);
#   pd-c32: the PD, 32 rollouts a gait (3,872), MJX only, time-boxed (the card's throughput
#           at a larger batch).
# Call it again in the next call on the same warm machine: it starts nothing twice, waits for
# the queue until this call's budget and copies what exists into $OUT.
source benchmarks/gpu/env.sh || exit 1
library
B="python3 benchmarks/bench_rollout.py runs/df --steps 20 --procs 16 --segment 3"
if [ ! -f runs/ro.pid ]; then
  setsid nohup bash -c "
    timeout 900 $B --controller wbc --copies 8 --c-chunk 4 --mjx-budget 120 --c-budget 90 \
      --out runs/ro-wbc-c8.json > runs/ro-wbc-c8.log 2>&1; echo \"exit \$?\" >> runs/ro-wbc-c8.log
    timeout 600 $B --controller pd --out runs/ro-pd.json > runs/ro-pd.log 2>&1
    echo \"exit \$?\" >> runs/ro-pd.log
    timeout 400 $B --controller pd --copies 32 --no-c --mjx-budget 90 --out runs/ro-pd-c32.json \
      > runs/ro-pd-c32.log 2>&1; echo \"exit \$?\" >> runs/ro-pd-c32.log
    echo done > runs/ro.done" > /dev/null 2>&1 &
  echo $! > runs/ro.pid
fi
while [ ! -f runs/ro.done ] && [ "$(left)" -gt 15 ]; do sleep 5; done
for f in runs/ro-*.log; do [ -f "$f" ] && { echo "== $f"; tail -n 24 "$f"; }; done
cp runs/ro-*.log runs/ro-*.json "$OUT/" 2>/dev/null
[ -f runs/df/library.h5 ] && cp -n runs/df/summary.csv "$OUT/" 2>/dev/null
nvidia-smi --query-gpu=memory.used --format=csv,noheader
