# bench_solve: the 11 x 11 Digit grid on the GPU against a 16-process IPOPT pool. cyipopt
# (a Python 3.12 wheel built against Debian 12's IPOPT 3.11.9) and its shared libraries travel
# in .ipopt/ (carry [".whl", ".ipopt"]: .ipopt/*.whl, .ipopt/lib.tar.xz of lib/: libipopt,
# MUMPS (sequential), SCOTCH, OpenBLAS (serial) as libblas/liblapack, gfortran, quadmath;
# xz-compressed so that both fit the 64 MiB a call carries).
source benchmarks/gpu/env.sh || exit 1
[ -f .ipopt/lib.tar.xz ] || { echo "solve.sh: no .ipopt/ (build it: bash benchmarks/gpu/ipopt_pack.sh)"; exit 1; }
use_ipopt || exit 1
python3 -c "import cyipopt; print('cyipopt', cyipopt.__version__)" || exit 1
# ONE=1: beside it (spare cores, no memory preallocated), the one-program driver's compile
# time, for the split driver's (bench_solve's default) to be compared with on the same
# machine (niced: the IPOPT pool keeps its 16 cores)
if [ -n "$ONE" ]; then
  XLA_PYTHON_CLIENT_PREALLOCATE=false HZDJAX_CACHE=/tmp/cc-one nice -n 19 timeout "$(left)" python3 \
    benchmarks/bench_solve.py --robot digit --tol 1e-4 --hessian-chunk 8 --compile-only \
    --one-program --out "$OUT/compile-one-program.json" > "$OUT/compile-one-program.log" 2>&1 &
fi
# --repeat: a second solve of the grid, with the tail batch's programs (compiled in the
# background during the first) ready
# TOL (default 1e-4) for both solvers; REF: a reference of the same grid and tolerance from
# bench_solve --ipopt-only (e.g. benchmarks/results/ipopt-ref-digit-11x11-tol1e-8.json, solved
# on a CPU), to compare our 121 solutions with IPOPT's on every point; INERTIA=inertia: our
# solver with IPOPT's inertia test (IpmOptions.inertia), which follows IPOPT's path
timeout "$(left)" python3 benchmarks/bench_solve.py --robot digit --tol "${TOL:-1e-4}" --max-iter 500 \
  --hessian-chunk 8 --repeat --ipopt-procs 16 --ipopt-points 16 --ipopt-deadline "${IPD:-230}" \
  ${REF:+--ipopt-ref "$REF"} ${INERTIA:+--inertia "$INERTIA"} --ipopt-from-ours --out "$OUT/bench_solve.json" 2>&1 \
  | tee "$OUT/bench_solve.log" | tail -n 60
wait
[ -n "$ONE" ] && tail -n 3 "$OUT/compile-one-program.log"
