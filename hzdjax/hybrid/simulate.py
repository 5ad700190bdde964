"""Closed-loop hybrid simulation on the opt model: the output controller tracking a gait's
Bezier curves through single support (fine RK4), the guard, the impact map, relabelling.

Used to check that a collocated gait is a periodic orbit of the true hybrid dynamics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hzdjax import hybrid
from hzdjax import model as hm
from hzdjax.hzd.controller import (
    OutputGains,
    constrained_terms,
    forward_constrained,
    output_control,
)


class StepResult(NamedTuple):
    q0: np.ndarray  # start state
    v0: np.ndarray
    q_end: np.ndarray  # state after one step, impact and relabelling (stance foot at 0)
    v_end: np.ndarray
    t_impact: float
    error: float  # max |x_end - x0|


def make_step_fn(prob, gait, gains: OutputGains | None = None):
    """A jitted RK4 step dx/dt = f(t, x) of the closed loop in single support."""
    robot = prob.robot
    alpha = jnp.asarray(gait.alpha)
    T = gait.T
    B = jnp.asarray(robot.B)

    def f(t, q, v):
        u = output_control(robot, prob.out_idx, prob.site_st, prob.rows_c, alpha, T, q, v, t,
                           gains)  # fmt: skip
        ct = constrained_terms(robot, prob.site_st, prob.rows_c, q, v)
        a, _ = forward_constrained(ct, B @ u)
        return v, a

    def rk4(t, q, v, dt):
        k1 = f(t, q, v)
        k2 = f(t + dt / 2, q + dt / 2 * k1[0], v + dt / 2 * k1[1])
        k3 = f(t + dt / 2, q + dt / 2 * k2[0], v + dt / 2 * k2[1])
        k4 = f(t + dt, q + dt * k3[0], v + dt * k3[1])
        q1 = q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v1 = v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        return q1, v1

    def swing_height(q):
        kin = hm.forward_kinematics(robot.opt, q)
        return hm.all_sites(robot.opt, kin).pos[prob.site_sw]

    return jax.jit(rk4), jax.jit(swing_height)


def simulate_step(prob, gait, steps: int = 4000, gains: OutputGains | None = None):
    """One step of the closed loop from the gait's initial state; returns the relabelled
    post-impact state to compare with the start (the return map x -> P(x))."""
    rk4, swing = make_step_fn(prob, gait, gains)
    q, v = jnp.asarray(gait.q[0]), jnp.asarray(gait.v[0])
    q0, v0 = np.asarray(q), np.asarray(v)
    dt = gait.T / steps
    t = 0.0
    for _ in range(int(steps * 1.5)):
        q1, v1 = rk4(t, q, v, dt)
        if t > 0.5 * gait.T and float(swing(q1)[2]) < 0.0:
            # the guard is crossed inside this step: bisect on the step length
            lo, hi = 0.0, dt
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                qm, _ = rk4(t, q, v, mid)
                if float(swing(qm)[2]) < 0.0:
                    hi = mid
                else:
                    lo = mid
            q, v = rk4(t, q, v, hi)
            t += hi
            break
        q, v, t = q1, v1, t + dt
    else:
        raise RuntimeError("the swing foot never reached the ground")
    imp = hybrid.impact_map(prob.robot, q, v, prob.swing.side)
    p_new = np.asarray(swing(q))
    S = np.asarray(prob.robot.mirror)
    q_end, v_end = S @ np.asarray(q), S @ np.asarray(imp.v_plus)
    hb = hybrid.horizontal_base(prob.robot)
    # the new stance foot, in the mirrored frame (the mirror flips the base's y)
    q_end[hb] -= np.diag(S)[hb] * p_new[: len(hb)]
    err = float(max(np.abs(q_end - q0).max(), np.abs(v_end - v0).max()))
    return StepResult(q0, v0, q_end, v_end, t, err)
