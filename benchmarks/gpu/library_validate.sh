# The 11 x 11 Digit library (runs/df: solved here by `hzdjax sweep` if not carried), then its
# two validations side by side on the GPU, neither preallocating GPU memory: the WBC one in
# its own process session (it outlives a time-limited call while the machine stays up:
# benchmarks/gpu/wait.sh in the next call waits for it), the PD one in this call; then
# waiting for the WBC one with the time left.
source benchmarks/gpu/env.sh || exit 1
library
export XLA_PYTHON_CLIENT_PREALLOCATE=false
start_wbc
timeout $(( $(left) - 20 )) python3 -m hzdjax.cli validate runs/df --steps 20 --controller pd 2>&1 \
  | tee "$OUT/validate_pd.log" | tail -n 15
cp runs/df/validation.csv runs/df/heatmap_pass_rate.png runs/df/heatmap_speed_error.png "$OUT/" 2>/dev/null
BUDGET=$(left) bash benchmarks/gpu/wait.sh
