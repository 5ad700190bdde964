# The blocked LU (hzdjax.solver.lu, IpmOptions.lu = "blocked") against LAPACK's on one
# machine, in one call (carry .whl and .ipopt): (1) the kernels alone, batch 121, n 412
# (bench_linalg --blocked: the LU, its block substitution for the couplings' 438 columns,
# each's compile time), with XLA's own flags and with XLA_FLAGS=$LU_XLA_FLAGS (default
# --xla_gpu_enable_triton_gemm=false: a guess at the blocked LU's slow compile at panel 32;
# on an H100, 2026-12-25, it did not help: 27.6 against 29.3 s), and XLA's trace of the
# panel-32 compile (gpu/lu_compile_trace.py: 170 LLVM modules compiled); then (2) the 11 x 11
# grid (bench_solve, tol 1e-4, repeat 1, no profile), LAPACK's first, then the blocked LU
# with the 16-process IPOPT pool (POOL=0: without), at the fastest kernel setting (panel,
# warps, flags) of those that compiled in under 15 s and beat cuBLAS's getrf (set in this
# copy's hzdjax/solver/lu.py; none did on 2026-12-25: then it stops), by gpu/ab.sh.
# JSON and logs to $OUT; BUDGET (s) bounds the call.
source benchmarks/gpu/env.sh || exit 1
use_ipopt || exit 1
flags=${LU_XLA_FLAGS:---xla_gpu_enable_triton_gemm=false}
kern() {  # NAME [XLA flags]
  XLA_FLAGS="${2:-}" timeout 150 python3 benchmarks/bench_linalg.py --batch 121 \
    --blocked ${SPECS:-32:8 64:16} --out "$OUT/linalg-$1.json" 2>&1 | grep -E "^batch"
}
kern default
kern flags "$flags"
# where the panel-32 LU's compile time goes (XLA's trace events, XLA's own flags)
timeout 150 python3 benchmarks/gpu/lu_compile_trace.py --spec 32:8 --top 30 \
  --out "$OUT/compile-trace.json" 2>&1 | tee "$OUT/compile-trace.log" | head -n 34
pick=$(python3 - "$OUT" <<'PY'
import json, sys
best = None  # the fastest kernel among those compiling in under 15 s and faster than
# LAPACK-style lu_factor (cuBLAS's getrf) under the same flags: (ms, spec, flags)
for name in ("default", "flags"):
    try:
        ms = json.load(open(f"{sys.argv[1]}/linalg-{name}.json"))["ms"]["121"]
    except (OSError, KeyError, ValueError):
        continue
    for k, c in ms.items():
        spec = k.split("_")[2] if k.startswith("lu_blocked_") else None
        t = ms.get(f"lu_blocked_{spec}")
        if k.endswith("_compile_s") and c < 15 and t is not None and t < ms["lu_factor"]:
            best = min(best or (1e9,), (t, spec, name))
print(f"{best[1]} {best[2]}" if best else "none")
PY
)
echo "blocked setting for the solve (PANEL:WARPS flags): $pick"
[ "$pick" = none ] && { echo "no blocked setting compiles in 15 s and beats cuBLAS: stop"; exit 0; }
spec=${pick% *}
new_flags=""; [ "${pick#* }" = flags ] && new_flags="$flags"
sed -i "s/^PANEL = .*/PANEL = ${spec%%:*}/; s/^WARPS = .*/WARPS = ${spec##*:}/" hzdjax/solver/lu.py
grep -E "^(PANEL|WARPS) =" hzdjax/solver/lu.py
# the grid through gpu/ab.sh: "ref" this tree with LAPACK's LU, "new" with the blocked one
# (and the pool) under the picked flags (NEW_XLA_FLAGS: that run's alone); both forward
# (the blocked LU is the forward elimination's)
REF="" REF_ARGS="--lu lapack --elimination forward" NEW_ARGS="--lu blocked" ARGS="--no-profile" \
  NEW_XLA_FLAGS="$new_flags" REPEAT=1 POOL=${POOL:-1} BUDGET=$(left) bash benchmarks/gpu/ab.sh
