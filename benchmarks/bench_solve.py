"""A grid of gaits solved at once by the batched JAX interior-point solver (GPU or CPU),
optionally against IPOPT on the same NLPs in a pool of CPU processes.

    python benchmarks/bench_solve.py [--robot digit] [--steps 0.15 0.45 11]
        [--speeds 0.3 1.0 11] [--intervals 10] [--chunk 121] [--max-iter 500]
        [--hessian-chunk 24] [--inertia curvature|inertia] [--tail T] [--ipopt-procs 16]
        [--ipopt-points 16] [--ipopt-deadline S]
        [--ipopt-from-ours] [--progress K] [--compile-only] [--one-program]
        [--ipopt-only [--ipopt-resume] | --ipopt-ref REF.json]
        [--out benchmarks/results/solve-<robot>.json]

Prints a table and writes JSON: wall time with and without compilation, gaits per second,
status counts, iterations, peak device memory per gait (jax memory_stats, where the backend
reports it), the per-iteration profile (derivative blocks vs KKT factorisation vs line-search
evaluations, timed as separate batched kernels at a start point), and, with --ipopt-procs,
IPOPT's time per gait on the same NLPs (one process per core; --ipopt-points of them) and
its objective, so that the agreement can be checked where both converged; with
--ipopt-from-ours each process also starts IPOPT at our solution of its point (primal and dual)
and reports where that converges: on a non-convex NLP the two solvers' paths from the same
guess can end in different local optima, and this says whether IPOPT finds ours optimal. The IPOPT
callbacks are compiled once, by a CPU process started before the IPM stage, into the
persistent cache that the pool's workers then read; the JSON is written after the IPM stage
and again as each IPOPT point finishes, so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import multiprocessing as mp
import os
import platform
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import hzdjax
from hzdjax.collocation import GaitConfig, GaitProblem, generic_guess_batch
from hzdjax.model import spatial
from hzdjax.solver import ipm, kkt

REPO = Path(__file__).resolve().parent.parent
HESSIAN_CHUNK = 24  # the Digit sweeps' value (sweeps/digit_*.yaml): faster on a GPU than 16


def grid(args, prob):
    L = np.linspace(*args.steps[:2], int(args.steps[2]))
    V = np.linspace(*args.speeds[:2], int(args.speeds[2]))
    pts = [(a, b) for a in L for b in V]
    return pts, np.stack([np.asarray(prob.targets(a, b)) for a, b in pts])


def grid_arguments(ap) -> None:
    """The Digit grid's arguments of the GPU scripts beside bench_solve (gpu/iter_trace.py,
    gpu/tail_ab.py): --steps, --speeds, --hessian-chunk, as bench_solve's."""
    ap.add_argument("--steps", type=float, nargs=3, default=[0.15, 0.45, 11])
    ap.add_argument("--speeds", type=float, nargs=3, default=[0.3, 1.0, 11])
    ap.add_argument("--hessian-chunk", type=int, default=HESSIAN_CHUNK)


def grid_problem(args):
    """(the Digit gait problem, N = 10, args.hessian_chunk; the grid's targets P) of
    :func:`grid_arguments`' arguments, float64 on."""
    jax.config.update("jax_enable_x64", True)
    prob = GaitProblem(hzdjax.load_robot("digit"),
                       GaitConfig(n_intervals=10, hessian_chunk=args.hessian_chunk))  # fmt: skip
    return prob, grid(args, prob)[1]


def _run_info() -> dict:
    """Versions, XLA flags, the gathers' mode and date: the part of every result that says
    where and how it ran."""
    return {"versions": {"jax": jax.__version__, "python": platform.python_version()},
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "deterministic": spatial.deterministic(),  # HZDJAX_DETERMINISTIC
            "date": datetime.datetime.now().isoformat(timespec="seconds")}  # fmt: skip


def _timeit(f, *a, reps=3):
    jax.block_until_ready(f(*a))
    t = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f(*a))
    return (time.perf_counter() - t) / reps


def _print_program_memory(pm: dict, chunk: int) -> None:
    """The split programs' buffers (XLA's memory analysis) of the chunk's batch, MB a gait:
    the states (start's output), the derivative blocks (the pre programs' outputs), the
    largest temporaries, and their sum, the live set of an iteration to a first
    approximation (the allocator's peak may add fragmentation and workspaces)."""
    mine = {k.split("/", 1)[1]: v for k, v in pm.items() if k.split("/", 1)[0] == str(chunk)}
    if not mine:
        return
    mb = lambda b: b / 1e6 / chunk  # noqa: E731
    states = mine.get("start", {}).get("output", 0)
    blocks = sum(v["output"] for k, v in mine.items() if k.startswith("pre"))
    temp = max(v["temp"] for v in mine.values())
    which = max(mine, key=lambda k: mine[k]["temp"])
    print(f"program buffers (MB a gait, batch {chunk}): states {mb(states):.1f}, derivative "
          f"blocks {mb(blocks):.1f}, largest temporaries {mb(temp):.1f} ({which}); sum "
          f"{mb(states + blocks + temp):.1f}", flush=True)  # fmt: skip


def profile(prob, Z0, P, chunk, lu: str = "lapack", elimination: str = "forward"):
    """Per-iteration kernels on one chunk, each batched: blocks (with Hessian, in the form
    the solver takes them: the stage Hessian in parts where the NLP gives them), assembly +
    factorisation (the pivots' LU ``lu`` and the ``elimination``, as the solver's), one KKT
    solve, one constraint evaluation."""
    nlp = prob.nlp
    Z, Pp = jnp.asarray(Z0[:chunk]), jnp.asarray(P[:chunk])
    Y = jnp.zeros((Z.shape[0], nlp.m))
    blocks = jax.jit(jax.vmap(lambda z, y, p: nlp.stage_blocks(z, y, 1.0, p, hessian=True,
                                                               compact=True)))  # fmt: skip
    blk = blocks(Z, Y, Pp)
    one_n, one_m = jnp.ones(nlp.n), jnp.full(nlp.m, 1e-2)
    fac = jax.jit(
        jax.vmap(lambda b: kkt.factor(nlp, b, one_n, one_m, lu=lu, elimination=elimination))
    )
    F = fac(blk)
    sol = jax.jit(jax.vmap(lambda b, f: kkt.solve(nlp, b, f, jnp.ones(nlp.n + nlp.m))))
    ev = jax.jit(jax.vmap(nlp.evaluate))
    return {
        "blocks_ms": 1e3 * _timeit(blocks, Z, Y, Pp),
        "factor_ms": 1e3 * _timeit(fac, blk),
        "kkt_solve_ms": 1e3 * _timeit(sol, blk, F),
        "evaluate_ms": 1e3 * _timeit(ev, Z, Pp),
        "batch": int(Z.shape[0]),
    }


def _ipopt_summary(args, sols, got: dict, wall: float, n_jobs: int, running=None) -> dict:
    """The pool's figures from the points finished so far (``got``: point -> result; the
    from-the-guess fields, ``from_ours`` for the warm start, either may be missing yet).
    ``running`` (point -> seconds its solve from the guess has run, for the points not
    finished at the deadline) gives the censored bound: the mean time a gait is at least the
    mean over the finished times and the unfinished ones' times so far, so the pool's rate is
    at most procs / that mean and our speedup over it at least ours / that rate."""
    ours = sols is not None  # None: --ipopt-only
    warm = {str(i): abs(sols[i].objective - r["from_ours"]["objective"])
            / max(abs(sols[i].objective), 1e-12)
            for i, r in got.items()
            if ours and "from_ours" in r and r["from_ours"]["status"] == "converged"}  # fmt: skip
    n_ours = sum("from_ours" in r for r in got.values())
    got = {i: r for i, r in got.items() if "status" in r}  # from the guess
    rel = _objective_rel_diffs(sols, got) if ours else {}
    per_gait = float(np.mean([r["solve_time_s"] for r in got.values()])) if got else np.nan
    times = [r["solve_time_s"] for r in got.values()] + list((running or {}).values())
    bound = float(np.mean(times)) if times else np.nan
    from hzdjax.solver.ipopt import IpoptOptions

    return {
        "procs": args.ipopt_procs, "points": sorted(got), "points_asked": n_jobs,
        "perturb_always_cd": IpoptOptions().perturb_always_cd,  # the pool's (default) setting
        "results": {str(i): got[i] for i in sorted(got)},
        "pool_wall_s": wall, "mean_solve_s_per_gait": per_gait,
        "pool_gaits_per_s_estimate": args.ipopt_procs / per_gait,
        "unfinished_running_s": {str(i): t for i, t in sorted((running or {}).items())},
        "mean_solve_s_lower_bound": bound,
        "pool_gaits_per_s_upper_bound": args.ipopt_procs / bound,
        "status_agree": float(np.mean([r["status"] == sols[i].status.word
                                       for i, r in got.items()])) if got and ours else None,
        "objective_rel_diff": rel,
        "objective_rel_diff_max": max(rel.values()) if rel else None,
        "from_ours_run": n_ours, "from_ours_converged": len(warm),
        "from_ours_objective_rel_diff": warm,
        "from_ours_objective_rel_diff_max": max(warm.values()) if warm else None,
    }  # fmt: skip


@contextlib.contextmanager
def _cpu_env():
    """The IPOPT processes' environment (they inherit it at spawn): one CPU core each, no GPU."""
    env = dict(os.environ)
    os.environ["JAX_PLATFORMS"] = "cpu"
    os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false"
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(env)


def _ipopt_solver(job):
    """A pool process's IPOPT solver for ``job``, its programs read from (or written to) the
    persistent compilation cache."""
    robot, intervals, z0, p, max_iter, tol, cvt = job
    import hzdjax as hz
    from hzdjax.solver.ipopt import IpoptOptions, IpoptSolver

    hz.enable_compilation_cache()
    prob = GaitProblem(hz.load_robot(robot), GaitConfig(n_intervals=intervals))
    opts = IpoptOptions(max_iter=max_iter, tol=tol, constr_viol_tol=cvt)
    return IpoptSolver(prob.nlp, p, opts), z0, p


def _ipopt_warm(job):
    """Compile the IPOPT callbacks once, into the persistent cache the pool's workers read."""
    s, z0, p = _ipopt_solver(job)
    s.warmup(z0, p)


def _ipopt_worker(item):
    """One pool item: IPOPT on grid point ``point`` from the generic guess (``ours`` None)
    or warm-started at our solution ``ours`` (z, y: is our point optimal for the reference?)."""
    point, job, ours, started = item
    s, z0, p = _ipopt_solver(job)
    t0 = time.perf_counter()
    s.warmup(z0, p)
    t_c = time.perf_counter() - t0
    if ours is not None:
        w = s.solve(ours[0], p, y0=ours[1])
        return point, {"from_ours": {"status": w.status.word, "iterations": w.iterations,
                                     "objective": w.objective, "max_violation": w.max_violation,
                                     "solve_time_s": w.solve_time}}  # fmt: skip
    (Path(started) / str(point)).write_text(repr(time.time()))  # the censored bound's clock
    sol = s.solve(z0, p)
    return point, {"status": sol.status.word, "iterations": sol.iterations,
                   "objective": sol.objective, "max_violation": sol.max_violation,
                   "solve_time_s": sol.solve_time, "compile_s": t_c,
                   "_z": np.asarray(sol.z)}  # fmt: skip


def _objective_rel_diffs(sols, results: dict) -> dict:
    """str(point) -> |ours - IPOPT's| / |IPOPT's| objective where both converged."""
    return {str(i): abs(sols[int(i)].objective - r["objective"]) / max(abs(r["objective"]), 1e-12)
            for i, r in results.items()
            if r["status"] == "converged" and sols[int(i)].status.word == "converged"}  # fmt: skip


REF_KEYS = ("robot", "intervals", "tol", "constr_viol_tol", "max_iter")


def load_reference(path, settings: dict, targets) -> dict:
    """A reference written by ``--ipopt-only``, checked against this run's settings and grid
    before anything is solved (SystemExit with the file and the field otherwise)."""
    try:
        ref = json.loads(Path(path).read_text())
        got = ref["settings"], ref["targets"], ref["ipopt"]["results"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        msg = f"bench_solve: --ipopt-ref {path}: not a reference of --ipopt-only ({e})"
        raise SystemExit(msg) from None
    for k in REF_KEYS:
        if got[0].get(k) != settings[k]:
            raise SystemExit(f"bench_solve: --ipopt-ref {path}: {k} is {got[0].get(k)!r} "
                             f"there, {settings[k]!r} here")  # fmt: skip
    if np.shape(got[1]) != np.shape(targets) or not np.allclose(got[1], targets):
        raise SystemExit(f"bench_solve: --ipopt-ref {path}: another grid (targets differ)")
    return ref


def reference_agreement(ref: dict, path, sols, points=None) -> dict:
    """Our solutions against a reference written by ``--ipopt-only`` (IPOPT from the same
    generic guesses on the same grid and tolerances, solved earlier, e.g. on a CPU): status
    agreement, and the objectives' relative differences where both converged. ``points``:
    the grid points ``sols`` are of (default: all, in order); the reference's others are
    left out."""
    points = range(len(sols)) if points is None else points
    sols = dict(zip(map(int, points), sols, strict=True))  # grid point -> our solution
    got = {i: r for i, r in ref["ipopt"]["results"].items() if int(i) in sols}
    rel = _objective_rel_diffs(sols, got)
    ref_conv = [i for i, r in got.items() if r["status"] == "converged"]
    ours_on_those = sum(sols[int(i)].status.word == "converged" for i in ref_conv)
    far = {i: d for i, d in rel.items() if d > 1e-6}
    return {
        "file": str(path), "points": len(got),
        "status_agree": float(np.mean([r["status"] == sols[int(i)].status.word
                                       for i, r in got.items()])),
        "reference_converged": len(ref_conv),
        "ours_converged_where_reference_did": ours_on_those,
        "objective_within_1e-6": sum(d <= 1e-6 for d in rel.values()),
        "objective_compared": len(rel),
        "objective_rel_diff_max": max(rel.values()) if rel else None,
        "objective_rel_diff_median": float(np.median(list(rel.values()))) if rel else None,
        "beyond_1e-6": {i: {"ours": sols[int(i)].objective, "ipopt": got[i]["objective"],
                            "rel": d} for i, d in sorted(far.items(), key=lambda t: int(t[0]))},
        "reference_cpu": ref.get("cpu"), "reference_date": ref.get("date"),
    }  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="digit")
    ap.add_argument("--steps", type=float, nargs=3, default=[0.15, 0.45, 11])
    ap.add_argument("--speeds", type=float, nargs=3, default=[0.3, 1.0, 11])
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--hessian-chunk", type=int, default=HESSIAN_CHUNK,
                    help="tangents per group of the node Hessians (0: all at once; default "
                    f"{HESSIAN_CHUNK}, the Digit sweeps' value, faster on a GPU than "
                    f"GaitConfig's {GaitConfig.hessian_chunk})")  # fmt: skip
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--tol", type=float, default=1e-8, help="optimality tolerance")
    ap.add_argument("--constr-viol-tol", type=float, default=1e-8)
    ap.add_argument("--inertia", choices=["curvature", "inertia"], default="curvature",
                    help="our solver's Newton-matrix test (IpmOptions.inertia)")  # fmt: skip
    ap.add_argument("--lu", choices=kkt.LU_METHODS, default="lapack",
                    help="the stage pivots' LU (IpmOptions.lu)")  # fmt: skip
    ap.add_argument("--tail", type=int, default=None, metavar="T",
                    help="the tail compaction's batch (IpmSolver's tail: 0 off; default: "
                    "IpmSolver.tail_size's)")  # fmt: skip
    ap.add_argument("--elimination", choices=("auto", *kkt.ELIMINATIONS), default="auto",
                    help="the stage chain's elimination (IpmOptions.elimination; auto: "
                         "two_ended on a GPU, forward on a CPU)")  # fmt: skip
    ap.add_argument("--ipopt-procs", type=int, default=0)
    ap.add_argument("--ipopt-points", type=int, default=16)
    ap.add_argument(
        "--ipopt-from-ours",
        action="store_true",
        help="also start IPOPT at each of our solutions (is it optimal there too?)",
    )
    ap.add_argument(
        "--ipopt-deadline",
        type=float,
        default=0.0,
        metavar="S",
        help="stop waiting for the IPOPT pool after S s (0: no limit)",
    )
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--repeat", type=int, nargs="?", const=1, default=0, metavar="N",
                    help="time N (default 1) more, warm solves after the first (every program "
                    "compiled: the tail batch's waited for first); the last is the warm "
                    "figure")  # fmt: skip
    ap.add_argument("--stream", action="store_true",
                    help="with --chunk below the grid's size: one batch of --chunk slots, each "
                         "taking the next point as its own stops (IpmSolver.solve_stream), "
                         "instead of chunk after chunk")  # fmt: skip
    ap.add_argument(
        "--progress",
        type=int,
        default=0,
        metavar="K",
        help="run K iterations at a time and print the batch's progress",
    )
    ap.add_argument("--compile-only", action="store_true",
                    help="compile the solver for the chunk, write the times, stop (for "
                    "comparing XLA_FLAGS: benchmarks/gpu/compile_flags.sh)")  # fmt: skip
    ap.add_argument("--one-program", action="store_true",
                    help="the solver as one program (the whole loop on the device) instead "
                    "of the split driver's three programs compiled side by side")  # fmt: skip
    ap.add_argument("--ipopt-only", action="store_true",
                    help="the IPOPT pool alone, on --ipopt-points of the grid: a reference for "
                    "--ipopt-ref (its solutions in an .npz beside the JSON)")  # fmt: skip
    ap.add_argument("--ipopt-resume", action="store_true",
                    help="with --ipopt-only: keep the points already in --out (same robot, "
                    "grid and tolerances) and solve the others")  # fmt: skip
    ap.add_argument("--ipopt-ref", default=None, metavar="JSON",
                    help="compare our solutions with a reference written by --ipopt-only "
                    "(same robot, grid, intervals and tolerances)")  # fmt: skip
    ap.add_argument("--only", type=int, nargs="+", default=None, metavar="I",
                    help="our solver on these points of the grid alone (numbered step "
                    "length first, then speed: 0 .. n-1), to check with --ipopt-ref")  # fmt: skip
    ap.add_argument("--xla-option", action="append", default=[], metavar="NAME=VALUE",
                    help="an XLA option for the solver's programs (IpmSolver compiler_options; "
                    "repeatable), e.g. xla_gpu_force_compilation_parallelism=4")  # fmt: skip
    ap.add_argument("--no-wait-lowered", action="store_true",
                    help="make the generic guesses beside the solver's tracing, as before "
                    "2026-12-24 late, instead of once its programs are lowered (on a GPU; "
                    "on the CPU backend they always overlap the tracing)")  # fmt: skip
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    xla_options = {}
    for item in args.xla_option:
        name, eq, value = item.partition("=")
        if not eq or not name:
            ap.error(f"--xla-option: expected NAME=VALUE, got {item!r}")
        xla_options[name] = int(value) if value.lstrip("-").isdigit() else value
    if args.only and (args.ipopt_procs or args.ipopt_only):
        ap.error("--only is for our solver alone (no --ipopt-procs, no --ipopt-only)")
    if args.ipopt_only and not args.ipopt_procs:
        ap.error("--ipopt-only needs --ipopt-procs")
    if args.stream and args.progress:
        ap.error("--stream prints no --progress (its slots hold points at different iterations)")
    if args.ipopt_resume and not args.ipopt_only:
        ap.error("--ipopt-resume is for --ipopt-only")
    hzdjax.enable_compilation_cache()
    robot = hzdjax.load_robot(args.robot)
    prob = GaitProblem(robot, GaitConfig(n_intervals=args.intervals,
                                         hessian_chunk=args.hessian_chunk))  # fmt: skip
    pts, P = grid(args, prob)
    B = len(pts)
    opts = ipm.IpmOptions(max_iter=args.max_iter, tol=args.tol,
                          constr_viol_tol=args.constr_viol_tol, inertia=args.inertia,
                          lu=args.lu, elimination=args.elimination)  # fmt: skip
    settings = {"robot": robot.name, "intervals": args.intervals, "tol": args.tol,
                "constr_viol_tol": args.constr_viol_tol, "max_iter": args.max_iter,
                "lu": opts.lu, "elimination": opts.stage_elimination()}  # fmt: skip
    out = Path(args.out or REPO / f"benchmarks/results/solve-{robot.name}-"
               f"{'ipopt' if args.ipopt_only else jax.devices()[0].platform}.json")  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    targets = [list(map(float, p[:2])) for p in P]
    ref = load_reference(args.ipopt_ref, settings, targets) if args.ipopt_ref else None
    sel = np.arange(B)  # the grid points our solver solves
    if args.only:
        bad = [i for i in args.only if not 0 <= i < B]
        if bad:
            ap.error(f"--only: point {bad[0]} is not on the grid of {B} points (0 .. {B - 1})")
        sel = np.array(sorted(set(args.only)))
        pts, P, targets, B = [pts[i] for i in sel], P[sel], [targets[i] for i in sel], len(sel)
    chunk = args.chunk or B
    if args.ipopt_only:
        t0 = time.perf_counter()
        Z0 = generic_guess_batch(prob, P)  # on the CPU in batches of 11 (see there)
        print(f"{B} points, generic guesses in {time.perf_counter() - t0:.1f} s", flush=True)
        res = {"robot": robot.name, "points": B, "nlp": prob.size_report(), "settings": settings,
               "targets": targets, "cpu": _cpu_name(),
               **_run_info()}  # fmt: skip
        npz = out.with_suffix(".npz")
        done, zs = {}, {}
        if args.ipopt_resume and out.exists():  # the points of an earlier run, if the same
            done = {int(k): v for k, v in
                    load_reference(out, settings, targets)["ipopt"]["results"].items()}  # fmt: skip
            if npz.exists():
                with np.load(npz) as f:
                    zs = dict(zip(f["points"].tolist(), f["z"], strict=True))
            print(f"resuming {out}: {len(done)} points kept", flush=True)

        def save_z(zs):  # beside the JSON, replaced whole as each point finishes
            if zs:
                tmp = npz.with_name(npz.stem + ".tmp.npz")
                np.savez_compressed(tmp, points=np.array(sorted(zs)),
                                    z=np.stack([zs[i] for i in sorted(zs)]))  # fmt: skip
                tmp.replace(npz)

        zs = _pool(args, Z0, P, None, res, out, done, zs, on_point=save_z)
        r = res["ipopt"]
        conv = sum(v["status"] == "converged" for v in r["results"].values())
        it = [v["iterations"] for v in r["results"].values()]
        print(f"IPOPT: {conv} / {len(it)} converged, iterations min {min(it)} median "
              f"{int(np.median(it))} max {max(it)}, {r['mean_solve_s_per_gait']:.1f} s a gait, "
              f"wrote {out} and {npz}")  # fmt: skip
        return 0
    solver = ipm.IpmSolver(
        prob.nlp,
        P[0],
        opts,
        split=False if args.one_program else None,
        tail=args.tail,
        compiler_options=xla_options,
    )
    # the solver's programs for the chunk, lowered then compiled ahead of time (split: the
    # start, the node derivatives and the rest of an iteration, compiled side by side;
    # --one-program: the start and the loop, the loop the same for a whole solve and for
    # --progress segments), in a thread: they need the chunk's shapes only, so the generic
    # guesses are made meanwhile, as `hzdjax sweep` does for its first chunk
    t0 = time.perf_counter()
    zc, pc = jnp.zeros((chunk, prob.nlp.n)), jnp.asarray(P[np.minimum(np.arange(chunk), B - 1)])
    compiled = solver.compile_in_thread(zc, pc)
    if not args.no_wait_lowered:  # on a GPU the guesses beside XLA's compile (the GIL is
        compiled.before_guesses()  # free), not beside the tracing (from 2026-12-24 late)
    # --compile-only needs the shapes alone: no guesses to compute
    after = compiled.lowered.is_set() and not args.no_wait_lowered
    t1 = time.perf_counter()
    Z0 = np.zeros((B, prob.nlp.n)) if args.compile_only else generic_guess_batch(prob, P)
    t_guess = time.perf_counter() - t1
    when = "after the lowering" if after else "beside the tracing"
    print(f"{B} points, generic guesses in {t_guess:.1f} s ({when}, beside the compilation)",
          flush=True)  # fmt: skip

    warm = None
    if args.ipopt_procs:  # the IPOPT callbacks compile on a CPU core while the IPM runs
        with _cpu_env():
            warm = mp.get_context("spawn").Process(target=_ipopt_warm, args=(_job(args, Z0, P, 0),))
            warm.start()
    ct = compiled()
    t_lower, t_compile = ct["lower_s"], ct["compile_s"]
    driver = "split" if solver.split else "one-program"
    progress = None
    if args.progress:  # a line every K iterations (same iterates)
        t_seg = [time.perf_counter()]

        def progress(st):
            on = st.status == ipm.RUNNING
            print(
                f"  {time.perf_counter() - t_seg[0]:7.1f} s  iteration {st.it.max():4d}  "
                f"running {on.sum():4d}  converged {(st.status == 0).sum():4d}  "
                f"max err of running {st.err[on].max() if on.any() else 0:.1e}",
                flush=True,
            )

    print(f"  of which tracing + lowering {t_lower:.1f} s", flush=True)
    print(
        f"compiled the solver for a chunk of {chunk} in {t_compile:.1f} s ({driver}: "
        + ", ".join(f"{k} {v:.1f}" for k, v in ct.items())
        + ")",
        flush=True,
    )
    if args.compile_only:
        dev = jax.devices()[0]
        res = {"robot": robot.name, "chunk": chunk, "device": str(dev.device_kind),
               "compile_s": t_compile, "lower_s": t_lower, "driver": driver,
               "xla_options": xla_options, "compile_times": ct,
               "program_memory": solver.program_memory(), **_run_info()}  # fmt: skip
        _print_program_memory(res["program_memory"], chunk)
        out = Path(args.out or REPO / f"benchmarks/results/compile-{robot.name}.json")
        out.write_text(json.dumps(res, indent=2))
        print(f"wrote {out}")
        return 0
    t2 = time.perf_counter()
    if progress:
        t_seg[0] = t2
    # split: the programs compiled above; one program: compiled again, from the persistent
    # cache (jit's cache is not AOT's)
    if args.stream:  # one batch of `chunk` slots kept full (continuous batching)
        sols = solver.solve_stream(Z0, P, batch=chunk)
    else:
        sols = solver.solve_batch(Z0, P, chunk=chunk, progress=progress, segment=args.progress)
    t_first = time.perf_counter() - t2
    t_end_to_end = time.perf_counter() - t0
    tail_first, tail_programs = solver.last_tail, solver.last_tail_programs
    print(f"first solve {t_first:.1f} s (tail compaction: {tail_first}; the tail's programs "
          f"at the end: {tail_programs})", flush=True)  # fmt: skip
    tail_wait, repeats = None, []
    if args.repeat:
        # warm: every program compiled, the tail batch's too (compiled in the background
        # beside the first call, which it may not have been ready for): waited for here
        t_w = time.perf_counter()
        tail_times = solver.compile(zc, pc, wait_tail=True).get("tail")
        tail_wait = {"waited_s": time.perf_counter() - t_w, "times": tail_times}
        if tail_times:
            print(f"waited {tail_wait['waited_s']:.1f} s for the tail batch's programs "
                  f"({tail_times['batch']} points) before the repeat", flush=True)  # fmt: skip
        for _ in range(args.repeat):
            t2 = time.perf_counter()
            sols = (solver.solve_stream(Z0, P, batch=chunk) if args.stream
                    else solver.solve_batch(Z0, P, chunk=chunk))  # fmt: skip
            repeats.append(time.perf_counter() - t2)
            print(f"repeat {repeats[-1]:.1f} s (tail: {solver.last_tail})", flush=True)
    t_solve = time.perf_counter() - t2
    dev = jax.devices()[0]
    stats = dev.memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    words = [s.status.word for s in sols]
    res = {
        "robot": robot.name, "points": B, "chunk": chunk, "stream": args.stream,
        "nlp": prob.size_report(),
        "settings": settings, "inertia": args.inertia,
        "device": str(dev.device_kind), "platform": dev.platform,
        "compile_s": t_compile, "lower_s": t_lower, "driver": driver,
        "xla_options": xla_options, "compile_times": ct,
        "wall_first_call_s": t_first, "wall_solve_s": t_solve,
        "wall_repeats_s": repeats,  # every warm solve (--repeat N), in order
        "wall_with_compile_s": t_compile + t_first,  # a cold run: the first call
        "guess_s": t_guess,  # made beside the compilation (after the lowering unless
        # --no-wait-lowered)
        "wall_end_to_end_s": t_end_to_end,  # guesses, compilation and the first solve
        "tail_batch": solver.tail_size(chunk), "tail_first_call": tail_first,
        "tail_last_call": solver.last_tail,  # (iteration, points) of the compaction, if any
        "tail_sizes": solver.tail_sizes(chunk),  # the tail batches, largest first
        "tails_last_call": solver.last_tails,  # (iteration, points, batch) of each compaction
        "tail_programs_first_call": tail_programs,  # ready / compiling / failed: ... / None
        "tail_wait_before_repeat": tail_wait,  # {waited_s, the tail's compile times} or None
        "gaits_per_s": B / t_solve,
        "status_counts": {w: words.count(w) for w in sorted(set(words))},
        "iterations": [s.iterations for s in sols],
        "objective": [s.objective for s in sols],
        "max_violation": [s.max_violation for s in sols],
        "targets": targets,
        "grid_points": sel.tolist(),
        "peak_device_bytes": peak,
        "peak_device_mb_per_gait": None if peak is None else peak / 1e6 / chunk,
        "program_memory": solver.program_memory(),
        **_run_info(),
    }  # fmt: skip
    _print_program_memory(res["program_memory"], chunk)
    if args.ipopt_ref:
        res["ipopt_ref"] = a = reference_agreement(ref, args.ipopt_ref, sols, sel)
        print(f"against {args.ipopt_ref}: status agrees on {a['status_agree']:.1%} of "
              f"{a['points']}; ours converged on {a['ours_converged_where_reference_did']} of "
              f"the {a['reference_converged']} IPOPT converged on; objective within 1e-6 on "
              f"{a['objective_within_1e-6']} of {a['objective_compared']} (max rel diff "
              f"{a['objective_rel_diff_max']:.1e})", flush=True)  # fmt: skip
    _write_json(out, res)  # again below, with the rest
    print(f"our solver: {res['status_counts']}, {t_solve:.1f} s, wrote {out}", flush=True)
    if not args.no_profile:
        res["profile"] = profile(prob, Z0, P, chunk, opts.lu, opts.stage_elimination())
        print(f"profile: {res['profile']}", flush=True)
    if args.ipopt_procs:
        if warm is not None:
            t_w = time.perf_counter()
            warm.join()
            print(f"IPOPT programs compiled (waited {time.perf_counter() - t_w:.1f} s)", flush=True)
        _pool(args, Z0, P, sols, res, out)
    show = {k: v for k, v in res.items() if k not in ("iterations", "objective", "max_violation",
                                                       "targets", "grid_points")}  # fmt: skip
    w = max(len(k) for k in show)
    for k, v in show.items():
        print(f"{k:<{w}}  {v}")
    it = np.asarray(res["iterations"])
    print(f"{'iterations':<{w}}  min {it.min()} median {int(np.median(it))} max {it.max()}")
    _write_json(out, res)
    print(f"wrote {out}")
    return 0


def _job(args, Z0, P, i):
    """An IPOPT process's work: point i of the grid."""
    return (args.robot, args.intervals, Z0[i], P[i], args.max_iter, args.tol,
            args.constr_viol_tol)  # fmt: skip


def _cpu_name() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} x{os.cpu_count()}"
    return platform.processor()


def _write_json(out: Path, res: dict) -> None:
    """The JSON replaced whole (written beside it, then renamed): never half-written."""
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(res, indent=2, default=str))
    tmp.replace(out)


def _pool(args, Z0, P, sols, res, out, done=None, zs=None, on_point=None) -> dict:
    """IPOPT on --ipopt-points of the grid in a pool of --ipopt-procs processes (and, with
    --ipopt-from-ours, from our solutions first); the figures go into res["ipopt"] (and the
    speedups, with ``sols``), the JSON rewritten as each point finishes, then ``on_point(zs)``
    called. ``done`` (point -> result) and ``zs``: points kept from an earlier run, not solved
    again. Returns point -> z of the solves from the guess."""
    B = len(P)
    got, zs = dict(done or {}), dict(zs or {})  # point -> result; point -> z
    idx = np.linspace(0, B - 1, min(args.ipopt_points, B)).round().astype(int)
    n_asked = len(idx)
    idx = np.array([i for i in idx if "status" not in got.get(int(i), {})], int)
    jobs = [_job(args, Z0, P, i) for i in idx]
    t3 = time.perf_counter()
    started = Path(tempfile.mkdtemp(prefix="ipopt-started-"))  # point -> solve start time

    def running():  # the cold solves started and not finished: seconds run so far
        now = time.time()
        return {int(f.name): now - float(f.read_text()) for f in started.iterdir()
                if int(f.name) not in got or "status" not in got[int(f.name)]}  # fmt: skip

    def record(running=None):  # the pool's figures so far, into res and the JSON
        res["ipopt"] = _ipopt_summary(args, sols, got, time.perf_counter() - t3, n_asked,
                                      running)  # fmt: skip
        if sols is not None:
            res["speedup_vs_pool"] = res["gaits_per_s"] / res["ipopt"]["pool_gaits_per_s_estimate"]
            res["speedup_vs_pool_lower_bound"] = (  # with every point finished: the ratio
                res["gaits_per_s"] / res["ipopt"]["pool_gaits_per_s_upper_bound"]
            )
        _write_json(out, res)
        if on_point is not None:
            on_point(zs)

    with _cpu_env(), mp.get_context("spawn").Pool(args.ipopt_procs) as pool:
        items = [(int(i), j, None, str(started)) for i, j in zip(idx, jobs, strict=True)]
        if args.ipopt_from_ours and sols is not None:  # first: short, so every point gets its check
            items = [(int(i), j, (sols[i].z, sols[i].y), str(started))
                     for i, j in zip(idx, jobs, strict=True)] + items  # fmt: skip
        it = pool.imap_unordered(_ipopt_worker, items)
        for _ in items:
            left = args.ipopt_deadline - (time.perf_counter() - t3)
            try:
                i, r = it.next(timeout=max(left, 0.0)) if args.ipopt_deadline else it.next()
            except mp.TimeoutError:
                print(f"IPOPT pool: deadline of {args.ipopt_deadline:.0f} s reached, "
                      f"{sum('status' in r for r in got.values())} of {len(jobs)} points "
                      "done from the guess", flush=True)  # fmt: skip
                record(running())
                break
            if "_z" in r:
                zs[i] = r.pop("_z")
            got.setdefault(i, {}).update(r)
            warm_start = "from_ours" in r
            r = r["from_ours"] if warm_start else r
            print(f"  IPOPT point {i}{' from our solution' if warm_start else ''}: "
                  f"{r['status']} in {r['iterations']} iterations, "
                  f"{r['solve_time_s']:.1f} s", flush=True)  # fmt: skip
            record()
        if not items:
            record()
    return zs


if __name__ == "__main__":
    raise SystemExit(main())
