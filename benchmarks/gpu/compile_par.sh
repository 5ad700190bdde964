# The cold compile time of the 11 x 11 Digit chunk (121; bench_solve --compile-only, an empty
# compilation cache each) under IpmSolver compiler_options, one run after the other (a clean
# machine each): XLA's defaults; autotuning off (every program: the autotuner times its
# candidates on the one card, which concurrent compilations share); LLVM's parallel
# compilation of each program (PAR threads, default 4: the split driver's four programs
# compile side by side on the 16 cores); SETS: which (default: those three). Then, with
# LIB=1, the library queue of gpu/scale.sh (SKIPSOLVE, LIBSTREAM as set) in the time left.
# Two sets may run at once in two calls of this script (after env.sh has installed the
# wheels): the default's autotuning is then the only process on the card.
source benchmarks/gpu/env.sh || exit 1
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
if [ -n "$LIB" ]; then BUDGET=$(( $(left) - 10 )) bash benchmarks/gpu/scale.sh; fi
