"""Initial guesses: a generic one that needs no earlier gait, and warm starts.

The generic guess is an interpolated motion: at every node, inverse kinematics (damped
Gauss-Newton, vmapped over nodes) places the stance foot at the origin, the swing foot on a
path from one step behind to one step ahead lifted by the clearance, and the base on a
straight line at its nominal height and orientation, loops closed; velocities and
accelerations come from a Bezier fit of the node values over the phase, torques and contact
forces from the dynamics (least squares), alpha from a Bezier fit of the outputs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import hzdjax.hzd.curves as bz
from hzdjax import hybrid
from hzdjax import model as hm
from hzdjax.collocation.gait import Gait, GaitProblem
from hzdjax.model.dynamics import loops_from_kinematics
from hzdjax.xla_cpu import after


def _ik_residual(prob: GaitProblem, q, target):
    """Task residuals: stance pose, swing pose, base position/orientation, loops."""
    robot, opt = prob.robot, prob.robot.opt
    kin = hm.forward_kinematics(opt, q)
    s = hm.all_sites(opt, kin)
    p_st, R_st = s.pos[prob.site_st], s.mat[prob.site_st]
    p_sw, R_sw = s.pos[prob.site_sw], s.mat[prob.site_sw]
    sw_target, base_xz = target[:3], target[3:]
    r = [p_st[np.array([0, 2]) if prob.planar else np.arange(3)]]
    r.append((p_sw - sw_target)[np.array([0, 2])] if prob.planar else p_sw - sw_target)
    if prob.stance.type == "flat":
        r += [hybrid.rotation_error(R_st), hybrid.rotation_error(R_sw)]
    nb = 3 if prob.planar else 6
    base_ref = jnp.asarray(robot.q_nominal[:nb], q.dtype)
    # base on its line (x; y between the feet), orientation nominal; height nominal, weakly,
    # so that long steps lower the hips instead of pulling the feet off their targets
    if prob.planar:
        r += [0.3 * (q[0:1] - base_xz[0:1]), 0.3 * (q[1:2] - base_ref[1:2]), q[2:3] - base_ref[2:3]]
    else:
        r += [0.3 * (q[0:2] - base_xz[0:2]), 0.3 * (q[2:3] - base_ref[2:3]), q[3:6] - base_ref[3:6]]
    r.append(loops_from_kinematics(opt.astype(q.dtype), kin).residual * 10.0)
    return jnp.concatenate(r)


def _ik(prob: GaitProblem, target, q_init, iters: int = 40, damping: float = 1e-3):
    q_nom = jnp.asarray(prob.robot.q_nominal)

    def step(_, q):
        r = _ik_residual(prob, q, target)
        J = jax.jacfwd(_ik_residual, argnums=1)(prob, q, target)
        # damped least squares with a weak pull towards the nominal joint angles
        A = J.T @ J + damping * jnp.eye(q.shape[0])
        rhs = J.T @ r + damping * (q - q_nom) * 0.1
        return q - jnp.linalg.solve(A, rhs)

    return jax.lax.fori_loop(0, iters, step, q_init)


def generic_guess(prob: GaitProblem, p) -> np.ndarray:
    """Flat initial guess for targets ``p`` (see :meth:`GaitProblem.targets`)."""
    return np.asarray(_generic_guess_jit(prob)(jnp.asarray(p)))


def generic_guess_batch(prob: GaitProblem, P, pad_to: int | None = None) -> np.ndarray:
    """(B, n) generic guesses for a batch of targets P (B, 4), in one vmapped call (on the
    CPU, in calls of at most CPU_GUESS_BATCH); with ``pad_to``, the call is padded to that
    many rows (batches of different sizes then share one compiled program) and the B guesses
    returned."""
    key = ("batch", id(prob))
    if key not in _CACHE:
        _CACHE[key] = (prob, jax.jit(jax.vmap(lambda p: _generic_guess(prob, p))))
    P = np.asarray(P)
    B = P.shape[0]
    n, g = max(B, pad_to or B), CPU_GUESS_BATCH
    cpu = jax.default_backend() == "cpu" and n > g
    if cpu:
        # on the CPU in batches of g, one program for all: jax 0.10.2's CPU backend hung
        # on the batch of 121 Digit guesses (every thread of the process idle, three runs
        # of three, 2026-12-21). The cause, found 2026-12-25 (a batch of 9 hung too): two
        # LAPACK calls at once (hzdjax.xla_cpu), now ordered (below); the batches of g
        # stay, one program for any grid. A guess differs from the whole batch's by
        # rounding only (its lane moves its last bit)
        n = -(-n // g) * g
    P = np.concatenate([P, np.repeat(P[-1:], n - B, 0)])
    f = _CACHE[key][1]
    step = g if cpu else n
    Z = [np.asarray(f(jnp.asarray(P[i : i + step]))) for i in range(0, n, step)]
    return np.concatenate(Z)[:B]


CPU_GUESS_BATCH = 11  # the largest batch of guesses computed in one call on the CPU


_CACHE: dict = {}


def _generic_guess_jit(prob: GaitProblem):
    if id(prob) not in _CACHE:
        _CACHE[id(prob)] = (prob, jax.jit(lambda p: _generic_guess(prob, p)))
    return _CACHE[id(prob)][1]


def _generic_guess(prob: GaitProblem, p):
    robot = prob.robot
    L, speed, W, clear = p[0], p[1], p[2], p[3]
    T = L / speed
    tau_np = np.linspace(0.0, 1.0, prob.n_nodes)
    tau = jnp.asarray(tau_np)
    side = -1.0 if prob.config.stance == "left" else 1.0
    # swing foot from -L to +L (smooth), lifted by a sine arc; base from -L/2 to +L/2
    s = 0.5 - 0.5 * jnp.cos(jnp.pi * tau)
    sw_x = -L + 2 * L * s
    sw_y = jnp.where(prob.planar, 0.0, side * W) * jnp.ones_like(tau)
    sw_z = clear * jnp.sin(jnp.pi * tau) * 1.2
    base_x = -0.5 * L + L * tau
    base_y = 0.5 * side * W * jnp.ones_like(tau)
    targets = jnp.stack([sw_x, sw_y, sw_z, base_x, base_y], 1)
    q0 = jnp.asarray(robot.q_nominal)
    Q = jax.vmap(lambda t: _ik(prob, t, q0))(targets)
    # velocities and accelerations from a smooth fit of q over the phase; the fits' basis
    # matrices are constants, so their least squares are products with pseudo-inverses
    # made here (no LAPACK call in the program beside the IK's: see below)
    deg = min(7, prob.n_nodes - 1)
    coef = _basis_pinv(deg, tau_np) @ Q  # (deg+1, n)
    V = bz.basis_derivative(deg, tau, 1) @ coef / T
    Acc = bz.basis_derivative(deg, tau, 2) @ coef / T**2
    alpha = (_basis_pinv(prob.config.degree, tau_np) @ Q[:, prob.out_idx]).T
    imp = hybrid.impact_map(robot, Q[-1], V[-1], prob.swing.side)
    # the forces' least squares (an SVD) after the impact's solve (an LU), not beside it:
    # two LAPACK calls at once hang jaxlib 0.10's CPU runtime on a 2-core machine
    # (hzdjax.xla_cpu; tests/test_gait.py checks the program's order)
    Q = after(Q, imp.impulse)
    U, LC, LL = jax.vmap(lambda q, v, a: _forces(prob, q, v, a))(Q, V, Acc)
    gait = Gait(
        t=tau * T, q=Q, v=V, a=Acc, u=U, lam_c=LC, lam_l=LL, T=T, alpha=alpha,
        impulse=imp.impulse,
    )  # fmt: skip
    return prob.pack(gait)


def _basis_pinv(degree: int, tau: np.ndarray) -> jnp.ndarray:
    """The pseudo-inverse of the Bezier basis matrix at phases ``tau`` (constants), made
    with numpy while tracing."""
    with jax.ensure_compile_time_eval():
        A = np.asarray(bz.basis(degree, tau))
    return jnp.asarray(np.linalg.pinv(A))


def _forces(prob: GaitProblem, q, v, a):
    """Torques and constraint forces that best explain (q, v, a): least squares of
    [B, J_c^T, J_l^T] [u; lam_c; lam_l] = M a + h."""
    robot, opt = prob.robot, prob.robot.opt
    kin = hm.forward_kinematics(opt, q)
    tau = hm.inverse_dynamics(opt, q, v, a)
    Jc = hm.all_sites(opt, kin).jac[prob.site_st][prob.rows_c]
    Jl = loops_from_kinematics(opt.astype(q.dtype), kin).jac
    Amat = jnp.concatenate([jnp.asarray(robot.B), Jc.T, Jl.T], 1)
    sol = jnp.linalg.lstsq(Amat, tau)[0]
    nu, nc = robot.nu, len(prob.rows_c)
    return sol[:nu], sol[nu : nu + nc], sol[nu + nc :]
