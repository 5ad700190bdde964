# Run-to-run reproducibility on the GPU machine (bench_repeat.py: the 11 x 11 Digit grid
# solved RUNS times, default 3, by the same programs, compared bit for bit), one process a
# mode: MODES (default "plain det"): det (HZDJAX_DETERMINISTIC=1, the default since
# 2026-12-24: the repeated gathers' derivatives by one-hot products), plain
# (HZDJAX_DETERMINISTIC=0: plain gathers, whose derivatives are atomic scatter-adds), xla
# (plain, with XLA_FLAGS=--xla_gpu_deterministic_ops=true: 5.7x slower on an H200,
# 2026-12-24), xproc (det across processes: one with an empty cache of its own saves its first
# run, a second reading that cache and a third with another empty cache compare with it:
# bench_repeat --save / --against); logs and JSON into $OUT.
source benchmarks/gpu/env.sh || exit 1
export XLA_PYTHON_CLIENT_PREALLOCATE=false
for mode in ${MODES:-plain det}; do
  case $mode in
    plain) envs=(HZDJAX_DETERMINISTIC=0) ;;
    det) envs=(HZDJAX_DETERMINISTIC=1) ;;
    xla) envs=(HZDJAX_DETERMINISTIC=0 XLA_FLAGS=--xla_gpu_deterministic_ops=true) ;;
    xproc)
      rm -rf /tmp/xproc-a /tmp/xproc-b; n=0
      for step in "a --runs 2 --save $OUT/xproc.npz" "a --runs 1 --against $OUT/xproc.npz" \
                  "b --runs 1 --against $OUT/xproc.npz"; do  # cache, then bench_repeat's flags
        set -- $step; c=$1; shift; n=$((n + 1))
        HZDJAX_DETERMINISTIC=1 HZDJAX_CACHE=/tmp/xproc-$c timeout "$(left)" python3 \
          benchmarks/bench_repeat.py "$@" --out "$OUT/repeat-xproc-$n$c.json" 2>&1 \
          | tee -a "$OUT/repeat-xproc.log" | grep "compiled in\|against\|^ *[0-9]" | tail -n 4
      done
      continue ;;
    *) echo "repeat.sh: MODES: unknown mode '$mode' (plain, det, xla, xproc)"; exit 2 ;;
  esac
  env "${envs[@]}" timeout "$(left)" python3 benchmarks/bench_repeat.py --runs "${RUNS:-3}" \
    --out "$OUT/repeat-$mode.json" 2>&1 | tee "$OUT/repeat-$mode.log" | grep -v "^  \|Delay kernel" | tail -n 8
  [ "$(left)" -gt 60 ] || break
done
