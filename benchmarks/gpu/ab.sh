# A/B on the 11 x 11 Digit grid (bench_solve, tol 1e-4, --repeat REPEAT, default 2), one
# machine, each with a cold cache of its own: first "ref", this tree with the files named in
# REF (paths in the repository, default hzdjax/solver/ipm.py) replaced by ab/<basename>
# (untracked: `git show REV:PATH > ab/NAME`); then "new", this tree as it is, with the
# 16-process IPOPT pool if POOL=1; then, if ALT names files, "alt": this tree with those
# replaced by ab/alt/<basename> (a variant of the new code, e.g. another kkt.py). JSON and
# logs to $OUT; ARGS: more bench_solve arguments for every run (e.g. --no-profile: the
# profile's own programs take tens of seconds to compile a run), REF_ARGS, NEW_ARGS and
# ALT_ARGS for one run each (e.g. REF="" REF_ARGS="--lu lapack": this tree as it is, another
# option), NEW_XLA_FLAGS the "new" run's XLA_FLAGS alone; BUDGET (s) bounds the call.
source benchmarks/gpu/env.sh || exit 1
use_ipopt || exit 1
bench() {  # NAME DIR ARGS...: bench_solve from DIR (its hzdjax first on the path)
  local name=$1 dir=$2; shift 2
  (cd "$dir" && PYTHONPATH=/tmp/site:$dir timeout "$(left)" python3 benchmarks/bench_solve.py \
    --robot digit --tol 1e-4 --max-iter 500 --repeat "${REPEAT:-2}" --out "$OUT/$name.json" \
    ${ARGS:-} "$@" 2>&1) \
    | tee "$OUT/$name.log" | grep -E "^(repeat|first solve|waited|wall|compile_s|peak_device_mb|profile|speedup|iterations|status_counts)" 
}
tree() {  # DIR SRC FILES...: a copy of this tree in DIR, FILES replaced by SRC/<basename>
  local dir=$1 src=$2; shift 2
  rm -rf "$dir" && mkdir -p "$dir" && cp -r hzdjax benchmarks sweeps assets pyproject.toml "$dir/"
  for f in "$@"; do cp "$src/$(basename "$f")" "$dir/$f" || return 1; done
}
tree /tmp/ref ab ${REF-hzdjax/solver/ipm.py} || exit 1
if [ -n "${ALT:-}" ]; then tree /tmp/alt ab/alt $ALT || exit 1; fi
HZDJAX_CACHE=/tmp/jaxcache-ref bench ref /tmp/ref ${REF_ARGS:-}
pool=(); [ "${POOL:-0}" = 1 ] && pool=(--ipopt-procs 16 --ipopt-points 16 --ipopt-deadline "${IPD:-150}")
XLA_FLAGS=${NEW_XLA_FLAGS-${XLA_FLAGS:-}} HZDJAX_CACHE=/tmp/jaxcache-new bench new "$PWD" "${pool[@]}" ${NEW_ARGS:-}
if [ -n "${ALT:-}" ]; then HZDJAX_CACHE=/tmp/jaxcache-alt bench alt /tmp/alt ${ALT_ARGS:-}; fi
