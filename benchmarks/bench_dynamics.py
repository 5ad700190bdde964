"""Benchmark: mass matrix + bias forces of Digit (sim model nv 54, opt model nv 24) for a batch
of random states, JAX (vmap + jit) next to MuJoCo C on the same states.

    PYTHONPATH=. python benchmarks/bench_dynamics.py [--batch 4096,65536] [--repeats 7]
        [--models sim,opt] [--dtypes float64,float32] [--threads N] [--out path.json]

JAX: ``hm.dynamics(model, qpos, qvel)`` -> (M dense, bias), ``jax.jit(jax.vmap(...))``; the
compile time (trace + lower + compile) is reported apart; steady state is the median of
``--repeats`` calls, each ``jax.block_until_ready``; inputs are on the device beforehand.

MuJoCo: per state ``mj_kinematics, mj_comPos, mj_crb, mj_comVel, mj_rne(flg_acc=0)``, the
minimal calls that give ``d.M`` (MuJoCo's compact mass matrix, armature included) and
``d.qfrc_bias``; checked against ``mj_forward`` (``mj_comVel`` is needed: ``mj_rne`` reads
``cvel`` and ``cdof_dot``). Outputs are copied out per state (compact M, not ``mj_fullM``).
(a) one thread; (b) all cores: a ThreadPoolExecutor with one MjData per thread over
contiguous chunks, and a spawn-context multiprocessing pool with one process per core; the
faster is the "all cores" figure (marked *). The bindings release the GIL in every ``mj_*``
call (``py::call_guard<gil_scoped_release>`` in mujoco's python/mujoco/functions.h), but the
per-state Python glue (array copies) holds it, so threads may scale less than processes; the
printed verdict compares the two speed-ups (processes show how many cores are really free).

Before timing, the JAX outputs of the timed executable are compared with mj_forward on the
first few states of the batch; a float64 mismatch aborts the run before any timing.
The 1-minute load average before and after is recorded (a busy machine skews every figure).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import datetime
import json
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

REPO = Path(__file__).resolve().parent.parent
MJ_CALLS = "mj_kinematics, mj_comPos, mj_crb, mj_comVel, mj_rne(flg_acc=0)"
TOL = {"float64": 1e-9, "float32": 1e-3}  # max-norm relative error vs MuJoCo
N_CHECK = 8  # states checked against mj_forward


# ---- MuJoCo ----------------------------------------------------------------------------


def mj_minimal(m, d) -> None:
    """The minimal MuJoCo calls that fill d.M and d.qfrc_bias from d.qpos, d.qvel."""
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_crb(m, d)
    mujoco.mj_comVel(m, d)
    mujoco.mj_rne(m, d, 0, d.qfrc_bias)


def mj_loop(m, d, qpos, qvel, out_M, out_b, lo: int, hi: int) -> None:
    for i in range(lo, hi):
        d.qpos[:] = qpos[i]
        d.qvel[:] = qvel[i]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_crb(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_rne(m, d, 0, d.qfrc_bias)
        out_M[i] = d.M
        out_b[i] = d.qfrc_bias


def mj_reference(m, qpos, qvel):
    """Dense M and qfrc_bias from mj_forward (the check's reference)."""
    d = mujoco.MjData(m)
    Ms, bs = [], []
    for q, v in zip(qpos, qvel, strict=True):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        Ms.append(M)
        bs.append(d.qfrc_bias.copy())
    return np.stack(Ms), np.stack(bs)


def check_minimal(m, qpos, qvel, M_ref, b_ref) -> dict:
    """The minimal call set vs mj_forward (fresh MjData per state, so nothing is stale)."""
    err_M = err_b = err_b_no_comvel = 0.0
    for q, v, Mr, br in zip(qpos, qvel, M_ref, b_ref, strict=True):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = q, v
        mj_minimal(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        err_M = max(err_M, float(np.abs(M - Mr).max()))
        err_b = max(err_b, float(np.abs(d.qfrc_bias - br).max()))
        d2 = mujoco.MjData(m)  # the same without mj_comVel, to show it is needed
        d2.qpos[:], d2.qvel[:] = q, v
        mujoco.mj_kinematics(m, d2)
        mujoco.mj_comPos(m, d2)
        mujoco.mj_crb(m, d2)
        mujoco.mj_rne(m, d2, 0, d2.qfrc_bias)
        err_b_no_comvel = max(err_b_no_comvel, float(np.abs(d2.qfrc_bias - br).max()))
    return {
        "calls": MJ_CALLS,
        "max_abs_err_M": err_M,
        "max_abs_err_bias": err_b,
        "max_abs_err_bias_without_mj_comVel": err_b_no_comvel,
    }


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def time_mj_single(m, qpos, qvel, repeats: int) -> float:
    n = len(qpos)
    d = mujoco.MjData(m)
    out_M, out_b = np.zeros((n, m.nM)), np.zeros((n, m.nv))
    return _median_time(lambda: mj_loop(m, d, qpos, qvel, out_M, out_b, 0, n), repeats)


def _chunks(n: int, k: int) -> list[tuple[int, int]]:
    edges = np.linspace(0, n, k + 1).astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def time_mj_threads(m, qpos, qvel, repeats: int, threads: int) -> float:
    n = len(qpos)
    datas = [mujoco.MjData(m) for _ in range(threads)]
    out_M, out_b = np.zeros((n, m.nM)), np.zeros((n, m.nv))
    chunks = _chunks(n, threads)

    def work(k):
        lo, hi = chunks[k]
        mj_loop(m, datas[k], qpos, qvel, out_M, out_b, lo, hi)

    with cf.ThreadPoolExecutor(max_workers=threads) as ex:
        w0, c0 = time.perf_counter(), time.process_time()
        t = _median_time(lambda: list(ex.map(work, range(threads))), repeats)
        cpu_per_wall = (time.process_time() - c0) / (time.perf_counter() - w0)
    return t, cpu_per_wall


_WORKER: dict = {}


def _worker_init(m, qpos, qvel) -> None:
    n = len(qpos)
    _WORKER.update(m=m, d=mujoco.MjData(m), qpos=qpos, qvel=qvel)
    _WORKER.update(out_M=np.zeros((n, m.nM)), out_b=np.zeros((n, m.nv)))


def _worker_chunk(lo_hi) -> int:
    w = _WORKER
    mj_loop(w["m"], w["d"], w["qpos"], w["qvel"], w["out_M"], w["out_b"], *lo_hi)
    return os.getpid()


def time_mj_processes(m, qpos, qvel, repeats: int, procs: int) -> float:
    chunks = _chunks(len(qpos), procs)
    ctx = mp.get_context("spawn")  # no fork after JAX has started its threads
    with ctx.Pool(procs, initializer=_worker_init, initargs=(m, qpos, qvel)) as pool:
        return _median_time(lambda: pool.map(_worker_chunk, chunks, chunksize=1), repeats)


def mj_parallel(m, qpos, qvel, repeats: int, workers: int, t_single: float) -> dict:
    """All cores: a thread pool (one MjData per thread) and a process pool.

    Process CPU time / wall time above 1 while the threads run shows the mj_* calls ran
    concurrently, i.e. the bindings released the GIL; the speed-ups of threads and processes
    (the latter shows how many cores are really free) tell whether threads scale. The faster
    of the two is the "all cores" figure."""
    tt, cpu_per_wall = time_mj_threads(m, qpos, qvel, repeats, workers)
    tp = time_mj_processes(m, qpos, qvel, repeats, workers)
    s_t, s_p = t_single / tt, t_single / tp
    released = "yes" if cpu_per_wall > 1.2 else "not shown (CPU time / wall <= 1.2)"
    if s_p < 1.3:
        scale = "inconclusive (processes do not scale either: cores busy)"
    elif s_t >= 0.8 * s_p:
        scale = "yes"
    else:
        scale = "no (us-short calls: GIL hand-off per call and the Python glue serialise them)"
    used = "threads" if tt <= tp else "processes"
    how = "ThreadPoolExecutor" if used == "threads" else "multiprocessing, spawn"
    return {
        "workers": workers,
        "threads_time_s": tt,
        "processes_time_s": tp,
        "thread_speedup": s_t,
        "process_speedup": s_p,
        "threads_cpu_time_per_wall": cpu_per_wall,
        "gil_released": released,
        "threads_scale": scale,
        "used": used,
        "used_how": f"{workers} {used} ({how})",
    }


# ---- JAX -------------------------------------------------------------------------------


def bench_jax(model, qpos, qvel, dtype: str, repeats: int, M_ref, b_ref) -> dict:
    import jax

    import hzdjax.model as hm
    from hzdjax.model.check import rel_err

    def one(q, v):
        dyn = hm.dynamics(model, q, v)
        return dyn.M, dyn.bias

    q = jax.device_put(np.asarray(qpos, dtype))
    v = jax.device_put(np.asarray(qvel, dtype))
    t0 = time.perf_counter()
    f = jax.jit(jax.vmap(one)).lower(q, v).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    M, b = jax.block_until_ready(f(q, v))
    first_s = time.perf_counter() - t0
    k = len(M_ref)
    err_M = rel_err(np.asarray(M[:k], np.float64), M_ref)
    err_b = rel_err(np.asarray(b[:k], np.float64), b_ref)
    del M, b
    if dtype == "float64" and max(err_M, err_b) > TOL[dtype]:
        raise SystemExit(
            f"FAIL: JAX float64 differs from MuJoCo (rel err M {err_M:.1e}, bias {err_b:.1e}); "
            "not timing"
        )
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(f(q, v))
        ts.append(time.perf_counter() - t0)
        del out
    return {
        "compile_s": compile_s,
        "first_call_s": first_s,
        "time_s": statistics.median(ts),
        "times_s": ts,
        "rel_err_M": err_M,
        "rel_err_bias": err_b,
    }


# ---- driver ----------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_state() -> str:
    import subprocess

    try:
        run = lambda *a: subprocess.run(
            ["git", *a], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        return run("rev-parse", "--short", "HEAD") + (" (dirty)" if run("status", "-s") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", default=None, help="comma list (default 4096; 4096,65536 on GPU)")
    p.add_argument("--repeats", type=int, default=7, help="timed runs per case (median)")
    p.add_argument("--models", default="sim,opt", help="comma list of sim, opt")
    p.add_argument("--dtypes", default="float64,float32", help="comma list for JAX")
    p.add_argument("--threads", type=int, default=None, help="MuJoCo threads (default: cores)")
    p.add_argument("--mj-states", type=int, default=None, help="MuJoCo states (default: batch)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-mujoco", action="store_true", help="skip the MuJoCo timings")
    p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/...)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import jax
    import jaxlib

    import hzdjax
    from hzdjax.model.check import random_states

    dev = jax.devices()[0]
    plat = dev.platform
    batches = (
        [int(b) for b in args.batch.split(",")]
        if args.batch
        else ([4096] if plat == "cpu" else [4096, 65536])
    )
    models = [s.strip() for s in args.models.split(",") if s.strip()]
    dtypes = [s.strip() for s in args.dtypes.split(",") if s.strip()]
    threads = args.threads or cpu_count()
    n_mj = args.mj_states or min(batches)
    cpu = cpu_model()
    meta = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "platform": plat,
        "device_kind": dev.device_kind,
        "device_count": jax.device_count(),
        "cpu_model": cpu,
        "cpu_count": cpu_count(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "git": git_state(),
        "loadavg_1min_start": os.getloadavg()[0],
        "repeats": args.repeats,
        "mujoco_calls": MJ_CALLS,
    }
    print(
        f"jax {meta['jax']} ({plat}: {dev.device_kind}), mujoco {meta['mujoco']}, "
        f"CPU {cpu} x {meta['cpu_count']}, {meta['date']}"
    )
    robot = hzdjax.load_robot("digit")
    mj_models = {
        "sim": (robot.sim_mj, robot.sim),
        "opt": (mujoco.MjModel.from_xml_string(robot.opt_xml), robot.opt),
    }
    rows, checks, parallel = [], {}, {}
    for name in models:
        m, model = mj_models[name]
        label = f"{name} (nv {m.nv})"
        qpos, qvel = random_states(m, max(max(batches), n_mj), seed=args.seed)
        M_ref, b_ref = mj_reference(m, qpos[:N_CHECK], qvel[:N_CHECK])
        chk = check_minimal(m, qpos[:N_CHECK], qvel[:N_CHECK], M_ref, b_ref)
        checks[name] = {"mujoco_minimal_vs_forward": chk}
        print(
            f"\n[{label}] MuJoCo {MJ_CALLS} vs mj_forward on {N_CHECK} states: max abs err "
            f"M {chk['max_abs_err_M']:.1e}, bias {chk['max_abs_err_bias']:.1e} "
            f"(without mj_comVel: bias {chk['max_abs_err_bias_without_mj_comVel']:.1e})"
        )
        if chk["max_abs_err_M"] > 1e-10 or chk["max_abs_err_bias"] > 1e-10:
            raise SystemExit("FAIL: the minimal MuJoCo calls do not reproduce mj_forward")
        if not args.no_mujoco:
            qm, vm = qpos[:n_mj], qvel[:n_mj]
            t1 = time_mj_single(m, qm, vm, args.repeats)
            rows.append(_row(f"mujoco C, 1 thread ({cpu})", label, "float64", n_mj, t1))
            print(f"  MuJoCo 1 thread: {n_mj / t1:,.0f} evals/s")
            if threads > 1:
                info = mj_parallel(m, qm, vm, args.repeats, threads, t1)
                parallel[name] = info
                for mode in ("threads", "processes"):
                    tp = info[f"{mode}_time_s"]
                    tag = " *" if info["used"] == mode else ""
                    backend = f"mujoco C, {threads} {mode}{tag} ({cpu})"
                    rows.append(_row(backend, label, "float64", n_mj, tp))
                    print(
                        f"  MuJoCo {threads} {mode}: {n_mj / tp:,.0f} evals/s, "
                        f"speedup {t1 / tp:.2f}"
                    )
                print(
                    f"  GIL released in mj_* calls: {info['gil_released']} (threads' CPU time"
                    f" / wall {info['threads_cpu_time_per_wall']:.2f}); threads scale: "
                    f"{info['threads_scale']}\n  all cores: {info['used_how']}"
                )
        for dt in dtypes:
            for B in batches:
                r = bench_jax(model, qpos[:B], qvel[:B], dt, args.repeats, M_ref, b_ref)
                good = max(r["rel_err_M"], r["rel_err_bias"]) <= TOL[dt]
                checks[name][f"jax_{dt}_batch{B}"] = {
                    "rel_err_M": r["rel_err_M"],
                    "rel_err_bias": r["rel_err_bias"],
                    "tol": TOL[dt],
                    "pass": good,
                }
                print(
                    f"  JAX {dt} batch {B}: compile {r['compile_s']:.1f} s, "
                    f"{r['time_s'] * 1e3:.2f} ms/batch, {B / r['time_s']:,.0f} evals/s; "
                    f"vs MuJoCo rel err M {r['rel_err_M']:.1e}, bias {r['rel_err_bias']:.1e}"
                    + ("" if good else f"  FAIL (tol {TOL[dt]:g})")
                )
                where = dev.device_kind if plat != "cpu" else cpu
                row = _row(f"jax {plat} ({where})", label, dt, B, r["time_s"])
                row.update(compile_s=r["compile_s"], first_call_s=r["first_call_s"])
                row.update(times_s=r["times_s"])
                rows.append(row)
    print_table(rows)
    out = Path(args.out) if args.out else REPO / f"benchmarks/results/bench_dynamics-{plat}.json"
    meta["loadavg_1min_end"] = os.getloadavg()[0]
    print(
        f"load average (1 min): {meta['loadavg_1min_start']:.2f} -> {meta['loadavg_1min_end']:.2f}"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {"meta": meta, "checks": checks, "mujoco_parallel": parallel, "results": rows}
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {out}")
    return 0


def _row(backend: str, model: str, dtype: str, batch: int, t: float) -> dict:
    return {
        "backend": backend,
        "model": model,
        "dtype": dtype,
        "batch": batch,
        "evals_per_s": batch / t,
        "time_s": t,
    }


def print_table(rows) -> None:
    w = max(len(r["backend"]) for r in rows)
    head = f"{'backend / device':<{w}}  {'model':<12} {'dtype':<8} {'batch':>6} "
    head += f"{'evals/s':>12} {'ms/batch':>10} {'compile s':>9}"
    print("\n" + head + "\n" + "-" * len(head))
    for r in rows:
        c = f"{r['compile_s']:9.1f}" if "compile_s" in r else f"{'':9}"
        print(
            f"{r['backend']:<{w}}  {r['model']:<12} {r['dtype']:<8} {r['batch']:>6} "
            f"{r['evals_per_s']:>12,.0f} {r['time_s'] * 1e3:>10.2f} {c}"
        )


if __name__ == "__main__":
    sys.exit(main())
