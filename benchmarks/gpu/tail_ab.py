"""The tail compaction's batch, A/B on one solver: the Digit grid (11 x 11, one batch)
solved warm with each tail batch T of --tails (0: no compaction), every T's programs
compiled beforehand side by side (so no solve waits for them), each T solved --reps times
in turn; prints a table (wall s, when the tail started: iteration and points) and writes
JSON. The solutions must be the same to rounding: the objectives' largest relative
difference from the first T's is printed too.

    python benchmarks/gpu/tail_ab.py --tails 16 32 64 0 --reps 2 --out F.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/: bench_solve

import bench_solve  # noqa: E402

from hzdjax.collocation import generic_guess_batch  # noqa: E402
from hzdjax.solver import ipm  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench_solve.grid_arguments(ap)
    ap.add_argument("--tails", type=int, nargs="+", default=[16, 32, 64, 0])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    prob, P = bench_solve.grid_problem(a)
    B = len(P)
    o = ipm.IpmOptions(tol=1e-4, max_iter=500)
    solver = ipm.IpmSolver(prob.nlp, P[0], o)
    Z0 = generic_guess_batch(prob, P)
    Zj, Pj = jnp.asarray(Z0), jnp.asarray(P)
    t0 = time.perf_counter()
    futs = {T: solver._tail_programs(o, Zj[:T], Pj[:T], B) for T in a.tails if 0 < T < B}
    solver._split_programs(o, Zj, Pj)
    times = {T: f.result()[1] for T, f in futs.items()}
    print(f"{jax.devices()[0].device_kind}, jax {jax.__version__}, batch {B}: every "
          f"program compiled in {time.perf_counter() - t0:.1f} s", flush=True)  # fmt: skip
    rows, ref = [], None
    for r in range(a.reps):
        for T in a.tails:
            solver.tail = T
            t = time.perf_counter()
            sols = solver.solve_batch(Z0, P)
            wall = time.perf_counter() - t
            f = np.array([s.objective for s in sols])
            diff = float(np.max(np.abs(f - (f if ref is None else ref)) / np.abs(f)))
            ref = f if ref is None else ref
            rows.append({"tail": T, "rep": r, "wall_s": wall, "tail_started": solver.last_tail,
                         "converged": sum(s.status.word == "converged" for s in sols),
                         "max_iterations": max(s.iterations for s in sols),
                         "objective_rel_diff": diff})  # fmt: skip
            print(f"tail {T:>3}  rep {r}  {wall:6.2f} s  tail started {solver.last_tail}  "
                  f"converged {rows[-1]['converged']}  max it {rows[-1]['max_iterations']}  "
                  f"obj diff {rows[-1]['objective_rel_diff']:.1e}", flush=True)  # fmt: skip
    print(f"\n{'tail':>5} {'median wall s':>14}")
    for T in a.tails:
        print(f"{T:>5} {np.median([x['wall_s'] for x in rows if x['tail'] == T]):>14.2f}")
    if a.out:
        Path(a.out).write_text(json.dumps({
            "device": jax.devices()[0].device_kind, "jax": jax.__version__, "batch": B,
            "elimination": o.stage_elimination(), "tail_compile": times, "rows": rows,
        }, indent=1, default=str))  # fmt: skip
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
