"""The whole-body QP controller (:mod:`hzdjax.sim.wbc`) walking a gait: single support on
the stance foot, the gait's references from the HZD controller's phase, touchdown detection
and mirrored stance switching (:mod:`hzdjax.sim.control`), as a rollout step for
:func:`hzdjax.sim.rollout.make_rollout` (``hzdjax validate DIR --controller wbc``).

At every physics step: the touchdown check and the phase tau (the SimSetup's ControlConfig:
state or time phase), the outputs' references r, dr/dt and d2r/dt2 = B''(tau) (dtau/dt)^2
(mirrored in right stance; the arms hold their angles; the controller's swing-foot
placement offset added, ``ControlConfig.placement_gain``), the gait's torso orientation at tau
(base roll, pitch, yaw; roll and yaw mirrored in right stance). The QP is the standing one
with the swing foot's rows and forces removed::

    x = [qdd (nv), tau (nu), f (1 foot x 4 corners x 3), lam]
    M qdd + qfrc_bias - qfrc_passive = S' tau + Jc_st' f + J_h' lam
    J_st qdd + Jdot_st qd = 0          (the stance foot stays flat)
    loop closures, rigid springs       (as standing)

tasks: torso orientation (w_torso; PD towards the gait's torso), torso height (w_walk_height,
kp_height / kd_height; towards the gait's base height at tau), the torso's horizontal motion
(w_walk_xy, kp_walk_xy / kd_walk_xy: the gait's acceleration plus PD on its position over the
stance foot and its velocity, :func:`base_xy_accel`; the stance foot's centre of pressure
steers the pendulum inside the step, where foot placement acts only once a step: on Digit
a 1 s step fell after 2 steps without it and walks 20 with it; a heavier weight, 100, made a
0.23 s step speed up and fall), the actuated joints
(w_track; qdd -> d2r + kp_track (r - q) + kd_track (dr - qd)), centroidal angular
momentum damping (w_momentum), the torques' regularisation centred on the gait's torques
at the phase (w_tau_ff; the feedforward the PD controller adds: without it the QP's least
torques put the centre of pressure on the toe where the gait has it near the heel, and the
base decelerates); inequalities: the stance corners' friction pyramids and torque limits.
The torso task outweighs the joints': the stance leg gives way to keep the torso on the
gait's (the sim's leaf springs deflect under load, the gait's model has none).
Touchdown is instantaneous here: no double-support phase, no impact map in the QP.

The same update (:func:`walk_control`) runs inside MJX's physics step (:func:`make_walk_step`,
sharing the step's forward pass) and as a controller of a MuJoCo C loop
(:func:`make_walk_controller`: MJX's fwd_position and fwd_velocity from the sensed qpos and
qvel, on whatever backend it is jitted for; :func:`hzdjax.sim.rollout.rollout_c`'s
``ctl_fn``, benchmarks/bench_rollout.py's C workers).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from mujoco import mjx

import hzdjax.hzd.curves as bz
import hzdjax.sim.control as C
import hzdjax.sim.wbc as W


class WalkTarget(NamedTuple):
    stance: jnp.ndarray  # () int, C.LEFT or C.RIGHT
    torso_quat: jnp.ndarray  # (4,) desired torso orientation (w, x, y, z), world
    q_ref: jnp.ndarray  # (nu,) desired angles of every sim actuator's joint (rad)
    dq_ref: jnp.ndarray  # (nu,)
    ddq_ref: jnp.ndarray  # (nu,)
    height: jnp.ndarray  # (2,) desired torso height (m) and its rate (m/s), world
    tau_ff: jnp.ndarray  # (nu,) the gait's joint-side torques at the phase (held joints: 0)
    a_xy: jnp.ndarray = jnp.zeros(2)  # (2,) desired horizontal torso acceleration, world


def walk_qp(w: W.Wbc, cfg: W.WbcConfig, m: mjx.Model, d: mjx.Data, t: WalkTarget) -> W.Terms:
    """The single-support QP at the state of ``d`` (fwd_position and fwd_velocity done)."""
    lay = W._layout(w, feet=1)
    k = W.kinematics(w, m, d)
    tb = w.sim.torso_body
    torso = W.point_jac(w, k, d.xpos[tb], tb)
    cen = W.centroidal_rows(w, m, k, d)
    Jc, feet = W.contact_rows(w, k, d)
    left = t.stance == C.LEFT
    n = W.N_CORNERS * 3
    Jc_st = jnp.where(left, Jc[:n], Jc[n:])
    feet_st = W.Rows(jnp.where(left, feet.J[:6], feet.J[6:]),
                     jnp.where(left, feet.bias[:6], feet.bias[6:]))  # fmt: skip
    loops, r_loop = W.loop_rows(w, k, d)
    e = W._quat_err(d.xquat[tb], t.torso_quat)
    omega = torso.Jr @ d.qvel
    tasks = [
        (cfg.w_torso, W.Rows(torso.Jr, torso.ar), -cfg.kp_torso * e - cfg.kd_torso * omega),
        (cfg.w_momentum, cen.k, -cfg.kd_momentum * cen.h),
    ]
    # the torso's height on the gait's (the sim's leaf springs sag under load)
    z, zd = d.xpos[tb][2], torso.Jp[2] @ d.qvel
    a_z = cfg.kp_height * (t.height[0] - z) + cfg.kd_height * (t.height[1] - zd)
    tasks.append((cfg.w_walk_height, W.Rows(torso.Jp[2:3], torso.ap[2:3]), a_z[None]))
    tasks.append((cfg.w_walk_xy, W.Rows(torso.Jp[:2], torso.ap[:2]), t.a_xy))
    act = jnp.asarray(w.act_dof)
    q, qd = d.qpos[jnp.asarray(w.act_qadr)], d.qvel[act]
    a_joint = t.ddq_ref + cfg.kp_track * (t.q_ref - q) + cfg.kd_track * (t.dq_ref - qd)
    leg = jnp.where(left, jnp.asarray(w.leg[0]), jnp.asarray(w.leg[1]))  # the stance leg's
    w_joint = cfg.w_track + (cfg.w_track_stance - cfg.w_track) * leg
    H, g = W._cost(w, cfg, d, tasks, lay, w_joint, a_joint)
    # the torques' regularisation centred on the gait's (w_tau_ff)
    i_tau = jnp.arange(lay.nv, lay.nv + lay.nu)
    H = H.at[i_tau, i_tau].add(cfg.w_tau_ff)
    g = g.at[i_tau].add(-cfg.w_tau_ff * t.tau_ff)
    A, b = W._equalities(w, cfg, d, mjx.full_m(m, d), Jc_st, feet_st, loops, r_loop, lay)
    Cm, lo, hi = W.inequality_rows(w, cfg, lay, H.dtype)
    return W.Terms(W.QP(H, g, A, b, Cm, lo, hi), jnp.linalg.norm(e), cen.c)


def _quat_zyx(yaw, pitch, roll):
    """Quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll) (the opt model's base)."""
    cy, sy = jnp.cos(yaw / 2), jnp.sin(yaw / 2)
    cp, sp = jnp.cos(pitch / 2), jnp.sin(pitch / 2)
    cr, sr = jnp.cos(roll / 2), jnp.sin(roll / 2)
    return jnp.stack([cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                      cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr])  # fmt: skip


def walk_target(ctl: C.Controller, p: C.ControlParams, stance, tau, dtau, offset=0.0,
                d_offset=0.0) -> WalkTarget:  # fmt: skip
    """References of every sim actuator and the torso at phase tau (see the module notes);
    ``offset`` / ``d_offset``: output offsets as :func:`hzdjax.sim.control.references`."""
    r, dr, u = C.references(ctl, p, stance, tau, dtau, offset, d_offset)
    ddr = bz.bezier(p.alpha, tau, 2) * dtau**2
    right = stance == C.RIGHT
    ddr = jnp.where(right, jnp.asarray(ctl.P, ddr.dtype) @ ddr, ddr)
    held = jnp.asarray(ctl.out_of_act < 0)
    oi = jnp.asarray(np.maximum(ctl.out_of_act, 0))
    ang = jnp.stack([jnp.interp(tau, p.tau_nodes, p.torso_nodes[:, i]) for i in range(3)])
    flip = jnp.where(right, ctl.mirror_y, 1.0)
    hz = jnp.stack([jnp.interp(tau, p.tau_nodes, p.height_nodes[:, i]) for i in range(2)])
    return WalkTarget(
        stance=stance, torso_quat=_quat_zyx(flip * ang[2], ang[1], flip * ang[0]),
        q_ref=jnp.where(held, jnp.asarray(ctl.q_hold, r.dtype), r[oi]),
        dq_ref=jnp.where(held, 0.0, dr[oi]), ddq_ref=jnp.where(held, 0.0, ddr[oi]),
        height=hz, tau_ff=jnp.where(held, 0.0, u[oi]),
    )  # fmt: skip


def base_xy_accel(ctl: C.Controller, cfg: W.WbcConfig, p: C.ControlParams,
                  st: C.ControlState, s: C.Sensed, tau):  # fmt: skip
    """The stance task's horizontal torso acceleration (world x, y): the gait's at phase tau
    plus PD (``kp_walk_xy``, ``kd_walk_xy``) on the torso's position relative to the stance
    foot and on its velocity against the gait's; right stance seen in the mirrored world.
    Under the state phase the sagittal position is the phase itself: its error is ~0 and the
    task damps the speed error inside the step (the pendulum diverges as exp(lambda t): on a
    step of 1.5 s the error grows ~100-fold before the next foot placement can act)."""
    sign = C.stance_sign(ctl, st)
    rel, v = C.base_over_stance(sign, st, s), sign * s.qvel[:2]
    a = (C.at_phase(p, tau, p.a_nodes) + cfg.kp_walk_xy * (C.at_phase(p, tau, p.p_nodes) - rel)
         + cfg.kd_walk_xy * (C.at_phase(p, tau, p.v_nodes) - v))  # fmt: skip
    return sign * a


def walk_control(w: W.Wbc, ctl: C.Controller, cfg: W.WbcConfig, m: mjx.Model, d: mjx.Data,
                 p: C.ControlParams, cs: C.ControlState, s: C.Sensed):  # fmt: skip
    """One update of the walking QP at the state of ``d`` (fwd_position and fwd_velocity
    done; ``s`` the sensed quantities) -> (ControlState, ctrl (nu,), ControlInfo)."""
    cs, td = C.detect_touchdown(ctl, p, cs, s)
    tau, dtau = C._phase(ctl, p, cs, s)
    offset, d_offset = C._placement(ctl, p, cs, s, tau, dtau)
    t = walk_target(ctl, p, cs.stance, tau, dtau, offset, d_offset)
    t = t._replace(a_xy=base_xy_accel(ctl, cfg, p, cs, s, tau))
    ctrl, wi = W.solve_terms(w, walk_qp(w, cfg, m, d, t), W._layout(w, feet=1))
    out = jnp.asarray(ctl.sim_of_out)
    err = s.qpos[jnp.asarray(ctl.act_qadr)][out] - t.q_ref[out]
    info = C.ControlInfo(tau=tau, error=err, saturated=wi.saturated, touchdown=td, ctrl=ctrl)
    return cs, ctrl, info


def make_walk_step(w: W.Wbc, ctl: C.Controller, cfg: W.WbcConfig | None = None):
    """A rollout step (m, d, params, state, observed, xfrc) -> (d, state, ControlInfo) for
    :func:`hzdjax.sim.rollout.make_rollout`: touchdown and phase from ``ctl`` (the
    SimSetup's controller), the walking QP, one physics step."""
    cfg = w.config if cfg is None else cfg

    def step(m, d, p: C.ControlParams, cs: C.ControlState, ob, xfrc):
        def ctrl_fn(dd):
            cs_new, ctrl, info = walk_control(w, ctl, cfg, m, dd, p, cs, ob.sensed)
            return ctrl, (cs_new, info)

        d, (cs_new, info) = W.controlled_step(w, m, d, ctrl_fn, xfrc)
        return d, cs_new, info  # info.ctrl: what the step sent (tau / gear, clipped)

    return step


def make_walk_controller(w: W.Wbc, ctl: C.Controller, cfg: W.WbcConfig | None = None):
    """The walking QP as a controller of a MuJoCo C loop: (params, state, Sensed) ->
    (state, ctrl, ControlInfo), like :func:`hzdjax.sim.control.control` (jit and vmap it).
    It computes the model quantities it needs (MJX's fwd_position and fwd_velocity) from
    the sensed qpos and qvel, as a controller on the robot would."""
    cfg = w.config if cfg is None else cfg
    mx = w.sim.mx

    def controller(p: C.ControlParams, cs: C.ControlState, s: C.Sensed):
        d = mjx.make_data(mx).replace(qpos=s.qpos, qvel=s.qvel)
        d = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
        return walk_control(w, ctl, cfg, mx, d, p, cs, s)

    return controller
