"""Floquet multipliers of a gait's closed-loop step-to-step (Poincare) map, opt model.

The return map P takes the state just after an impact (left stance, clock reset to t = 0)
to the state just after the next impact, relabelled: the feedback-linearising output
controller of hzdjax.hzd.controller (y'' = -kp y - kd y'), fine RK4 through single
support, the guard "swing-foot height = 0 after half a step", the rigid impact map and the
mirror of hzdjax.hybrid, and the horizontal base shifted so that the new stance foot is at
the origin. With ``phase="time"`` the closed loop is hzdjax.hybrid.simulate's (tau = t / T;
a test checks the vector fields agree); ``phase="state"`` uses the sim controller's state
phase (tau from the hip's progress over the stance foot, outputs re-fitted over it: see
hzdjax.sim.control), whose periodic orbit is found first (Newton on P(x) = x).

Derivatives: jax.jacfwd through the RK4 while-loop. The event time is made differentiable
by Newton's method on the last RK4 sub-step s (g(s) = swing height after a sub-step s = 0),
iterated without gradients and finished by one correction with gradients,
s = s* - g(x, s*) / g_s: its derivative is the implicit-function one, ds/dx = -g_x / g_s.
RK4's four stages run as a scan so the controller is traced once per use.

Notation:
  x = [q; v] (2 n) opt coordinates; the reduced state x_r drops the horizontal base
  position (base x, and y for a free base): the dynamics are invariant to it (a cyclic
  coordinate), so P is defined on x_r and returns x_r.

Trivial directions. P's image lies in the post-impact set
  Z = {stance-foot site height 0, loops closed, J_c v = 0 (stance-foot rows), J_l v = 0}
(the guard puts the landing foot at height 0, the impact zeroes its velocity rows and the
loops' velocities), and P maps Z into itself. The directions of x_r across Z are
unphysical (every real state satisfies the constraints): DP maps the stance-foot height and
the foot's velocity rows to zero (exactly zero multipliers: 1 + 2 = 3 for the planar
five-link walker), and loop-closure violations are carried along by the acceleration-level
constraints (multipliers of that drift, not of the gait). The nontrivial multipliers are
the eigenvalues of DP on the tangent space of Z at the fixed point, A = Z^T DP Z with Z an
orthonormal basis of the null space of the constraints' Jacobian (DP Z = Z A because P maps
Z into Z; the residual is reported). Time phase: the clock resets at each impact, so no
multiplier is 1; for the five-link walker dim Z = 10: 8 output directions (multipliers
~ exp(-omega T) of the output gains) and the 2-dimensional zero dynamics (the stance-leg
pendulum: one multiplier > 1 for a time-phased point-foot gait). State phase: the zero
dynamics are 1-dimensional on the section (one nontrivial multiplier, the others ~ 0).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import hzdjax.hzd.curves as bz
from hzdjax import hybrid
from hzdjax import model as hm
from hzdjax.hzd.controller import OutputGains, constrained_terms
from hzdjax.model.dynamics import loops_from_kinematics
from hzdjax.sim.control import state_phase

NEWTON_ITERS = 8  # the crossing: quadratic convergence from a secant start, ~1e-15 in 4
_RK4_C = np.array([0.0, 0.5, 0.5, 1.0])
_RK4_W = np.array([1.0, 2.0, 2.0, 1.0]) / 6.0


class ReturnMap(NamedTuple):
    fn: object  # x_r -> (P(x_r), t_impact), jit- and jacfwd-able
    x_star: jnp.ndarray  # (n_r,) the gait's post-impact state, reduced
    keep: np.ndarray  # indices of x_r in x = [q; v]
    x_full: jnp.ndarray  # (2 n,) the full state x_r is embedded in (its base x, y)
    phase: str


class CompiledMap(NamedTuple):
    P: object  # jitted x_r -> (P(x_r), t_impact)
    DP: object  # jitted x_r -> dP/dx_r (jacfwd)


def compile_map(rm: ReturnMap) -> CompiledMap:
    return CompiledMap(jax.jit(rm.fn), jax.jit(jax.jacfwd(lambda x: rm.fn(x)[0])))


class Floquet(NamedTuple):
    multipliers: np.ndarray  # nontrivial multipliers (eig of Z^T DP Z), by |.| descending
    all_multipliers: np.ndarray  # eigenvalues of the whole DP, by |.| descending
    DP: np.ndarray  # (n_r, n_r) Jacobian of the return map at the fixed point
    x_fixed: np.ndarray  # (n_r,) the fixed point used
    fixed_point_error: float  # max |P(x) - x| there
    invariance_error: float  # max |DP Z - Z A|: Z is invariant under DP (see above)
    t_impact: float


def vector_field(prob, gait, phase: str = "time", gains: OutputGains | None = None):
    """f(t, q, v) -> (v, a) of the closed loop in single support (left stance)."""
    robot, gains = prob.robot, gains or OutputGains()
    out = np.asarray(prob.out_idx)
    T = float(gait.T)
    if phase == "time":
        alpha = jnp.asarray(gait.alpha)
    else:
        sp = state_phase(prob, gait)
        alpha, th0, span = jnp.asarray(sp.alpha), sp.theta_plus, sp.theta_minus - sp.theta_plus
    B = jnp.asarray(robot.B)

    def tau_of(q):  # state phase: (base x - stance-foot x - theta+) / span
        kin = hm.forward_kinematics(robot.opt, q)
        return (q[0] - hm.all_sites(robot.opt, kin).pos[prob.site_st, 0] - th0) / span

    def f(t, q, v):
        ct = constrained_terms(robot, prob.site_st, prob.rows_c, q, v)
        n, m = ct.M.shape[0], ct.J.shape[0]
        K = jnp.block([[ct.M, -ct.J.T], [ct.J, jnp.zeros((m, m), q.dtype)]])
        rhs = jnp.concatenate(
            [
                jnp.concatenate([-ct.h, -ct.Jdot_v])[:, None],
                jnp.concatenate([B, jnp.zeros((m, B.shape[1]), q.dtype)]),
            ],
            1,
        )
        sol = jnp.linalg.solve(K, rhs)[:n]  # a = a0 + G u
        a0, G = sol[:, 0], sol[:, 1:]
        # y'' = E a - B''(tau) tau_d^2 with E = I_out (time phase), or E = I_out - B' e_x^T /
        # span (state phase: the stance foot at rest, dtheta/dt = v[0], d2theta/dt2 = a[0])
        E = jnp.eye(n, dtype=q.dtype)[out]
        if phase == "time":
            tau, tau_d = t / T, 1.0 / T
        else:
            tau, tau_d = tau_of(q), v[0] / span
            E = E.at[:, 0].add(-bz.bezier(alpha, tau, 1) / span)
        y = q[out] - bz.bezier(alpha, tau)
        dy = v[out] - bz.bezier(alpha, tau, 1) * tau_d
        want = -gains.kp * y - gains.kd * dy + bz.bezier(alpha, tau, 2) * tau_d**2
        u = jnp.linalg.solve(E @ G, want - E @ a0)
        return v, a0 + G @ u

    return f


def _rk4(f):
    def step(t, q, v, dt):
        def stage(carry, cw):
            kq, kv, sq, sv = carry
            c, w = cw
            kq, kv = f(t + c * dt, q + c * dt * kq, v + c * dt * kv)
            return (kq, kv, sq + w * kq, sv + w * kv), None

        z = jnp.zeros_like(q)
        (_, _, sq, sv), _ = jax.lax.scan(stage, (z, z, z, z), (_RK4_C, _RK4_W))
        return q + dt * sq, v + dt * sv

    return step


def _keep(prob) -> np.ndarray:
    n = prob.robot.opt.nv
    return np.setdiff1d(np.arange(2 * n), hybrid.horizontal_base(prob.robot))


def return_map(prob, gait, phase: str = "time", gains: OutputGains | None = None,
               steps: int = 1000) -> ReturnMap:  # fmt: skip
    """The closed loop's step-to-step map of ``gait`` (RK4 step T / steps)."""
    robot = prob.robot
    n = robot.opt.nv
    rk4 = _rk4(vector_field(prob, gait, phase, gains))
    T = float(gait.T)
    dt = T / steps
    keep = _keep(prob)
    hb = hybrid.horizontal_base(robot)
    S = jnp.asarray(robot.mirror)
    x_nom = jnp.concatenate([jnp.asarray(gait.q[0]), jnp.asarray(gait.v[0])])

    def sites(q):
        return hm.all_sites(robot.opt, hm.forward_kinematics(robot.opt, q)).pos

    h = lambda q: sites(q)[prob.site_sw, 2]

    def flow_to_guard(q, v):
        """RK4 until a step ends below the guard: (t, q, v) before it, heights at both ends."""

        def cond(c):
            return ~c[3] & (c[4] < 2 * steps)

        def body(c):
            t, q, v, _, k, h0, _ = c
            q1, v1 = rk4(t, q, v, dt)
            h1 = h(q1)
            hit = (t + dt > 0.5 * T) & (h1 < 0.0)
            keep_old = lambda a, b: jnp.where(hit, a, b)
            return (keep_old(t, t + dt), keep_old(q, q1), keep_old(v, v1), hit, k + 1,
                    keep_old(h0, h1), h1)  # fmt: skip

        z = jnp.zeros((), q.dtype)
        c0 = (z, q, v, jnp.asarray(False), jnp.asarray(0), h(q), z)
        t, q, v, _, _, h0, h1 = jax.lax.while_loop(cond, body, c0)
        return t, q, v, h0, h1

    def crossing(t, q, v, h0, h1):
        """State at the guard: sub-step s in [0, dt] with h(rk4(t, q, v, s)) = 0."""
        q0, v0 = jax.lax.stop_gradient((q, v))
        sub = lambda s, q, v: rk4(t, q, v, s)

        def newton(_, s):
            val, ds = jax.jvp(lambda s: h(sub(s, q0, v0)[0]), (s,), (jnp.ones_like(s),))
            return jnp.clip(s - val / ds, 0.0, dt)

        s0 = jax.lax.stop_gradient(dt * h0 / (h0 - h1))
        s = jax.lax.stop_gradient(jax.lax.fori_loop(0, NEWTON_ITERS, newton, s0))
        # one correction with gradients: x_guard = x(s) + ds * dx/ds, ds = -h / h_s
        (qm, vm), (dq, dv) = jax.jvp(lambda s: sub(s, q, v), (s,), (jnp.ones_like(s),))
        dq, dv = jax.lax.stop_gradient((dq, dv))
        hm_, dh = jax.jvp(h, (qm,), (dq,))
        ds = -hm_ / jax.lax.stop_gradient(dh)
        return t + s + ds, qm + ds * dq, vm + ds * dv

    def P(x_r):
        x = x_nom.at[keep].set(x_r)
        t, q, v = crossing(*flow_to_guard(x[:n], x[n:]))
        imp = hybrid.impact_map(robot, q, v, prob.swing.side)
        q_new, v_new = S @ q, S @ imp.v_plus
        p_st = sites(q_new)[prob.site_st]  # the new stance foot to the origin (translation)
        q_new = q_new.at[hb].add(-p_st[: len(hb)] if len(hb) == 2 else -p_st[0])
        return jnp.concatenate([q_new, v_new])[keep], t

    return ReturnMap(P, x_nom[keep], keep, x_nom, phase)


def constraint_basis(prob, rm: ReturnMap, x_r: jnp.ndarray) -> np.ndarray:
    """(n_r, dim Z) orthonormal basis of the tangent space of the post-impact set Z at x_r:
    the null space of the Jacobian of [stance height, loop residuals, J_c v, J_l v]."""
    robot, n = prob.robot, prob.robot.opt.nv

    def c(x_r):
        x = rm.x_full.at[rm.keep].set(x_r)
        q, v = x[:n], x[n:]
        opt = robot.opt.astype(q.dtype)
        kin = hm.forward_kinematics(opt, q)
        s = hm.all_sites(opt, kin)
        lp = loops_from_kinematics(opt, kin)
        Jc = s.jac[prob.site_st][prob.rows_c]
        return jnp.concatenate([s.pos[prob.site_st][2:3], lp.residual, Jc @ v, lp.jac @ v])

    C = np.asarray(jax.jit(jax.jacfwd(c))(x_r))
    _, sv, Vt = np.linalg.svd(C)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    return Vt[rank:].T


def floquet(prob, gait, phase: str = "time", gains: OutputGains | None = None,
            steps: int = 1000, newton_iters: int | None = None,
            maps: tuple[ReturnMap, CompiledMap] | None = None) -> Floquet:  # fmt: skip
    """Floquet multipliers of ``gait``'s closed loop (see the module notes). The fixed point
    is the gait's own post-impact state (time phase: the collocated orbit, to the scheme's
    accuracy) after ``newton_iters`` Newton steps on P(x) = x (default 0 for the time
    phase, 4 for the state phase, whose orbit is not exactly the collocated one). ``maps``:
    a return map and its compiled functions to reuse (then phase, gains, steps are theirs)."""
    if maps is None:
        rm = return_map(prob, gait, phase, gains, steps)
        maps = (rm, compile_map(rm))
    rm, (P, DP_fn) = maps
    x = rm.x_star
    iters = (0 if rm.phase == "time" else 4) if newton_iters is None else newton_iters
    eye = np.eye(x.shape[0])
    for _ in range(iters):
        r = np.asarray(P(x)[0]) - np.asarray(x)
        x = x - jnp.asarray(np.linalg.solve(np.asarray(DP_fn(x)) - eye, r))
    x1, t_imp = P(x)
    DP = np.asarray(DP_fn(x))
    Z = constraint_basis(prob, rm, x)
    A = Z.T @ DP @ Z
    by_mag = lambda e: e[np.argsort(-np.abs(e))]
    return Floquet(
        multipliers=by_mag(np.linalg.eigvals(A)),
        all_multipliers=by_mag(np.linalg.eigvals(DP)),
        DP=DP,
        x_fixed=np.asarray(x),
        fixed_point_error=float(np.abs(np.asarray(x1) - np.asarray(x)).max()),
        invariance_error=float(np.abs(DP @ Z - Z @ A).max()),
        t_impact=float(t_imp),
    )
