"""The ``hzdjax`` command line.

    hzdjax check [ROBOT] [--states N]     JAX dynamics vs MuJoCo on random states
    hzdjax sweep CONFIG [--out DIR] [--resume] [--backend jax|ipopt] [--chunk N]
                        [--devices all|N]
                                          solve a grid of gaits, write the gait library
    hzdjax validate DIR [--steps N] [--perturb SPEC ...] [--phase time|state]
                        [--controller pd|wbc] [--placement-gain S] [--placement-integral K]
                                          roll out the library's converged gaits in MJX,
                                          write validation.csv and heatmaps
    hzdjax simulate DIR [--speeds A:B] [--steps N] [--step-length L]
                                          walk a speed ramp, switching the library's gaits
                                          at each touchdown; write DIR/schedule.csv
    hzdjax simulate --robot digit --scenario stand [--push FX,FY,FZ@T:DURATION ...]
                    [--seconds S] [--out DIR]
                                          stand under the whole-body QP controller, unpushed
                                          and under each push; write DIR/stand.csv
    hzdjax info DIR                       summary of a sweep folder
    hzdjax view DIR [--rrd FILE] [--spawn] [--gaits SELECTION]
                                          Rerun recording of the gait grid (DIR/grid.rrd)

Exit status: 0 on success (a sweep that ran, even with infeasible points), 2 on bad input
(one line naming the file, field and problem), 1 on an internal failure, 130 when
interrupted (a sweep's finished chunks stay on disk: continue it with --resume).
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback

from hzdjax.errors import HzdError


def _cmd_check(args) -> int:
    import mujoco
    import numpy as np

    import hzdjax
    from hzdjax.model.check import QUANTITIES, jax_quantities, mujoco_quantities, random_states

    hzdjax.enable_compilation_cache()
    robot = hzdjax.load_robot(args.robot)
    print(f"robot {robot.name}: {robot.mjcf_path}")
    print(
        f"  sim model: nq {robot.sim.nq}, nv {robot.sim.nv}, {robot.sim.nbody} bodies, "
        f"{len(robot.sim.loops)} loop closures, mass {robot.sim.total_mass:.4f} kg"
    )
    print(
        f"  opt model: nq {robot.opt.nq}, nv {robot.opt.nv}, {len(robot.opt.loops)} loop "
        f"constraints, {robot.nu} actuators, mass {robot.opt.total_mass:.4f} kg"
    )
    models = {
        "sim": (robot.sim_mj, robot.sim),
        "opt": (mujoco.MjModel.from_xml_string(robot.opt_xml), robot.opt),
    }
    header = f"{'quantity':<10}" + "".join(f"{name + ' rel. err':>16}" for name in models)
    rows = {q: [] for q in QUANTITIES}
    worst = 0.0
    for name, (m, model) in models.items():
        qpos, qvel = random_states(m, args.states, seed=args.seed)
        t0 = time.perf_counter()
        ref = mujoco_quantities(m, qpos, qvel)
        t1 = time.perf_counter()
        ours = {k: np.asarray(v) for k, v in jax_quantities(model)(qpos, qvel).items()}
        t2 = time.perf_counter()
        print(f"  {name}: MuJoCo {t1 - t0:.2f} s, JAX {t2 - t1:.1f} s (incl. compilation)")
        for q in QUANTITIES:
            err = _rel(ours[q], ref[q])
            rows[q].append(err)
            worst = max(worst, err)
    print(f"\nJAX vs MuJoCo on {args.states} random states (max-norm relative error):")
    print(header)
    for q, errs in rows.items():
        print(f"{q:<10}" + "".join(f"{e:>16.2e}" for e in errs))
    ok = worst <= args.tol
    print(f"\nworst {worst:.2e}: {'PASS' if ok else 'FAIL'} (tolerance {args.tol:g})")
    return 0 if ok else 1


def _cmd_sweep(args) -> int:
    from hzdjax.sweep import run_sweep

    devices = args.devices
    if devices is not None and devices != "all":
        try:
            devices = int(devices)
        except ValueError:
            raise HzdError(None, "--devices", f"{devices!r}: all or a number >= 1") from None
    _distributed()
    run_sweep(args.config, out=args.out, resume=args.resume, backend=args.backend,
              chunk=args.chunk, devices=devices)  # fmt: skip
    return 0


def _distributed() -> None:
    """Several hosts: ``jax.distributed.initialize`` from JAX_COORDINATOR_ADDRESS (host:port
    of process 0), JAX_NUM_PROCESSES and JAX_PROCESS_ID, when the first is set."""
    import os

    addr = os.environ.get("JAX_COORDINATOR_ADDRESS")
    if not addr:
        return
    vals = {}
    for k in ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        try:
            vals[k] = int(os.environ[k])
        except (KeyError, ValueError):
            raise HzdError("environment", k, f"{os.environ.get(k)!r}: an integer is needed "
                           "with JAX_COORDINATOR_ADDRESS") from None  # fmt: skip
    import jax

    jax.distributed.initialize(coordinator_address=addr, num_processes=vals["JAX_NUM_PROCESSES"],
                               process_id=vals["JAX_PROCESS_ID"])  # fmt: skip


def _cmd_validate(args) -> int:
    from hzdjax.sim.validate import failure_summary, validate

    perts = args.perturb or ["none"]
    v = validate(args.dir, steps=args.steps, perturbations=perts, phase=args.phase,
                 controller=args.controller, placement_gain=args.placement_gain,
                 placement_integral=args.placement_integral,
                 placement_law=args.placement_law,
                 progress=lambda line: print(line, flush=True))  # fmt: skip
    rate = f"{100 * v.pass_rate:.1f} %" if v.rows else "n/a"
    n_pass = sum(r["passed"] for r in v.rows)
    phase = v.phase
    if phase == "auto":  # each gait's own, per row
        per = {k: len({r["gait"] for r in v.rows if r["phase"] == k}) for k in ("time", "state")}
        phase = f"auto ({per['time']} time, {per['state']} state)"
    print(f"validated {v.n_validated} of {v.n_gaits} gaits (converged) x {len(perts)} "
          f"perturbations, {args.steps} steps, phase {phase}, controller "
          f"{args.controller}")  # fmt: skip
    print(f"{'perturbation':<32}{'rows':>6}{'passed':>8}{'pass rate':>11}")
    for p in perts:
        rs = [r for r in v.rows if r["perturbation"] == p.strip()]
        k = sum(r["passed"] for r in rs)
        pr = f"{100 * k / len(rs):.1f} %" if rs else "n/a"
        print(f"{p.strip():<32}{len(rs):>6}{k:>8}{pr:>11}")
    print(f"{'all':<32}{len(v.rows):>6}{n_pass:>8}{rate:>11}")
    if why := failure_summary(v.rows):
        print(f"failures: {why}")
    print("wrote " + ", ".join(str(f) for f in v.files))
    return 0


def _cmd_simulate(args) -> int:
    if args.scenario == "stand":
        return _stand(args)
    import numpy as np

    from hzdjax.sim.schedule import parse_speeds, simulate_schedule

    if args.dir is None:
        raise HzdError(None, "DIR", "the schedule scenario needs a library folder "
                       "(hzdjax simulate DIR), or give --scenario stand")  # fmt: skip
    if args.push:
        raise HzdError(None, "--push", "pushes belong to --scenario stand")

    speeds = parse_speeds(args.speeds)
    r = simulate_schedule(args.dir, speeds=speeds, steps=args.steps,
                          step_length=args.step_length, phase=args.phase)  # fmt: skip
    print(f"speed schedule {speeds[0]:g} -> {speeds[1]:g} m/s over {args.steps} steps "
          f"(library {args.dir}, phase {args.phase})")  # fmt: skip
    print(f"{'step':>4}" + "".join(f"{a:>13}" for a in r.axes) + f"{'T (s)':>8}"
          f"{'measured':>10}{'error':>8}")  # fmt: skip
    for k in range(len(r.T)):
        meas = f"{r.speed[k]:.3f}" if np.isfinite(r.speed[k]) else "-"
        err = f"{100 * r.speed_error[k]:+.1f}%" if np.isfinite(r.speed_error[k]) else "-"
        print(f"{k:>4}" + "".join(f"{x:>13.3f}" for x in r.targets[k])
              + f"{r.T[k]:>8.3f}{meas:>10}{err:>8}")  # fmt: skip
    fell = "fell" if r.fell else "no fall"
    verdict = "followed" if r.passed else "NOT followed"
    print(f"walked {r.steps_walked}/{len(r.T)} steps ({fell}); schedule {verdict} "
          f"(every step after the first within {r.tol:.0%} of its target)")  # fmt: skip
    print(f"wrote {r.csv}")
    return 0


def _stand(args) -> int:
    from hzdjax.sim.stand import simulate_stand

    if args.dir is not None:
        raise HzdError(None, "DIR", f"{args.dir!r}: --scenario stand takes no library folder "
                       "(it writes into --out)")  # fmt: skip
    r = simulate_stand(args.robot, pushes=args.push or (), seconds=args.seconds, out=args.out)
    print(f"{args.robot} standing {r.seconds:g} s under the whole-body QP controller (MJX)")
    print(f"{'perturbation':<28}{'fell':>6}{'t_fall s':>9}{'max torso err':>15}"
          f"{'QP iters':>9}{'QP unsolved':>12}{'max eq res':>11}")  # fmt: skip
    for row in r.rows:
        tf = f"{row['t_fall']:.2f}" if row["fell"] else "-"
        print(f"{row['perturbation']:<28}{'yes' if row['fell'] else 'no':>6}{tf:>9}"
              f"{row['max_torso_error_deg']:>13.2f} d{row['qp_max_iterations']:>9}"
              f"{row['qp_unsolved_steps']:>12}{row['qp_eq_residual']:>11.1e}")  # fmt: skip
    print(f"wrote {r.csv}")
    return 0


def _cmd_info(args) -> int:
    from hzdjax.library import info

    print(info(args.dir))
    return 0


def _cmd_view(args) -> int:
    import hzdjax
    from hzdjax.viz.rerun_log import spawn_viewer, write_recording

    hzdjax.enable_compilation_cache()
    t0 = time.perf_counter()
    path = write_recording(args.dir, args.rrd, gaits=args.gaits)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s)")
    if args.spawn:
        spawn_viewer(path)
    return 0


def _rel(a, b) -> float:
    from hzdjax.model.check import rel_err

    return rel_err(a, b)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hzdjax",
        description="Batch HZD gait synthesis: solve grids of gaits (sweep), validate them "
        "in MJX (validate), walk or stand with them (simulate), inspect and view libraries.",
        epilog=__doc__[__doc__.index("Exit status") :],
    )
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("check", help="compare the JAX dynamics with MuJoCo on random states")
    c.add_argument("robot", nargs="?", default="digit", help="asset name or robot.yaml path")
    c.add_argument("--states", type=int, default=200, help="number of random states")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--tol", type=float, default=1e-10, help="relative tolerance")
    c.set_defaults(func=_cmd_check)
    s = sub.add_parser("sweep", help="solve a grid of gaits and write the gait library")
    s.add_argument("config", help="sweep config (YAML), e.g. sweeps/quickstart.yaml")
    s.add_argument("--out", help="output folder (default: the config's output, or runs/NAME)")
    s.add_argument("--resume", action="store_true", help="continue an interrupted sweep")
    s.add_argument("--backend", choices=("jax", "ipopt"), help="override solver.backend")
    s.add_argument("--chunk", type=int, help="override chunk (gaits per chunk)")
    s.add_argument("--devices", metavar="all|N", help="override devices (chunks split over N)")
    s.set_defaults(func=_cmd_sweep)
    v = sub.add_parser("validate", help="roll out the library's converged gaits in MJX")
    v.add_argument("dir", help="sweep output folder (holding library.h5)")
    v.add_argument("--steps", type=int, default=20, help="steps each gait must walk")
    v.add_argument(
        "--perturb",
        nargs="+",
        action="extend",
        metavar="SPEC",
        help="none (default), push:FX,FY,FZ@T:DURATION, mass:SCALE, friction:SCALE",
    )
    v.add_argument("--phase", choices=("time", "state", "auto"), default=None,
                   help="controller phase: time (t / T), state (the hip's progress over the "
                   "stance foot) or auto (per gait: time for short steps, state for long; "
                   "default state for pd, auto for wbc)")  # fmt: skip
    v.add_argument("--controller", choices=("pd", "wbc"), default="pd",
                   help="pd: HZD output PD (validation.csv); wbc: whole-body QP, free-floating "
                   "flat-footed robots (validation_wbc.csv)")  # fmt: skip
    v.add_argument("--placement-gain", type=float, default=None, metavar="S",
                   help="swing-foot placement by the velocity error (s; default 0 for pd, "
                   "0.3 for wbc)")  # fmt: skip
    v.add_argument("--placement-integral", type=float, default=None, metavar="K",
                   help="integral action of the placement on the speed: each touchdown adds "
                   "K times the step's mean speed error to the velocity it acts on "
                   "(default 0 for pd, 0.5 for wbc)")  # fmt: skip
    v.add_argument("--placement-law", choices=("velocity", "lip"), default="velocity",
                   help="velocity: the foot placed --placement-gain times the velocity error "
                   "further; lip: the inverted pendulum's deadbeat gain on the error "
                   "predicted to the touchdown (on when --placement-gain > 0)")  # fmt: skip
    v.set_defaults(func=_cmd_validate)
    m = sub.add_parser("simulate", help="walk a speed schedule by switching library gaits, "
                       "or stand under pushes (--scenario stand)")  # fmt: skip
    m.add_argument("dir", nargs="?", help="sweep output folder (holding library.h5)")
    m.add_argument(
        "--scenario",
        choices=("schedule", "stand"),
        default="schedule",
        help="schedule (default: a speed ramp over DIR's gaits) or stand (WBC)",
    )
    m.add_argument("--robot", default="digit", help="stand: asset name or robot.yaml path")
    m.add_argument(
        "--push",
        nargs="+",
        action="extend",
        metavar="FX,FY,FZ@T:DURATION",
        help="stand: world force (N) on the torso from T (s) for DURATION (s)",
    )
    m.add_argument("--seconds", type=float, default=5.0, help="stand: rollout length (s)")
    m.add_argument("--out", help="stand: output folder (default runs/stand-ROBOT)")
    m.add_argument("--speeds", default="0.3:0.8", metavar="A:B", help="ramp (m/s), first:last")
    m.add_argument("--steps", type=int, default=10, help="steps of the ramp")
    m.add_argument(
        "--step-length",
        type=float,
        default=None,
        help="held step length (m; default: the middle of the library's axis)",
    )
    m.add_argument("--phase", choices=("time", "state"), default="state", help="controller phase")
    m.set_defaults(func=_cmd_simulate)
    i = sub.add_parser("info", help="summary of a sweep folder (library, status, files)")
    i.add_argument("dir", help="sweep output folder")
    i.set_defaults(func=_cmd_info)
    w = sub.add_parser("view", help="write the Rerun recording of a library's gait grid")
    w.add_argument("dir", help="sweep output folder (holding library.h5)")
    w.add_argument("--rrd", metavar="FILE", help="recording to write (default: DIR/grid.rrd)")
    w.add_argument("--spawn", action="store_true", help="then open it in the Rerun viewer")
    w.add_argument(
        "--gaits",
        default="all",
        metavar="SELECTION",
        help="all (default), flat indices and ranges (0,3,5-8) or status=WORD[,WORD...]",
    )
    w.set_defaults(func=_cmd_view)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from hzdjax.model.spatial import deterministic

        deterministic()  # HZDJAX_DETERMINISTIC checked before anything is traced or written
        return int(args.func(args) or 0)
    except HzdError as e:
        print(f"hzdjax: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hzdjax: interrupted", file=sys.stderr)
        return 130
    except Exception:
        traceback.print_exc()
        print("hzdjax: internal error (a bug: please report it with the trace above)",
              file=sys.stderr)  # fmt: skip
        return 1


if __name__ == "__main__":
    sys.exit(main())
