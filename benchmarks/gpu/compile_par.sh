# The cold compile time of the 11 x 11 Digit chunk (121; bench_solve --compile-only, an empty
# compilation cache each) under IpmSolver compiler_options, one run after the other (a clean
# machine each): XLA's defaults; autotuning off (every program: the autotuner times its
# candidates on the one card, which concurrent compilations share); LLVM's parallel
# compilation of each program (PAR threads, default 4: the split driver's four programs
# compile side by side on the 16 cores); SETS: which (default: those three). Then, with
# LIB=1, the library queue of gpu/scale.sh (SKIPSOLVE, LIBSTREAM as set) in the time left.
# Two sets may run at once in two calls of this script (after env.sh has installed the
# wheels): the default's autotuning is then the only process on the card. VLOG=1: XLA's
# GPU compiler logs its phases' timers (HLO passes, LLVM, ptxas; TF_CPP_VMODULE) into each
# set's log, summed by phase at the end (where the compile time goes).
source benchmarks/gpu/env.sh || exit 1
if [ -n "$VLOG" ]; then
  export TF_CPP_MIN_LOG_LEVEL=0 TF_CPP_VMODULE=gpu_compiler=1,nvptx_compiler=1,compile_module_to_llvm_ir=1,nvptx_backend=1,gpu_backend_lib=1,ptx_compiler_helpers=1,subprocess_compilation=1
fi
run_set() {  # name [--xla-option NAME=VALUE ...]
  local name=$1; shift
  rm -rf "/tmp/cc-$name"
  HZDJAX_CACHE=/tmp/cc-$name timeout "$(left)" python3 benchmarks/bench_solve.py --robot digit \
    --tol 1e-4 --compile-only "$@" --out "$OUT/compile-$name.json" > "$OUT/compile-$name.log" 2>&1
  grep -h "compil\|Warning" "$OUT/compile-$name.log" | tail -n 6
}
for set in ${SETS:-default autotune0 par}; do  # each only with ~100 s of the budget left
  [ "$(left)" -lt 100 ] && break
  case $set in
    default) run_set default ;;
    autotune0) run_set autotune0 --xla-option xla_gpu_autotune_level=0 ;;
    par) run_set par --xla-option xla_gpu_force_compilation_parallelism=${PAR:-4} ;;
    par_llvm) run_set par_llvm --xla-option xla_gpu_force_compilation_parallelism=${PAR:-4} \
      --xla-option xla_gpu_enable_llvm_module_compilation_parallelism=true ;;
  esac
done
python3 - "$OUT" <<'PY'
import json, sys, pathlib
for f in sorted(pathlib.Path(sys.argv[1]).glob("compile-*.json")):
    r = json.loads(f.read_text())
    ct = {k: round(v, 1) for k, v in r["compile_times"].items() if isinstance(v, float)}
    print(f"{f.stem:20s} {r['device']}  options {r.get('xla_options')}  {ct}")
PY
if [ -n "$VLOG" ]; then  # XLA's timer lines ("<label> time: 1.23 s (cumulative ...)"), by label
  python3 - "$OUT" <<'PY'
import re, sys, pathlib, collections
unit = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0}
pat = re.compile(r"\] (.*?) time: ([0-9.]+) ?(us|ms|s|min)\b")
for f in sorted(pathlib.Path(sys.argv[1]).glob("compile-*.log")):
    tot, cnt = collections.Counter(), collections.Counter()
    for line in f.read_text(errors="replace").splitlines():
        m = pat.search(line)
        if m:
            key = re.sub(r" for \S+| \S*jit_\S*", "", m.group(1))[:80]
            tot[key] += float(m.group(2)) * unit[m.group(3)]
            cnt[key] += 1
    print(f"== {f.name}: {sum(cnt.values())} timer lines")
    for k, v in tot.most_common(15):
        print(f"{v:9.2f} s {cnt[k]:5d} x  {k}")
PY
  gzip -f "$OUT"/compile-*.log
fi
if [ -n "$LIB" ]; then BUDGET=$(( $(left) - 10 )) bash benchmarks/gpu/scale.sh; fi
