"""Run-to-run reproducibility of the batched JAX solver: one grid solved several times by the
same compiled programs, every solution compared bit for bit with the first run's.

    python benchmarks/bench_repeat.py [--robot digit] [--steps 0.15 0.45 11]
        [--speeds 0.3 1.0 11] [--runs 3] [--tol 1e-4] [--hessian-chunk 24]
        [--save RUN.npz] [--against RUN.npz]
        [--out benchmarks/results/repeat-<robot>-<platform>.json]

Prints a table and writes JSON: per run the wall time, the largest and summed iteration
counts, and against the first run the points whose primal solution is bitwise equal, whose
iteration count is equal, and the largest relative objective difference. What it measures is
the mode it runs in, stated in the output: ``HZDJAX_DETERMINISTIC`` (on by default: the
dynamics' gathers with repeated indices differentiated through one-hot products,
:func:`hzdjax.model.spatial.take`; ``0``: plain gathers) and ``XLA_FLAGS``
(``--xla_gpu_deterministic_ops=true``: XLA's own deterministic scatters), so compare modes by
running it once in each (``benchmarks/gpu/repeat.sh``). The tail compaction is
off: every iteration of every run is the chunk's own program. Across processes: ``--save``
writes the first run's solutions (primal z, iterations, objectives) to an .npz, and a later
process given it by ``--against`` compares each of its own runs with it too (for instance
with the same persistent compilation cache, or with an empty one).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_solve import HESSIAN_CHUNK, REPO, _run_info, _write_json, grid  # noqa: E402

import hzdjax  # noqa: E402
from hzdjax.collocation import GaitConfig, GaitProblem, generic_guess_batch  # noqa: E402
from hzdjax.model.spatial import deterministic  # noqa: E402
from hzdjax.solver import ipm  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="digit")
    ap.add_argument("--steps", type=float, nargs=3, default=[0.15, 0.45, 11])
    ap.add_argument("--speeds", type=float, nargs=3, default=[0.3, 1.0, 11])
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--hessian-chunk", type=int, default=HESSIAN_CHUNK,
                    help=f"as bench_solve.py's (default {HESSIAN_CHUNK})")  # fmt: skip
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--save", metavar="NPZ", help="write the first run's solutions here")
    ap.add_argument("--against", metavar="NPZ", help="compare every run with a saved run")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.runs < (1 if args.against else 2):
        ap.error(f"--runs: at least 2 to compare (1 with --against), got {args.runs}")
    saved = _load_saved(ap, args.against) if args.against else None
    jax.config.update("jax_enable_x64", True)
    hzdjax.enable_compilation_cache()
    robot = hzdjax.load_robot(args.robot)
    prob = GaitProblem(robot, GaitConfig(n_intervals=args.intervals,
                                         hessian_chunk=args.hessian_chunk))  # fmt: skip
    pts, P = grid(args, prob)
    Z0 = np.asarray(generic_guess_batch(prob, P))
    if saved is not None and saved[2].shape != Z0.shape:
        ap.error(f"--against {args.against}: z: shape {saved[2].shape}, this grid's {Z0.shape}")
    o = ipm.IpmOptions(tol=args.tol, max_iter=args.max_iter)
    solver = ipm.IpmSolver(prob.nlp, P[0], o, tail=0)
    t = time.perf_counter()
    solver.compile(Z0, P)
    t_compile = time.perf_counter() - t
    mode = {"HZDJAX_DETERMINISTIC": deterministic(), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    print(f"{args.robot}: {len(pts)} points, compiled in {t_compile:.1f} s; mode {mode}",
          flush=True)  # fmt: skip
    runs, first = [], None
    for r in range(args.runs):
        t = time.perf_counter()
        sols = solver.solve_batch(Z0, P)
        wall = time.perf_counter() - t
        it = np.array([s.iterations for s in sols])
        obj = np.array([s.objective for s in sols])
        z = np.stack([np.asarray(s.z) for s in sols])
        row = {"run": r, "wall_s": wall, "max_iterations": int(it.max()),
               "sum_iterations": int(it.sum()), "s_per_iteration": wall / max(int(it.max()), 1),
               "converged": sum(s.status.word == "converged" for s in sols)}  # fmt: skip
        if saved is not None:
            row["vs_saved"] = _compare(saved, it, obj, z)
        if first is None:
            first = (it, obj, z)
            if args.save:
                _save(Path(args.save), it, obj, z)
        else:
            row.update(_compare(first, it, obj, z))
        runs.append(row)
    B = len(pts)
    print(f"{'run':>4} {'wall s':>8} {'max it':>7} {'sum it':>7} {'s / it':>7} "
          f"{'z bitwise':>10} {'its equal':>10} {'max rel obj diff':>17}")  # fmt: skip
    for row in runs:
        cmp = (
            ""
            if row["run"] == 0
            else (
                f"{row['z_bitwise_equal']:>6} / {B:<3}{row['iterations_equal']:>6} / {B:<3} "
                f"{row['objective_max_rel_diff']:>17.1e}"
            )
        )
        print(f"{row['run']:>4} {row['wall_s']:>8.2f} {row['max_iterations']:>7} "
              f"{row['sum_iterations']:>7} {row['s_per_iteration']:>7.3f} {cmp}")  # fmt: skip
    for row in runs if saved is not None else ():
        c = row["vs_saved"]
        print(f"run {row['run']} against {args.against}: z bitwise {c['z_bitwise_equal']} / {B}, "
              f"iterations equal {c['iterations_equal']} / {B}, max relative objective "
              f"difference {c['objective_max_rel_diff']:.1e}")  # fmt: skip
    dev = jax.devices()[0]
    res = {"robot": robot.name, "points": B, "targets": [list(map(float, p)) for p in pts],
           "device": str(dev.device_kind), "platform": dev.platform, "mode": mode,
           "tol": args.tol, "compile_s": t_compile, "runs": runs,
           "repeatable": all(r.get("z_bitwise_equal", B) == B for r in runs),
           "against": args.against, "saved": args.save,
           **_run_info()}  # fmt: skip
    out = Path(args.out or REPO / f"benchmarks/results/repeat-{robot.name}-{dev.platform}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    _write_json(out, res)
    print(f"bitwise repeatable: {res['repeatable']}; wrote {out}")
    return 0


def _compare(ref, it, obj, z) -> dict:
    """This run's (it, obj, z) against a reference run's: points bitwise equal (z), with
    equal iteration counts, and the largest relative objective difference."""
    rit, robj, rz = ref
    return {"z_bitwise_equal": int(np.sum(np.all(z == rz, axis=1))),
            "iterations_equal": int(np.sum(it == rit)),
            "objective_max_rel_diff": float(
                np.max(np.abs(obj - robj) / np.maximum(np.abs(robj), 1e-300)))}  # fmt: skip


def _save(path: Path, it, obj, z) -> None:
    """The run's solutions to ``path`` whole or not at all (a temporary file, then renamed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, iterations=it, objective=obj, z=z)
    tmp.replace(path)


def _load_saved(ap, path: str):
    try:
        with np.load(path) as f:
            return f["iterations"], f["objective"], f["z"]
    except (OSError, KeyError, ValueError) as e:
        ap.error(f"--against {path}: not a run saved by --save ({e})")


if __name__ == "__main__":
    sys.exit(main())
