"""One gait with IPOPT from the generic guess: NLP size, iterations, time, feasibility,
limits, friction / CoP margins, and the dynamics residual recomputed with MuJoCo.

    python benchmarks/bench_gait_ipopt.py [--robot digit] [--step 0.3] [--speed 0.6]
        [--intervals 10] [--out benchmarks/results/gait_ipopt-<robot>.json]

The MuJoCo check: the opt model written as MJCF is loaded by MuJoCo; at every node
M (mj_fullM) a + qfrc_bias - B u - J_c^T lam_c - J_l^T lam_l is evaluated with MuJoCo's M and
bias and hzdjax's constraint Jacobians, in N m (max over nodes and joints).
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import hzdjax
import hzdjax.model as hm
from hzdjax import hybrid
from hzdjax.collocation import GaitConfig, GaitProblem, generic_guess
from hzdjax.model.dynamics import loops_from_kinematics
from hzdjax.solver.ipopt import IpoptOptions, IpoptSolver

REPO = Path(__file__).resolve().parent.parent


def mujoco_residual(prob, gait) -> float:
    m = mujoco.MjModel.from_xml_string(prob.robot.opt_xml)
    d = mujoco.MjData(m)
    opt = prob.robot.opt

    @jax.jit
    def jacs(q):
        kin = hm.forward_kinematics(opt, q)
        Jc = hm.all_sites(opt, kin).jac[prob.site_st][prob.rows_c]
        return Jc, loops_from_kinematics(opt, kin).jac

    worst = 0.0
    for q, v, a, u, lc, ll in zip(gait.q, gait.v, gait.a, gait.u, gait.lam_c, gait.lam_l,
                                  strict=True):  # fmt: skip
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        Jc, Jl = (np.asarray(x) for x in jacs(jnp.asarray(q)))
        r = M @ a + d.qfrc_bias - prob.robot.B @ u - Jc.T @ lc - Jl.T @ ll
        worst = max(worst, float(np.abs(r).max()))
    return worst


def loop_residual(prob, gait) -> float:
    """Largest loop-closure residual (m) over the nodes (0 without loops)."""
    opt = prob.robot.opt
    if not opt.loops:
        return 0.0
    f = jax.jit(jax.vmap(lambda q: loops_from_kinematics(opt, hm.forward_kinematics(opt, q))
                         .residual))  # fmt: skip
    return float(np.abs(np.asarray(f(jnp.asarray(gait.q)))).max())


def margins(prob, gait) -> dict:
    r = prob.robot
    cone = np.asarray(jax.vmap(lambda l: hybrid.wrench_cone(l, prob.stance, prob.mu))(
        jnp.asarray(gait.lam_c)))  # fmt: skip
    q_lo = np.where(np.isfinite(r.q_lower), gait.q - r.q_lower, np.inf).min()
    q_hi = np.where(np.isfinite(r.q_upper), r.q_upper - gait.q, np.inf).min()
    return {
        "torque_limit_ratio": float(np.max(np.abs(gait.u) / r.u_max)),
        "speed_limit_ratio": float(np.max(np.abs(gait.v) / r.v_max)),
        "joint_limit_margin_rad": float(min(q_lo, q_hi)),
        "cone_margin_min": float(cone.min()),  # friction / CoP / yaw rows, >= 0 inside
        "normal_force_min_N": float(gait.lam_c[:, 2 if prob.stance.type == "flat" else -1].min()),
    }


def _options(items) -> tuple:
    out = []
    for it in items:
        k, _, v = it.partition("=")
        for conv in (int, float):
            try:
                v = conv(v)
                break
            except ValueError:
                continue
        out.append((k, v))
    return tuple(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="digit")
    ap.add_argument("--step", type=float, default=0.3)
    ap.add_argument("--speed", type=float, default=0.6)
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--tol", type=float, default=1e-8, help="optimality tolerance")
    ap.add_argument("--constr-viol-tol", type=float, default=1e-8)
    ap.add_argument("--max-iter", type=int, default=1000)
    ap.add_argument("--print-level", type=int, default=0)
    ap.add_argument(
        "--ipopt-option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="extra IPOPT option (repeatable), e.g. mu_strategy=adaptive",
    )
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    hzdjax.enable_compilation_cache()
    robot = hzdjax.load_robot(args.robot)
    prob = GaitProblem(robot, GaitConfig(n_intervals=args.intervals))
    p = prob.targets(args.step, args.speed)
    t0 = time.perf_counter()
    z0 = generic_guess(prob, p)
    t_guess = time.perf_counter() - t0
    cvt = args.constr_viol_tol
    solver = IpoptSolver(prob.nlp, p, IpoptOptions(tol=args.tol, constr_viol_tol=cvt,
                                                   max_iter=args.max_iter,
                                                   print_level=args.print_level,
                                                   extra=_options(args.ipopt_option)))  # fmt: skip
    t1 = time.perf_counter()
    solver.warmup(z0, p)
    t_compile = time.perf_counter() - t1
    sol = solver.solve(z0, p)
    gait = prob.unpack(sol.z)
    size = prob.size_report(solver.sparsity)
    res = {
        "robot": robot.name, "step_length": args.step, "speed": args.speed,
        "intervals": args.intervals, "scheme": prob.config.scheme, "degree": prob.config.degree,
        "nlp": size, "status": sol.status.word, "message": sol.message,
        "iterations": sol.iterations, "solve_time_s": sol.solve_time,
        "compile_time_s": t_compile, "guess_time_s": t_guess, "objective": sol.objective,
        "max_violation": sol.max_violation, "T": gait.T,
        "mujoco_dynamics_residual_Nm": mujoco_residual(prob, gait),
        "loop_residual_m": loop_residual(prob, gait),
        **margins(prob, gait),
        "versions": {"jax": jax.__version__, "mujoco": mujoco.__version__,
                     "python": platform.python_version()},
        "cpu": platform.processor() or platform.machine(),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
    }  # fmt: skip
    w = max(len(k) for k in res)
    for k, v in res.items():
        print(f"{k:<{w}}  {v}")
    out = Path(args.out or REPO / f"benchmarks/results/gait_ipopt-{robot.name}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2, default=str))
    np.save(out.with_suffix(".npy"), sol.z)
    print(f"wrote {out}")
    return 0 if sol.status.word in ("converged", "acceptable") else 1


if __name__ == "__main__":
    raise SystemExit(main())
