# Issue 5's library (sweeps/digit_library.yaml, 1,331 gaits) twice on one machine, one
# compilation cache: first with it empty (the cold run's wall time), then into a new
# folder with the programs the first compiled (what a user's next sweep of the same
# problem takes); logs, summaries and the two runs' agreement (status, cost, iterations)
# into $OUT. CHUNK: --chunk (default the config's).
source benchmarks/gpu/env.sh || exit 1
export HZDJAX_CACHE=/tmp/jaxcache-lib
rm -rf "$HZDJAX_CACHE" runs/lib-cold runs/lib-warm
for run in cold warm; do
  t0=$SECONDS
  timeout "$(left)" python3 -m hzdjax.cli sweep sweeps/digit_library.yaml --out "runs/lib-$run" \
    ${CHUNK:+--chunk "$CHUNK"} > "$OUT/lib-$run.log" 2>&1
  echo "exit $? sweep wall $((SECONDS - t0)) s" >> "$OUT/lib-$run.log"
  grep -v "^W1" "$OUT/lib-$run.log" | tail -n 22
  cp "runs/lib-$run/summary.csv" "$OUT/lib-$run-summary.csv" 2>/dev/null
done
python3 - "$OUT" <<'PY'
import csv, sys
out = sys.argv[1]
try:
    a, b = ([r for r in csv.DictReader(open(f"{out}/lib-{k}-summary.csv"))] for k in ("cold", "warm"))
except OSError as e:
    sys.exit(print(f"no comparison: {e}"))
same = sum(x["status"] == y["status"] and x["iterations"] == y["iterations"] for x, y in zip(a, b))
rel = max(abs(float(x["cost"]) - float(y["cost"])) / abs(float(x["cost"])) for x, y in zip(a, b))
print(f"cold vs warm: {len(a)} / {len(b)} gaits; status and iterations equal on {same}; "
      f"costs within {rel:.1e} relative")
PY
