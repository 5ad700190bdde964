"""Closed-loop rollouts of a gait library: batched MJX on the accelerator against MuJoCo C in
a pool of CPU processes, same controller, same gaits.

    python benchmarks/bench_rollout.py LIBRARY_DIR [--controller pd|wbc] [--steps 20]
        [--procs 16] [--all] [--phase P] [--max-gaits N] [--copies K] [--segment 1.0]
        [--mjx-budget S] [--c-budget S] [--c-chunk N] [--full]
        [--out benchmarks/results/rollout.json]

Controllers (``--controller``, with ``hzdjax validate``'s defaults for each: phase, swing-foot
placement): ``pd``, the HZD output PD; ``wbc``, the walking whole-body QP
(hzdjax.sim.wbc_walk). MJX: ``vmap`` over the gaits of a ``lax.scan`` of ``mjx.step`` with
the controller at every physics step (hzdjax.sim.rollout.make_rollout), run as jitted calls of
``--segment`` simulated seconds each (one program; progress printed), timed with and without
compilation. ``--mjx-budget`` / ``--c-budget`` cut either side short for a time-limited
machine: throughput is then over the steps done, and the pass rate is not reported.
The rollouts stop once every gait has fallen or walked ``--steps`` steps (the metrics do not
change after that; hzdjax.sim.metrics.Settled), unless ``--full``; MuJoCo C then runs the
same number of physics steps. ``--copies K``: K rollouts per gait (the first nominal, the
others with 0.05 rad/s initial joint-velocity noise) on both sides, for the throughput of a
larger batch; the pass rate is the nominal copies'.
MuJoCo C: the gaits split over ``--procs`` processes (JAX on the CPU
there); each process steps its gaits' MjData in lock step with ``mj_step`` and calls the same
controller once per physics step, jitted and vmapped over its gaits (``--c-chunk N``: over N
of them at a time), so the controller costs one dispatch per step and process rather than
one per gait (the threading of ``mujoco.rollout`` cannot run a feedback controller). The
walking QP there computes the model quantities it needs (MJX's fwd_position and
fwd_velocity on the CPU) from the sensed qpos and qvel
(hzdjax.sim.wbc_walk.make_walk_controller), as a controller on the robot would; in MJX it
shares the physics step's. Both sides hold a fallen robot still (hzdjax.sim.rollout.halted:
no physics step, the controller's state kept). Throughput: physics steps (all gaits) per
second of wall time; the ratio MJX / C.

The MJX rollouts' metrics (steps walked before a fall, speed error; hzdjax.sim.metrics) give
the pass rate: a gait passes when it walks ``--steps`` steps with mean speed within 10 % of
its target. Failures are listed with their reason (fell: when and after how many steps;
slow / fast). By default the converged gaits are rolled out; ``--all`` takes every gait
(throughput only means something for the gaits that walk: a robot held still after a fall
costs MuJoCo C nothing and MJX a full step).
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing as mp
import os
import platform
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def _prepare(lib_dir: str, phase: str | None, take_all: bool, max_gaits: int | None,
             controller: str = "pd"):  # fmt: skip
    """(robot, setup, params, qpos0, qvel0, table rows, gait indices, gaits), with ``hzdjax
    validate``'s defaults for ``controller`` (phase when None, swing-foot placement)."""
    from hzdjax.library import GaitLibrary
    from hzdjax.sim import validate as V

    lib = GaitLibrary.load(lib_dir)
    ok = np.ones(len(lib), bool) if take_all else lib.table["status"] == "converged"
    idx = np.flatnonzero(ok)[:max_gaits]
    if len(idx) == 0:
        raise SystemExit(f"{lib_dir}: no {'' if take_all else 'converged '}gaits to roll out")
    phase = V.PHASE_DEFAULT[controller] if phase is None else phase
    r = V.rollout_inputs(lib, idx, phase, V.PLACEMENT_DEFAULT[controller],
                         V.INTEGRAL_DEFAULT[controller])  # fmt: skip
    return r.robot, r.setup, r.params, r.qpos, r.qvel, lib.table[idx], idx, r.gaits


def _copies(nv: int, k: int) -> np.ndarray:
    """(k, nv) initial joint-velocity offsets: copy 0 none, the others 0.05 rad/s noise."""
    rng = np.random.default_rng(0)
    dq = np.zeros((k, nv))
    dq[1:, 6:] = 0.05 * rng.standard_normal((k - 1, nv - 6))
    return dq


def run_mjx(lib_dir, phase, take_all, max_gaits, steps, duration_factor, segment, budget,
            full, copies, controller="pd"):  # fmt: skip
    import jax
    import jax.numpy as jnp

    from hzdjax.sim import rollout as ro
    from hzdjax.sim.metrics import Settled, batch_metrics
    from hzdjax.sim.validate import rollout_step

    robot, sx, params, qpos, qvel, rows, idx, gaits = _prepare(lib_dir, phase, take_all,
                                                               max_gaits, controller)  # fmt: skip
    duration = steps * float(max(g.T for g in gaits)) * duration_factor
    dqs = _copies(robot.sim_mj.nv, copies)
    perts = ro.stack([ro.nominal(robot, dqvel=dq) for dq in dqs])
    step = rollout_step(robot, sx, controller)
    f = ro.make_rollout(sx, duration, step=step, segment=segment)
    print(f"MJX ({controller}): {len(idx)} gaits x {copies}, "
          f"{f.physics_steps * sx.timestep:.1f} s each (timestep {sx.timestep} s, "
          f"{f.segments} calls of {f.blocks * f.log_every} steps)",
          flush=True)  # fmt: skip
    t0 = time.perf_counter()
    f.compile(params, qpos, qvel, perts)  # AOT: compile timed apart
    t_compile = time.perf_counter() - t0
    print(f"MJX: compiled in {t_compile:.1f} s", flush=True)
    t0 = time.perf_counter()
    every = max(1, f.segments // 10)

    def progress(k, n):
        if k % every == 0 or k == n:
            print(f"MJX: {k}/{n} segments, {time.perf_counter() - t0:.1f} s", flush=True)

    deadline = None if budget is None else t0 + budget
    until = None if full else Settled(steps)
    out = jax.block_until_ready(f(params, qpos, qvel, perts, progress, deadline, until))
    t_run = time.perf_counter() - t0
    n_log = int(out.log.t.shape[2])
    n_phys = n_log * f.log_every
    settled = until is not None and until.done
    complete = n_log == f.n_log or settled
    why = " (every gait fallen or at its steps)" if settled else ""
    print(f"MJX: rolled out {n_phys} physics steps in {t_run:.1f} s{why}"
          f"{'' if complete else ' (stopped at the time budget)'}", flush=True)  # fmt: skip
    m = batch_metrics(out, jnp.asarray(rows["step_length"]), jnp.asarray(rows["speed"]), steps)
    m = jax.tree.map(lambda a: np.asarray(a)[:, 0], m)
    mem = None
    try:
        stats = jax.devices()[0].memory_stats() or {}
        mem = stats.get("peak_bytes_in_use")
    except Exception:  # noqa: BLE001 - not every backend reports memory
        pass
    return {
        "gaits": len(idx), "physics_steps_per_gait": n_phys, "complete": complete,
        "physics_steps_planned": f.physics_steps, "duration_s": n_phys * sx.timestep,
        "timestep_s": sx.timestep, "segments": f.segments, "wall_first_s": t_compile + t_run,
        "wall_s": t_run, "compile_s": t_compile, "copies": copies,
        "rollouts": len(idx) * copies, "steps_per_s": len(idx) * copies * n_phys / t_run,
        "peak_device_bytes": mem, "metrics": m, "rows": rows, "idx": idx,
    }  # fmt: skip


def _c_worker(job):
    """One process: its gaits stepped in lock step on MuJoCo C, the controller vmapped."""
    (lib_dir, phase, take_all, max_gaits, part, n_parts, n_phys, budget, copies, controller,
     chunk) = job  # fmt: skip
    import jax
    import jax.numpy as jnp
    import mujoco

    from hzdjax.sim import rollout as ro
    from hzdjax.sim.control import control, initial_control_state

    robot, sx, params, qpos, qvel, rows, idx, gaits = _prepare(lib_dir, phase, take_all,
                                                               max_gaits, controller)  # fmt: skip
    mine = np.array_split(np.arange(len(idx)), n_parts)[part]
    if len(mine) == 0:
        return {"gaits": 0, "steps": 0, "wall_s": 0.0, "compile_s": 0.0, "touchdowns": [],
                "held_steps": 0}  # fmt: skip
    params = jax.tree.map(lambda a: jnp.repeat(a[mine], copies, axis=0), params)
    dqs = _copies(robot.sim_mj.nv, copies)
    if controller == "wbc":
        from hzdjax.sim.wbc import make_wbc
        from hzdjax.sim.wbc_walk import make_walk_controller

        one = make_walk_controller(make_wbc(robot), sx.ctl)
    else:
        one = lambda p, cs, s: control(sx.ctl, p, cs, s)  # noqa: E731
    ctl = jax.jit(jax.vmap(one))
    m = robot.sim_mj
    datas = []
    for n, k in enumerate(np.repeat(mine, copies)):  # gait k's copies side by side
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(qpos[k])
        d.qvel[:] = np.asarray(qvel[k]) + dqs[n % copies]
        mujoco.mj_forward(m, d)
        datas.append(d)
    n_d = len(datas)
    chunk = n_d if chunk is None else min(chunk, n_d)
    pad = [np.minimum(np.arange(i, i + chunk), n_d - 1) for i in range(0, n_d, chunk)]
    cs = jax.tree.map(lambda *a: np.stack(a),
                      *[initial_control_state(x0=float(d.qpos[0])) for d in datas])  # fmt: skip
    params = jax.tree.map(np.asarray, params)
    p_chunks = [jax.tree.map(lambda a, sel=sel: a[sel], params) for sel in pad]  # constant
    height0 = np.array([float(d.xpos[sx.torso_body][2]) for d in datas])

    def update(cs):
        """(new controller states, controls, held) of every gait: one call per chunk."""
        obs = [ro.sense_c(sx, m, d) for d in datas]
        held = np.array([bool(ro.halted(ob, h)) for ob, h in zip(obs, height0, strict=True)])
        sensed = jax.tree.map(lambda *x: np.stack(x), *[ob.sensed for ob in obs])
        outs = []
        for sel, p in zip(pad, p_chunks, strict=True):
            take = lambda a, sel=sel: a[sel]  # noqa: E731
            c, u, _ = ctl(p, jax.tree.map(take, cs), jax.tree.map(take, sensed))
            outs.append((c, u))
        c = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a])[:n_d],
                         *[o[0] for o in outs])  # fmt: skip
        u = np.concatenate([np.asarray(o[1]) for o in outs])[:n_d]
        c = jax.tree.map(lambda new, old: np.where(
            held.reshape((-1,) + (1,) * (new.ndim - 1)), old, new), c, cs)  # fmt: skip
        return c, u, held

    t0 = time.perf_counter()
    jax.block_until_ready(update(cs))  # compile
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    done = held_steps = 0
    while done < n_phys:
        done += 1
        cs, u, held = update(cs)
        held_steps += int(held.sum())
        for j, d in enumerate(datas):
            if held[j]:  # held still; the clock runs on (as hzdjax.sim.rollout.rollout_c)
                d.time += m.opt.timestep
                continue
            d.ctrl[:] = u[j]
            mujoco.mj_step(m, d)
        if budget is not None and time.perf_counter() - t0 > budget:
            break
    wall = time.perf_counter() - t0
    return {"gaits": n_d, "steps": n_d * done, "wall_s": wall, "compile_s": t_compile,
            "touchdowns": np.asarray(cs.steps).tolist(), "held_steps": held_steps}  # fmt: skip


def run_c(lib_dir, phase, take_all, max_gaits, procs, n_phys, budget=None, copies=1,
          controller="pd", chunk=None):  # fmt: skip
    os.environ["JAX_PLATFORMS"] = "cpu"  # the workers' JAX (inherited by spawned children)
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    jobs = [(lib_dir, phase, take_all, max_gaits, i, procs, n_phys, budget, copies, controller,
             chunk) for i in range(procs)]  # fmt: skip
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(procs) as pool:
        res = pool.map(_c_worker, jobs)
    wall_total = time.perf_counter() - t0
    steps = sum(r["steps"] for r in res)
    planned = sum(r["gaits"] for r in res) * n_phys
    wall = max(r["wall_s"] for r in res)  # the pool's stepping time (slowest process)
    return {
        "procs": procs, "steps": steps, "complete": steps == planned, "wall_s": wall,
        "wall_total_s": wall_total, "chunk": chunk,
        "compile_s": max(r["compile_s"] for r in res),
        "steps_per_s": steps / wall if wall > 0 else float("nan"),
        "held_fraction": sum(r["held_steps"] for r in res) / steps if steps else float("nan"),
        "touchdowns": [t for r in res for t in r["touchdowns"]],
    }  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("library", help="a sweep folder with library.h5")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--procs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--controller", default="pd", choices=["pd", "wbc"])
    ap.add_argument(
        "--phase",
        default=None,
        choices=["state", "time", "auto"],
        help="the controller's phase (default: hzdjax validate's for it)",
    )
    ap.add_argument("--all", action="store_true", help="every gait, not only converged ones")
    ap.add_argument("--max-gaits", type=int, default=None)
    ap.add_argument("--no-c", action="store_true", help="skip the MuJoCo C pool")
    ap.add_argument(
        "--segment",
        type=float,
        default=1.0,
        help="simulated seconds per jitted MJX call (progress is printed)",
    )
    ap.add_argument(
        "--mjx-budget",
        type=float,
        default=None,
        help="stop the MJX rollout after the segment that passes S seconds",
    )
    ap.add_argument(
        "--c-budget",
        type=float,
        default=None,
        help="each MuJoCo C process stops stepping after S seconds",
    )
    ap.add_argument(
        "--c-chunk",
        type=int,
        default=None,
        help="each MuJoCo C process calls its controller on N gaits at a time (default all)",
    )
    ap.add_argument(
        "--copies",
        type=int,
        default=1,
        help="rollouts per gait (the first nominal, the others with velocity noise)",
    )
    ap.add_argument(
        "--full",
        action="store_true",
        help="the whole duration, not only until every gait is decided",
    )
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.copies < 1:
        ap.error(f"--copies must be >= 1, got {args.copies}")
    if args.c_chunk is not None and args.c_chunk < 1:
        ap.error(f"--c-chunk must be >= 1, got {args.c_chunk}")
    for name in ("segment", "mjx_budget", "c_budget"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            ap.error(f"--{name.replace('_', '-')} must be > 0, got {v}")

    import jax

    import hzdjax
    from hzdjax.sim.metrics import failure_reason
    from hzdjax.sim.validate import DURATION_FACTOR

    hzdjax.enable_compilation_cache()
    mj = run_mjx(args.library, args.phase, args.all, args.max_gaits, args.steps,
                 DURATION_FACTOR, args.segment, args.mjx_budget, args.full,
                 args.copies, args.controller)  # fmt: skip
    m, rows, idx = mj.pop("metrics"), mj.pop("rows"), mj.pop("idx")
    out = Path(args.out) if args.out else REPO / "benchmarks" / "results" / "rollout.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    n = len(idx)
    passed = int(np.sum(m.passed))
    fails = [{"gait": f"g{int(i):05d}", "step_length": float(rows["step_length"][a]),
              "speed": float(rows["speed"][a]), "status": str(rows["status"][a]),
              "reason": failure_reason(m, a, args.steps)}
             for a, i in enumerate(idx) if not m.passed[a]]  # fmt: skip
    if mj["complete"]:
        print(f"MJX: passed {passed}/{n}", flush=True)
    else:
        print("MJX: rollout cut short at the time budget: no pass rate", flush=True)
    c = None
    if not args.no_c:
        partial = {"library": str(args.library), "steps": args.steps, "mjx": mj, "c": None,
                   "passed": passed, "rolled_out": n, "failures": fails,
                   "note": "MJX stage only: the MuJoCo C pool had not finished"}  # fmt: skip
        out.write_text(json.dumps(partial, indent=1, default=float))
        print(f"MuJoCo C: {args.procs} processes ...", flush=True)
        c = run_c(args.library, args.phase, args.all, args.max_gaits, args.procs,
                  mj["physics_steps_per_gait"], args.c_budget, args.copies, args.controller,
                  args.c_chunk)  # fmt: skip
    dev = jax.devices()[0]
    import mujoco

    res = {
        "library": str(args.library), "steps": args.steps, "phase": args.phase,
        "controller": args.controller,
        "mjx": mj, "c": c, "ratio": (mj["steps_per_s"] / c["steps_per_s"]) if c else None,
        "pass_rate": passed / n if mj["complete"] else None, "passed": passed, "rolled_out": n,
        "mean_abs_speed_error": float(np.nanmean(np.abs(m.speed_error))),
        "survived_steps": np.asarray(m.steps).tolist(), "failures": fails,
        "per_gait": {k: np.asarray(getattr(m, k)).tolist() for k in
                     ("speed_error", "step_length_error", "tracking_rms", "saturation",
                      "slip", "passed")},
        "step_length": rows["step_length"].tolist(), "speed": rows["speed"].tolist(),
        "device": f"{dev.platform}: {getattr(dev, 'device_kind', '')}",
        "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__,
                     "python": platform.python_version()},
        "cpu_count": os.cpu_count(),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
    }  # fmt: skip
    print(f"\n{args.controller} rollouts of {n} gaits x {args.copies}, {args.steps} steps "
          f"({mj['duration_s']:.1f} s, {mj['physics_steps_per_gait']} physics steps each), "
          f"{res['device']}")  # fmt: skip
    print(f"{'backend':<26}{'wall (s)':>10}{'compile (s)':>13}{'steps/s':>14}")
    print(f"{'MJX (vmapped, jitted)':<26}{mj['wall_s']:>10.2f}{mj['compile_s']:>13.1f}"
          f"{mj['steps_per_s']:>14.4g}{'' if mj['complete'] else '  (cut short)'}")  # fmt: skip
    if c:
        name = f"MuJoCo C, {c['procs']} procs"
        print(f"{name:<26}{c['wall_s']:>10.2f}{c['compile_s']:>13.1f}{c['steps_per_s']:>14.4g}"
              f"{'' if c['complete'] else '  (cut short)'}")  # fmt: skip
        print(f"MJX / C throughput: {res['ratio']:.2f}x")
    if mj["complete"]:  # a cut-short rollout's "failures" are the steps it did not reach
        print(f"passed {passed}/{n} ({passed / n:.0%}): {args.steps} steps, "
              "|speed error| <= 10 %")  # fmt: skip
        for f in fails[:20]:
            print(f"  {f['gait']} L={f['step_length']:.3f} v={f['speed']:.3f} "
                  f"({f['status']}): {f['reason']}")  # fmt: skip
    out.write_text(json.dumps(res, indent=1, default=float))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
