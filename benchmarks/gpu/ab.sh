# A/B on the 11 x 11 Digit grid (bench_solve, tol 1e-4, --repeat REPEAT, default 2), one
# machine, each with a cold cache of its own: first "ref", this tree with the files named in
# REF (paths in the repository, default hzdjax/solver/ipm.py) replaced by ab/<basename>
# (untracked: `git show REV:PATH > ab/NAME`); then "new", this tree as it is, with the
# 16-process IPOPT pool if POOL=1. JSON and logs to $OUT; BUDGET (s) bounds the call.
source benchmarks/gpu/env.sh || exit 1
use_ipopt || exit 1
bench() {  # NAME DIR ARGS...: bench_solve from DIR (its hzdjax first on the path)
  local name=$1 dir=$2; shift 2
  (cd "$dir" && PYTHONPATH=/tmp/site:$dir timeout "$(left)" python3 benchmarks/bench_solve.py \
    --robot digit --tol 1e-4 --max-iter 500 --repeat "${REPEAT:-2}" --out "$OUT/$name.json" "$@" 2>&1) \
    | tee "$OUT/$name.log" | grep -E "^(repeat|first solve|waited|wall|compile_s|peak_device_mb|profile|speedup|iterations|status_counts)" 
}
rm -rf /tmp/ref && mkdir -p /tmp/ref && cp -r hzdjax benchmarks sweeps assets pyproject.toml /tmp/ref/
for f in ${REF:-hzdjax/solver/ipm.py}; do cp "ab/$(basename "$f")" "/tmp/ref/$f" || exit 1; done
HZDJAX_CACHE=/tmp/jaxcache-ref bench ref /tmp/ref
pool=(); [ "${POOL:-0}" = 1 ] && pool=(--ipopt-procs 16 --ipopt-points 16 --ipopt-deadline "${IPD:-150}")
HZDJAX_CACHE=/tmp/jaxcache-new bench new "$PWD" "${pool[@]}"
