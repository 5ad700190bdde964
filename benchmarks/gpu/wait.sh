# Wait for the background WBC validation (validate.sh) until this call's budget; copy what exists.
BUDGET=${BUDGET:-585}
OUT=${OUT:-runs/gpu-out}
while ! grep -q "^exit" runs/wbc.log 2>/dev/null && [ $((BUDGET - SECONDS)) -gt 15 ]; do sleep 5; done
tail -n 40 runs/wbc.log
cp runs/wbc.log runs/df/validation*.csv "$OUT/" 2>/dev/null
nvidia-smi --query-gpu=memory.used --format=csv,noheader
