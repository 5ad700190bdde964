"""Benchmark: the whole-body QP controller (hzdjax.sim.wbc) keeping Digit standing in MJX.

    PYTHONPATH=. python benchmarks/bench_wbc.py [--stand 10] [--push-batch 4] [--rounds 3]
        [--push-max 400] [--horizon 2.0] [--batch 1,4] [--parts stand,push,timing]
        [--out path.json]

(a) stand: one unpushed rollout of ``--stand`` s from the settled standing state; the max
    torso orientation error, base height range, QP iterations / failures / residuals.
(b) push: the largest 0.2 s push at the torso survived, sagittal (+x, -x) and lateral (+y;
    Digit is symmetric), by a batched bracket search: each round runs ``--push-batch``
    magnitudes per direction, one vmapped batch per direction (push at 0.5 s, rollouts of
    ``--horizon`` s, fall = torso origin below 0.7 m or tilted over 0.5 rad), and narrows
    every bracket to the cell between its largest survived and smallest fallen magnitude.
    The bracket after ``--rounds`` rounds is reported (survived <= answer < fell).
(c) timing: cost per control step (WBC + one mjx physics step) of a batch of rollouts for
    each ``--batch`` size: compile once, then the median of 3 runs of 100 steps; reported
    per batch step and per robot step.

Numbers depend on the machine's load: the 1-minute load average is recorded before and
after. Two environment defaults are set before numpy/jax load (an explicit setting wins):
OPENBLAS_NUM_THREADS=1, since LAPACK calls from XLA's CPU runtime (QR, LU, triangular solves)
otherwise spin OpenBLAS threads, which on a shared 2-core machine made a 200 x 200 LU 100x
slower (245 ms vs 2 ms, measured); and XLA_FLAGS=--xla_backend_optimization_level=0 (as
tests/conftest.py), since with jaxlib 0.10.2 at the default level the batched rollout hangs on
this 2-core CPU for batches of 8 or more (every thread waiting on a futex, no CPU used; batch
2 runs; --xla_cpu_multi_thread_eigen=false does not help). Clear XLA_FLAGS on a GPU. Level 0
made the hang rarer, not impossible: a batch of 12 over 2 s hung there too, while batches of
4 never did (a dozen runs); hence one batch per direction and timing batches up to 4.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import hzdjax  # noqa: E402
import hzdjax.sim.rollout as ro  # noqa: E402
import hzdjax.sim.stand as S  # noqa: E402
import hzdjax.sim.wbc as W  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
PUSH_START, PUSH_DURATION = 0.5, 0.2  # s
DIRECTIONS = {"sagittal +x": (1.0, 0.0), "sagittal -x": (-1.0, 0.0), "lateral +y": (0.0, 1.0),
              "lateral -y": (0.0, -1.0)}  # fmt: skip
TIMING_STEPS = 100
QP_RESIDUALS = ("eq", "ineq", "dual", "compl")  # StandLog.qp_residual


def _load() -> float:
    return os.getloadavg()[0]


def _summary(out, k: int) -> dict:
    L = jax.tree.map(lambda a: np.asarray(a)[k], out.log)
    r = S.summarize(out, k, "none")
    return r | {
        "max_torso_error_after_1s_deg": float(np.degrees(L.torso_error[L.t >= 1.0].max(initial=0))),
        "base_height_range_m": [float(L.base_height.min()), float(L.base_height.max())],
    }  # fmt: skip


def stand(wbc, st, duration: float) -> dict:
    f = S.make_stand_rollout(wbc, duration)
    t0 = time.perf_counter()
    out = f(
        st.target, jnp.asarray(st.qpos), jnp.asarray(st.qvel), ro.stack([ro.nominal(wbc.robot)])
    )
    jax.block_until_ready(out)
    res = _summary(out, 0)
    res |= {"duration_s": duration, "wall_s_incl_compile": time.perf_counter() - t0}
    return res


def push_search(wbc, st, per_dir: int, rounds: int, push_max: float, horizon: float,
                names=tuple(DIRECTIONS)) -> dict:  # fmt: skip
    """Bracket search of the largest survived push per direction (module notes, (b))."""
    f = S.make_stand_rollout(wbc, horizon)
    names = list(names)
    lo = dict.fromkeys(names, 0.0)  # survived
    hi = dict.fromkeys(names, push_max)  # assumed to fell; checked in round 0
    history = []
    for r in range(rounds):
        # round 0 includes push_max itself; every round runs the same batch (one compile)
        mags = {n: np.linspace(lo[n], hi[n], per_dir + 1)[1:] if r == 0
                else np.linspace(lo[n], hi[n], per_dir + 2)[1:-1] for n in names}  # fmt: skip
        t0 = time.perf_counter()
        tested = []
        for n in names:  # one batch per direction (see the module notes on batch size)
            ux, uy = DIRECTIONS[n]
            perts = [ro.nominal(wbc.robot, push=[a * ux, a * uy, 0.0], push_start=PUSH_START,
                                push_duration=PUSH_DURATION) for a in mags[n]]  # fmt: skip
            out = f(st.target, jnp.asarray(st.qpos), jnp.asarray(st.qvel), ro.stack(perts))
            for a, fl in zip(mags[n], np.asarray(out.fell), strict=True):
                if fl:
                    hi[n] = min(hi[n], float(a))
                else:
                    lo[n] = max(lo[n], float(a))
                tested.append({"direction": n, "force_N": float(a), "fell": bool(fl)})
        history.append({"round": r, "wall_s": time.perf_counter() - t0, "tested": tested})
        print(
            f"  round {r}: " + ", ".join(f"{n} [{lo[n]:.0f}, {hi[n]:.0f}) N" for n in names),
            flush=True,
        )
    return {"push_start_s": PUSH_START, "push_duration_s": PUSH_DURATION, "horizon_s": horizon,
            "rounds": rounds, "per_direction": per_dir,
            "survived_N": lo, "fell_N": hi, "history": history}  # fmt: skip


def timing(wbc, st, batch: int) -> dict:
    f = S.make_stand_rollout(wbc, TIMING_STEPS * wbc.sim.timestep, log_dt=TIMING_STEPS * 1e-3)
    perts = ro.stack([ro.nominal(wbc.robot)] * batch)
    args = (st.target, jnp.asarray(st.qpos), jnp.asarray(st.qvel), perts)
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        out = jax.block_until_ready(f(*args))
        runs.append(time.perf_counter() - t0)
    per_step = statistics.median(runs) / TIMING_STEPS
    res = np.asarray(out.log.qp_residual).reshape(-1, 4).max(0)  # worst over robots and steps
    return {"batch": batch, "compile_s": compile_s, "ms_per_batch_step": 1e3 * per_step,
            "us_per_robot_step": 1e6 * per_step / batch, "runs_s": runs,
            "qp_max_iterations": int(np.asarray(out.log.qp_iterations).max()),
            "qp_unsolved_steps": int(np.asarray(out.log.qp_unsolved).sum()),
            "qp_residual_max": {k: float(res[i]) for i, k in enumerate(QP_RESIDUALS)},
            "fell": int(np.asarray(out.fell).sum())}  # fmt: skip


def _meta() -> dict:
    dev = jax.devices()[0]
    cpu = platform.processor()
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                   if ln.startswith("model name"))  # fmt: skip
    except (OSError, StopIteration):
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                                capture_output=True, text=True).stdout.strip()  # fmt: skip
    except OSError:
        commit = ""
    return {"device": f"{dev.platform} {dev.device_kind}", "cpu": cpu, "cpu_count": os.cpu_count(),
            "jax": jax.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "commit": commit,
            "date": datetime.date.today().isoformat()}  # fmt: skip


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stand", type=float, default=10.0, help="s of unpushed standing")
    ap.add_argument("--push-batch", type=int, default=4, help="magnitudes per direction/round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--push-max", type=float, default=400.0, help="N, upper end of the search")
    ap.add_argument("--horizon", type=float, default=2.0, help="s per push rollout")
    ap.add_argument("--batch", default="1,4", help="batch sizes for the timing")
    ap.add_argument("--parts", default="stand,push,timing")
    ap.add_argument("--directions", default=",".join(DIRECTIONS),
                    help=f"push directions, of: {', '.join(DIRECTIONS)}")  # fmt: skip
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    dirs = [d.strip() for d in a.directions.split(",")]
    if bad := [d for d in dirs if d not in DIRECTIONS]:
        ap.error(f"--directions: unknown {bad}; known: {', '.join(DIRECTIONS)}")
    jax.config.update("jax_enable_x64", True)
    robot = hzdjax.load_robot("digit")
    wbc = W.make_wbc(robot)
    st = S.standing(wbc)
    parts = a.parts.split(",")
    res = {"meta": _meta(), "config": wbc.config._asdict(),
           "qp": dataclasses.asdict(wbc.qp),
           "load_before": _load()}  # fmt: skip
    print(
        f"device {res['meta']['device']}, {res['meta']['cpu']} x{res['meta']['cpu_count']}, "
        f"jax {jax.__version__}, mujoco {mujoco.__version__}, load {res['load_before']:.1f}"
    )
    if "stand" in parts:
        r = res["stand"] = stand(wbc, st, a.stand)
        print(
            f"(a) stand {a.stand:g} s: fell {r['fell']}, max torso error "
            f"{r['max_torso_error_deg']:.3f} deg "
            f"(after 1 s {r['max_torso_error_after_1s_deg']:.3f}, "
            f"final {r['final_torso_error_deg']:.3f}), "
            f"base height {r['base_height_range_m'][0]:.4f}..{r['base_height_range_m'][1]:.4f}"
            f" m, QP max iterations {r['qp_max_iterations']}, unsolved steps "
            f"{r['qp_unsolved_steps']}, max residuals "
            + ", ".join(
                f"{k} {r[f'qp_{k}_residual']:.1e}" for k in ("eq", "ineq", "dual", "compl")
            ),  # fmt: skip
            flush=True,
        )
    if "push" in parts:
        print("(b) push search (0.2 s at the torso):", flush=True)
        r = res["push"] = push_search(wbc, st, a.push_batch, a.rounds, a.push_max, a.horizon,
                                      dirs)  # fmt: skip
        print("| direction | survived (N) | fell (N) |\n|---|---:|---:|")
        for n in dirs:
            print(f"| {n} | {r['survived_N'][n]:.0f} | {r['fell_N'][n]:.0f} |")
    if "timing" in parts:
        res["timing"] = [timing(wbc, st, int(b)) for b in a.batch.split(",")]
        print("| batch | compile s | ms / batch step | us / robot step | QP iterations (max) | "
              "unsolved | residuals eq / ineq / dual / compl (max) |\n"
              "|---:|---:|---:|---:|---:|---:|---|")  # fmt: skip
        for t in res["timing"]:
            r = t["qp_residual_max"]
            print(f"| {t['batch']} | {t['compile_s']:.1f} | {t['ms_per_batch_step']:.2f} | "
                  f"{t['us_per_robot_step']:.1f} | {t['qp_max_iterations']} | "
                  f"{t['qp_unsolved_steps']} | {r['eq']:.1e} / {r['ineq']:.1e} / "
                  f"{r['dual']:.1e} / {r['compl']:.1e} |")  # fmt: skip
    res["load_after"] = _load()
    out = a.out or REPO / "benchmarks" / "results" / f"bench_wbc-{jax.devices()[0].platform}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
