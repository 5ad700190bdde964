"""The feedback-linearising HZD output controller, on the opt model.

Outputs y = q[out] - B(tau, alpha), tau = t / T (time-normalised phase), or
tau = (theta(q) - theta+) / (theta- - theta+) for a state-based phase.
The constrained dynamics [[M, -J^T], [J, 0]] [a; lam] = [B u - h; -Jdot v] give
a = a0 + G u; u is chosen so that y'' = -Kp y - Kd y' (input-output linearisation).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

import hzdjax.hzd.curves as bz
from hzdjax import model as hm
from hzdjax.model.dynamics import (
    _crba,
    _rne,
    bias_motion,
    loops_bias_acc,
    loops_from_kinematics,
    point_bias_acc,
)


class OutputGains(NamedTuple):
    kp: float = 400.0  # (rad/s)^2: natural frequency 20 rad/s
    kd: float = 40.0  # critically damped


class Constrained(NamedTuple):
    M: jnp.ndarray
    h: jnp.ndarray
    J: jnp.ndarray  # (nc + nl, nv): stance contact rows and loop rows
    Jdot_v: jnp.ndarray


def constrained_terms(robot, stance_site: int, rows, q, v) -> Constrained:
    """M, bias, the holonomic constraint Jacobian (stance foot + loops) and J-dot v."""
    opt = robot.opt.astype(q.dtype)
    kin = hm.forward_kinematics(opt, q)
    M = _crba(opt, kin)
    h = _rne(opt, kin, v)
    s = hm.all_sites(opt, kin)
    bm = bias_motion(opt, kin, v)
    Jc = s.jac[stance_site][rows]
    dJc = point_bias_acc(bm, opt.site_body[stance_site], s.pos[stance_site])[rows]
    loops = loops_from_kinematics(opt, kin)
    J = jnp.concatenate([Jc, loops.jac], 0)
    return Constrained(M, h, J, jnp.concatenate([dJc, loops_bias_acc(opt, kin, bm)]))


def forward_constrained(ct: Constrained, tau_in: jnp.ndarray):
    """(a, lam) for generalised force ``tau_in`` under the constraints."""
    n, m = ct.M.shape[0], ct.J.shape[0]
    K = jnp.block([[ct.M, -ct.J.T], [ct.J, jnp.zeros((m, m), ct.M.dtype)]])
    sol = jnp.linalg.solve(K, jnp.concatenate([tau_in - ct.h, -ct.Jdot_v]))
    return sol[:n], sol[n:]


def output_control(robot, out_idx, stance_site, rows, alpha, T, q, v, t,
                   gains: OutputGains | None = None):  # fmt: skip
    """Joint torques u (nu,) of the feedback-linearising output controller at time t."""
    gains = gains or OutputGains()
    ct = constrained_terms(robot, stance_site, rows, q, v)
    B = jnp.asarray(robot.B, q.dtype)
    a0, _ = forward_constrained(ct, jnp.zeros_like(v))
    n, m = ct.M.shape[0], ct.J.shape[0]
    K = jnp.block([[ct.M, -ct.J.T], [ct.J, jnp.zeros((m, m), q.dtype)]])
    G = jnp.linalg.solve(K, jnp.concatenate([B, jnp.zeros((m, B.shape[1]), q.dtype)], 0))[:n]
    tau = t / T
    y = q[out_idx] - bz.bezier(alpha, tau)
    dy = v[out_idx] - bz.bezier(alpha, tau, 1) / T
    ydd_ref = bz.bezier(alpha, tau, 2) / T**2
    rhs = ydd_ref - gains.kp * y - gains.kd * dy - a0[out_idx]
    return jnp.linalg.solve(G[np.asarray(out_idx)], rhs)
