# First call of a GPU session (2026-12-20 plan): the 11 x 11 library solved here by `hzdjax
# sweep` (cold compilation cache: the sweep's wall time is a figure), the whole-body QP at 1 kHz
# in a batch of 4096 standing robots with the GPU to itself (gpu/wbc_timing.sh), then the WBC
# validation of the library started in its own process session (it outlives the call while the
# machine stays warm; gpu/call2.sh waits for it), waited for with the time left.
source benchmarks/gpu/env.sh || exit 1
library
L=$(left); B=$(( L - 130 < 260 ? L - 130 : 260 ))
echo "QP timing budget $B s"
BUDGET=$B bash benchmarks/gpu/wbc_timing.sh 2>&1 | tee "$OUT/wbc_timing.log" | tail -n 25
export XLA_PYTHON_CLIENT_PREALLOCATE=false
start_wbc
BUDGET=$(left) bash benchmarks/gpu/wait.sh
