# bench_solve: the 11 x 11 Digit grid on the GPU against a 16-process IPOPT pool. cyipopt
# (a Python 3.12 wheel built against the system IPOPT) and its shared libraries travel in
# .ipopt/ (.ipopt/*.whl, .ipopt/lib/: libipopt, MUMPS, SCOTCH, LAPACK, BLAS, gfortran, quadmath).
source benchmarks/gpu/env.sh || exit 1
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .ipopt/*.whl || exit 1
export LD_LIBRARY_PATH=$PWD/.ipopt/lib:$LD_LIBRARY_PATH
python3 -c "import cyipopt; print('cyipopt', cyipopt.__version__)" || exit 1
timeout "$(left)" python3 benchmarks/bench_solve.py --robot digit --tol 1e-4 --max-iter 500 \
  --hessian-chunk 8 --ipopt-procs 16 --ipopt-points 16 --ipopt-deadline "${IPD:-230}" \
  --ipopt-from-ours --out "$OUT/bench_solve.json" 2>&1 | tee "$OUT/bench_solve.log" | tail -n 60
