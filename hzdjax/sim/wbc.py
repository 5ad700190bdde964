"""A whole-body QP controller (WBC) for Digit standing in double support, in MJX (the standing
state and batched standing rollouts under pushes: :mod:`hzdjax.sim.stand`).

At every physics step the controller reads MJX's own quantities of the current state (after
``fwd_position`` and ``fwd_velocity``: the dense joint-space mass matrix, ``qfrc_bias``,
``qfrc_passive`` (springs, damping), ``cdof``, ``cdof_dot``, ``cvel``) and solves one dense
QP (:func:`hzdjax.solver.qp.solve_qp`) in::

    x = [qdd (nv), tau (nu), f (2 feet x 4 corners x 3), lam (3 per connect + 1 per spring)]

qdd the sim model's accelerations (all of Digit's 54 dofs: base, legs, rods, springs,
arms), tau the joint-side motor torques, f world-frame forces at the corners of each sole
(robot.yaml's support rectangle), lam the forces of the loop-closing ``connect`` equalities
(Achilles and toe rods; kept as unknowns, not projected out) and the reaction torques of the
springs (joints with stiffness: Digit's shin and heel leaf springs).

Equalities::

    M qdd + qfrc_bias - qfrc_passive = S' tau + sum_i Jp_i' f_i + J_h' lam   (nv rows)
    J_foot qdd + Jdot_foot qd = -kd_contact J_foot qd      (6 per foot: the flat feet stay)
    J_l qdd + Jdot_l qd = -kp_loop r_l - kd_loop J_l qd    (3 per connect: loop closure)
    qdd_s = 0                                              (1 per spring)
    J_h = [J_l; S_s]

The springs are held rigid at their current deflection (their torque k (q - q_rest) stays in
qfrc_passive, the QP adds a reaction). With free springs the acceleration-level QP is
infeasible whenever a spring is far from equilibrium (at Digit's keyframe the springs are at
rest under load: no bounded motor torque balances the heel springs' 108 Nm), and measured
from a settled start it fell under a 100 N lateral push the rigid model survives; a damping
term -kd qd_s in the spring rows made the QP chase the springs' ringing (foot forces
chattering by ~100 N from one 10 ms sample to the next). The Baumgarte gains kd_contact,
kp_loop, kd_loop default to 0: MuJoCo's soft constraints already stabilise the feet and the
loops, and nonzero values fight them the same way.

Inequalities: per corner the 4-facet friction pyramid |f_x|, |f_y| <= mu f_z and
f_z >= fz_min (mu = friction_scale x the robot's friction; 1/sqrt(2) puts the pyramid inside
the cone), which also keeps each foot's centre of pressure inside its sole; torque limits
|tau| <= |gear| x ctrlrange. Cost: weighted squared errors of task accelerations (torso
orientation PD, CoM horizontal and height PD, centroidal angular momentum damping, posture PD
of the actuated joints towards the nominal pose) plus |tau|^2, |f|^2, |qdd|^2, |lam|^2
regularisation. Output: ctrl = tau / gear (Digit's motors are motor-side: joint torque =
gear x ctrl), clipped to ctrlrange.

Not modelled by the QP: MuJoCo's dry friction (frictionloss, 0.5-2 Nm on every motor), joint
limits, the softness of contacts and loops, the implicit integration of joint damping.

Jacobians and Jdot qd are MuJoCo's (mj_jac / mj_jacDot: com-based dof motions, cdof_dot
with the correction for quaternion dofs) with static ancestor masks.

Notation: Jp, Jr (3, nv) translational / rotational Jacobians, world frame; a "bias" is
Jdot qd, the acceleration at qdd = 0; offsets are from the root's subtree centre of mass.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import hzdjax.sim.rollout as ro
from hzdjax.errors import ConfigError, ModelError
from hzdjax.robot import Robot
from hzdjax.solver.qp import QPOptions, QPResiduals, solve_qp

N_CORNERS = 4  # support points per foot
ROWS_PER_CORNER = 5  # 4 pyramid facets + f_z >= fz_min


class WbcConfig(NamedTuple):
    """Gains (kp 1/s^2, kd 1/s) and weights; a pytree of floats (trace it to sweep it)."""

    kp_torso: float = 200.0
    kd_torso: float = 30.0
    kp_com: float = 100.0  # horizontal CoM
    kd_com: float = 20.0
    kp_height: float = 100.0  # CoM height
    kd_height: float = 20.0
    kd_momentum: float = 10.0  # k_dot = -kd k, centroidal angular momentum k
    kp_posture: float = 100.0  # actuated joints towards the nominal pose
    kd_posture: float = 20.0
    # Baumgarte terms of the hard rows (0: see the module notes)
    kd_contact: float = 0.0  # foot velocity -> 0
    kp_loop: float = 0.0  # connect residual -> 0
    kd_loop: float = 0.0
    w_torso: float = 10.0
    w_com: float = 10.0
    w_height: float = 10.0
    w_momentum: float = 0.01
    w_posture: float = 0.01  # low: in double support the torso and CoM tasks fix the legs
    # walking (hzdjax.sim.wbc_walk): the actuated joints track the gait's references,
    # qdd -> ddr + kp (r - q) + kd (dr - qd), under the torso task (w_torso)
    kp_track: float = 400.0
    kd_track: float = 40.0
    w_track: float = 1.0
    w_track_stance: float = 1.0  # walking: the stance leg's joints' tracking weight (w_track's)
    w_walk_height: float = 10.0  # walking: the torso's height task (0: none)
    w_tau_ff: float = 0.1  # walking: the torques towards the gait's at the phase (0: none)
    w_walk_xy: float = 10.0  # walking: the torso's horizontal motion on the gait's (0: none)
    kp_walk_xy: float = 10.0
    kd_walk_xy: float = 5.0
    w_qdd: float = 1e-5
    w_tau: float = 1e-3
    w_force: float = 1e-4
    w_lam: float = 1e-8
    friction_scale: float = 0.7071067811865476  # pyramid mu / the robot's friction
    fz_min: float = 0.0  # N, per corner


class WbcTarget(NamedTuple):
    torso_quat: jnp.ndarray  # (4,) desired torso orientation (w, x, y, z), world
    com: jnp.ndarray  # (3,) desired centre of mass, world (m)
    q_posture: jnp.ndarray  # (nu,) desired angles of the actuated joints (rad)


class WbcInfo(NamedTuple):
    status: jnp.ndarray  # () int, the QP's Status
    iterations: jnp.ndarray  # () int
    residuals: QPResiduals
    qdd: jnp.ndarray  # (nv,) the QP's accelerations
    tau: jnp.ndarray  # (nu,) joint-side torques of the QP (Nm)
    force: jnp.ndarray  # (2, 4, 3) corner forces, world (N)
    lam: jnp.ndarray  # (nh,) connect forces (N) and rigid-spring reaction torques (Nm)
    torso_error: jnp.ndarray  # () torso orientation error angle (rad)
    com: jnp.ndarray  # (3,) centre of mass (m)
    saturated: jnp.ndarray  # (nu,) bool, ctrl clipped


@dataclasses.dataclass(frozen=True)
class Wbc:
    """Static structure of the controller for one robot (indices, masks, geometry)."""

    robot: Robot
    sim: ro.SimSetup  # the sim model in MJX, torso body, perturbation helpers
    config: WbcConfig
    qp: QPOptions
    act_dof: np.ndarray  # (nu,) dof of each actuator
    act_qadr: np.ndarray  # (nu,) qpos address of each actuator's joint
    gear: np.ndarray  # (nu,)
    tau_max: np.ndarray  # (nu,) joint-side torque limits (Nm)
    ctrl_lo: np.ndarray  # (nu,)
    ctrl_hi: np.ndarray
    foot_body: tuple[int, int]  # left, right
    foot_site: tuple[int, int]
    corners: np.ndarray  # (2, 4, 3) support corners in the foot site frames (m)
    loop_body: np.ndarray  # (nl, 2) body1, body2 of each connect
    loop_anchor: np.ndarray  # (nl, 2, 3) anchors in those bodies' frames
    spring_dof: np.ndarray  # (ns,) dofs of the joints with stiffness, held rigid
    anc: np.ndarray  # (nbody, nv) 1 where the dof moves the body (ancestor-or-self)
    body_root: np.ndarray  # (nbody,) root body (the subtree whose com cdof refers to)
    quat_dof: np.ndarray  # (nv,) bool, rotational dofs of ball / free joints
    friction: float  # the robot's friction coefficient
    leg: np.ndarray  # (2, nu) 1 where the actuator's joint is in the left / right leg

    @property
    def nv(self) -> int:
        return self.robot.sim_mj.nv

    @property
    def nu(self) -> int:
        return len(self.act_dof)

    @property
    def nl(self) -> int:
        return len(self.loop_body)

    @property
    def nh(self) -> int:
        return 3 * self.nl + len(self.spring_dof)

    @property
    def nf(self) -> int:
        return 2 * N_CORNERS * 3


# ---- setup ---------------------------------------------------------------------------------
def _check_model(robot: Robot) -> None:
    m, src = robot.sim_mj, robot.mjcf_path
    if robot.base != "free":
        raise ModelError(robot.path, "base", "the WBC needs a free-floating base")
    for side in ("left", "right"):
        if robot.contacts[side].type != "flat":
            raise ModelError(robot.path, f"contacts.{side}.type", "the WBC needs flat feet")
    J = mujoco.mjtJoint
    for a in range(m.nu):
        motor = (int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
                 and int(m.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
                 and int(m.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)
                 and int(m.actuator_dyntype[a]) == int(mujoco.mjtDyn.mjDYN_NONE)
                 and m.actuator_gainprm[a, 0] == 1.0)  # fmt: skip
        jt = int(m.jnt_type[m.actuator_trnid[a, 0]]) if motor else -1
        if jt not in (int(J.mjJNT_HINGE), int(J.mjJNT_SLIDE)):
            raise ModelError(src, f"actuator {m.actuator(a).name!r}", "the WBC supports "
                             "<motor> on a hinge or slide joint only")  # fmt: skip
    for e in range(m.neq):
        if int(m.eq_type[e]) != int(mujoco.mjtEq.mjEQ_CONNECT) or m.eq_obj1id[e] < 0:
            raise ModelError(src, f"equality {m.equality(e).name!r}",
                             "the WBC supports body <connect> equalities only")  # fmt: skip


def _ancestors(m: mujoco.MjModel) -> np.ndarray:
    anc = np.zeros((m.nbody, m.nv))
    for b in range(m.nbody):
        chain, k = set(), b
        while k > 0:
            chain.add(k)
            k = int(m.body_parentid[k])
        anc[b] = [int(m.dof_bodyid[i]) in chain for i in range(m.nv)]
    return anc


def check_config(cfg: WbcConfig) -> None:
    """Reject gains and weights the QP cannot use (ConfigError naming the field)."""
    for name, val in cfg._asdict().items():
        if not np.isfinite(val) or val < 0:
            raise ConfigError(None, f"WbcConfig.{name}", f"must be finite and >= 0, got {val}")
    for name in ("w_qdd", "w_tau", "w_force", "w_lam"):  # they make the QP strictly convex
        if getattr(cfg, name) <= 0:
            raise ConfigError(None, f"WbcConfig.{name}", "regularisation weight must be > 0")
    if not 0 < cfg.friction_scale <= 1:
        raise ConfigError(None, "WbcConfig.friction_scale", "must be in (0, 1]")


def _corners(robot: Robot) -> np.ndarray:
    """(2, 4, 3) sole corners in the foot site frames (robot.yaml half-sizes)."""
    signs = ((1, 1), (1, -1), (-1, 1), (-1, -1))
    return np.array([[[a * c.half_length, b * c.half_width, 0.0] for a, b in signs]
                     for c in (robot.contacts["left"], robot.contacts["right"])])  # fmt: skip


def _quat_dofs(m: mujoco.MjModel) -> np.ndarray:
    jt = m.jnt_type[m.dof_jntid]
    rot_free = (jt == int(mujoco.mjtJoint.mjJNT_FREE)) & (
        np.arange(m.nv) >= m.jnt_dofadr[m.dof_jntid] + 3
    )
    return (jt == int(mujoco.mjtJoint.mjJNT_BALL)) | rot_free


QP_DEFAULT = QPOptions(max_iter=30, tol=1e-8)  # make_wbc's QP settings


def make_wbc(robot: Robot, config: WbcConfig | None = None,
             qp: QPOptions | None = None) -> Wbc:  # fmt: skip
    """The controller's static structure for ``robot`` (Digit: robot.yaml's flat feet).
    QP default: 30 iterations at most, relative tolerance 1e-8."""
    _check_model(robot)
    config = config or WbcConfig()
    check_config(config)
    m = robot.sim_mj
    gear, jnt = m.actuator_gear[:, 0].copy(), m.actuator_trnid[:, 0]
    lo = np.where(m.actuator_ctrllimited > 0, m.actuator_ctrlrange[:, 0], -np.inf)
    hi = np.where(m.actuator_ctrllimited > 0, m.actuator_ctrlrange[:, 1], np.inf)
    sites = tuple(int(m.site(robot.contacts[s].site).id) for s in ("left", "right"))
    return Wbc(
        robot=robot, sim=ro.setup(robot), config=config,
        qp=qp or QP_DEFAULT, act_dof=m.jnt_dofadr[jnt].copy(),
        act_qadr=m.jnt_qposadr[jnt].copy(), gear=gear,
        tau_max=np.abs(gear) * np.maximum(np.abs(lo), np.abs(hi)), ctrl_lo=lo, ctrl_hi=hi,
        foot_body=tuple(int(m.site_bodyid[s]) for s in sites), foot_site=sites,
        corners=_corners(robot), loop_body=np.stack([m.eq_obj1id, m.eq_obj2id], 1),
        loop_anchor=m.eq_data[:, :6].reshape(m.neq, 2, 3).copy(),
        spring_dof=m.jnt_dofadr[np.flatnonzero(m.jnt_stiffness > 0)].copy(), anc=_ancestors(m),
        body_root=m.body_rootid.copy(), quat_dof=_quat_dofs(m), friction=float(robot.friction),
        leg=_legs(m, jnt, sites),
    )  # fmt: skip


def _legs(m: mujoco.MjModel, jnt: np.ndarray, sites) -> np.ndarray:
    """(2, nu): 1 where actuator a's joint lies in the leg of the left / right foot site: the
    subtree of the foot's ancestor just below the floating base's body (the rods and the motors
    of a closed-chain leg included; arms and the base in neither)."""

    def top(b: int) -> int:  # b's ancestor just below the base (the base itself for the base)
        while int(m.body_parentid[b]) not in (int(m.body_rootid[b]), 0):
            b = int(m.body_parentid[b])
        return b

    tops = [top(int(b)) for b in m.jnt_bodyid[jnt]]
    return np.array([[float(t == top(int(m.site_bodyid[s]))) for t in tops] for s in sites])


# ---- kinematics: Jacobians and Jdot qd of points on bodies ----------------------------------
class Kin(NamedTuple):
    """Per-step kinematic quantities shared by every point."""

    cdof: jnp.ndarray  # (nv, 6) com-based dof motions [ang; lin]
    bias: jnp.ndarray  # (nbody, 6) sum over the body's dofs of cdof_dot_i qd_i
    cvel: jnp.ndarray  # (nbody, 6) body velocities, com-based [ang; lin]
    com_root: jnp.ndarray  # (nbody, 3) subtree com of each body's root


def _motion_cross(u, v):
    """Spatial motion cross product u x v, [ang; lin] (MJX's math.motion_cross)."""
    return jnp.concatenate([jnp.cross(u[:3], v[:3]),
                            jnp.cross(u[3:], v[:3]) + jnp.cross(u[:3], v[3:])])  # fmt: skip


def kinematics(w: Wbc, m: mjx.Model, d: mjx.Data) -> Kin:
    """mj_jacDot's cdof_dot (ball and free rotational dofs: cvel of the dof's own body x
    cdof) summed along each body's ancestor dofs."""
    fix = jax.vmap(_motion_cross)(d.cvel[jnp.asarray(m.dof_bodyid)], d.cdof)
    cd = jnp.where(jnp.asarray(w.quat_dof)[:, None], fix, d.cdof_dot)
    bias = jnp.asarray(w.anc, d.qvel.dtype) @ (cd * d.qvel[:, None])
    return Kin(
        cdof=d.cdof, bias=bias, cvel=d.cvel, com_root=d.subtree_com[jnp.asarray(w.body_root)]
    )


class PointJac(NamedTuple):
    Jp: jnp.ndarray  # (3, nv)
    Jr: jnp.ndarray  # (3, nv)
    ap: jnp.ndarray  # (3,) Jdot_p qd
    ar: jnp.ndarray  # (3,) Jdot_r qd


def point_jac(w: Wbc, k: Kin, p, body) -> PointJac:
    """Jacobians and biases of the world point p (3,) moving with ``body`` (mj_jac,
    mj_jacDot): Jp_i = cdof_i,lin + cdof_i,ang x o, o = p - com_root, over the body's dofs;
    Jdot_p qd = a_lin + a_ang x o + omega x v_p with a = sum cdof_dot_i qd_i."""
    mask = jnp.asarray(w.anc, p.dtype)[body][:, None]
    o = p - k.com_root[body]
    Jp = (mask * (k.cdof[:, 3:] + jnp.cross(k.cdof[:, :3], o))).T
    Jr = (mask * k.cdof[:, :3]).T
    a, v = k.bias[body], k.cvel[body]
    vp = v[3:] + jnp.cross(v[:3], o)
    return PointJac(Jp=Jp, Jr=Jr, ap=a[3:] + jnp.cross(a[:3], o) + jnp.cross(v[:3], vp), ar=a[:3])


# ---- the QP --------------------------------------------------------------------------------
class Rows(NamedTuple):
    """Affine acceleration rows J qdd + bias (k rows)."""

    J: jnp.ndarray  # (k, nv)
    bias: jnp.ndarray  # (k,)


class QP(NamedTuple):
    H: jnp.ndarray
    g: jnp.ndarray
    A: jnp.ndarray
    b: jnp.ndarray
    C: jnp.ndarray
    l: jnp.ndarray
    u: jnp.ndarray


def _corners_world(w: Wbc, d: mjx.Data) -> jnp.ndarray:
    """(2, 4, 3) support corners, world frame."""
    s = jnp.asarray(w.foot_site)
    R, p = d.site_xmat[s], d.site_xpos[s]
    return p[:, None] + jnp.einsum("fij,fcj->fci", R, jnp.asarray(w.corners, p.dtype))


def contact_rows(w: Wbc, k: Kin, d: mjx.Data) -> tuple[jnp.ndarray, Rows]:
    """(Jc (24, nv) corner Jacobians, f order (foot, corner, xyz); the feet's 6D rows)."""
    pts = _corners_world(w, d)
    Jc = jnp.concatenate([
        jax.vmap(lambda p, b=b: point_jac(w, k, p, b).Jp)(pts[i])
        for i, b in enumerate(w.foot_body)
    ]).reshape(w.nf, -1)  # fmt: skip
    sites = zip(w.foot_site, w.foot_body, strict=True)
    feet = [point_jac(w, k, d.site_xpos[s], b) for s, b in sites]
    J = jnp.concatenate([jnp.concatenate([f.Jp, f.Jr]) for f in feet])
    bias = jnp.concatenate([jnp.concatenate([f.ap, f.ar]) for f in feet])
    return Jc, Rows(J, bias)


def loop_rows(w: Wbc, k: Kin, d: mjx.Data) -> tuple[Rows, jnp.ndarray]:
    """(connect rows: J = Jp(p1) - Jp(p2), their residual r = p1 - p2 (3 nl,))."""
    b = jnp.asarray(w.loop_body)
    a = jnp.asarray(w.loop_anchor, d.qpos.dtype)
    p = d.xpos[b] + jnp.einsum("lsij,lsj->lsi", d.xmat[b], a)  # (nl, 2, 3)

    def one(p, b):
        j1, j2 = point_jac(w, k, p[0], b[0]), point_jac(w, k, p[1], b[1])
        return j1.Jp - j2.Jp, j1.ap - j2.ap

    J, bias = jax.vmap(one)(p, b)
    return Rows(J.reshape(3 * w.nl, -1), bias.reshape(-1)), (p[:, 0] - p[:, 1]).reshape(-1)


def _quat_err(q, q_d):
    """Rotation vector of R(q) R(q_d)' (world frame, rad)."""
    w1, v1, w2, v2 = q[0], q[1:], q_d[0], -q_d[1:]  # q * conj(q_d)
    qw = w1 * w2 - v1 @ v2
    qv = w1 * v2 + w2 * v1 + jnp.cross(v1, v2)
    qv = jnp.where(qw < 0, -qv, qv)
    s = jnp.linalg.norm(qv)
    angle = 2.0 * jnp.arctan2(s, jnp.abs(qw))
    return qv * jnp.where(s > 1e-12, angle / jnp.where(s > 1e-12, s, 1.0), 2.0)


class Centroidal(NamedTuple):
    com: Rows  # (3,) CoM acceleration rows
    k: Rows  # (3,) centroidal angular momentum rate rows
    c: jnp.ndarray  # (3,) CoM
    c_dot: jnp.ndarray  # (3,)
    h: jnp.ndarray  # (3,) centroidal angular momentum


def centroidal_rows(w: Wbc, m: mjx.Model, k: Kin, d: mjx.Data) -> Centroidal:
    """c_ddot = sum m_b a_b / M; k_dot = sum m_b (c_b - c) x a_b + I_b omega_dot_b +
    omega_b x I_b omega_b (the -c_dot x M c_dot term vanishes), I_b world-frame inertia."""
    bodies = np.arange(1, m.nbody)
    mass = m.body_mass[bodies]
    pj = jax.vmap(lambda p, b: point_jac(w, k, p, b))(d.xipos[bodies], jnp.asarray(bodies))
    M = mass.sum()
    c = d.subtree_com[0]
    com = Rows(jnp.einsum("b,bij->ij", mass, pj.Jp) / M, mass @ pj.ap / M)
    R = d.ximat[bodies]
    I = jnp.einsum("bij,bj,bkj->bik", R, m.body_inertia[bodies], R)
    r = d.xipos[bodies] - c
    skew = jax.vmap(lambda v: jnp.cross(v[None, :], -jnp.eye(3)))(r)  # skew[b] @ x = r x x
    Jk = jnp.einsum("b,bij,bjn->in", mass, skew, pj.Jp) + jnp.einsum("bij,bjn->in", I, pj.Jr)
    om = pj.Jr @ d.qvel
    ak = (mass[:, None] * jnp.cross(r, pj.ap) + jnp.einsum("bij,bj->bi", I, pj.ar)
          + jnp.cross(om, jnp.einsum("bij,bj->bi", I, om))).sum(0)  # fmt: skip
    return Centroidal(com=com, k=Rows(Jk, ak), c=c, c_dot=com.J @ d.qvel, h=Jk @ d.qvel)


class Layout(NamedTuple):
    """Offsets of the blocks of x = [qdd, tau, f, lam]."""

    nv: int
    nu: int
    nf: int
    nh: int

    @property
    def n(self) -> int:
        return self.nv + self.nu + self.nf + self.nh


def _layout(w: Wbc, feet: int = 2) -> Layout:
    return Layout(w.nv, w.nu, feet * N_CORNERS * 3, w.nh)


def _cost(w: Wbc, cfg: WbcConfig, d: mjx.Data, tasks, lay: Layout, w_joint, a_joint):
    """(H, g) of sum_t w_t |J_t qdd + bias_t - a_t|^2 / 2, the actuated joints' task
    w_joint |qdd[act] - a_joint|^2 / 2 and the regularisation."""
    dt = d.qpos.dtype
    Hq = cfg.w_qdd * jnp.eye(lay.nv, dtype=dt)
    gq = jnp.zeros(lay.nv, dt)
    for wt, rows, a in tasks:
        Hq = Hq + wt * rows.J.T @ rows.J
        gq = gq + wt * rows.J.T @ (rows.bias - a)
    act = jnp.asarray(w.act_dof)
    Hq = Hq.at[act, act].add(w_joint)
    gq = gq.at[act].add(-w_joint * a_joint)
    diag = jnp.concatenate([jnp.full(lay.nu, cfg.w_tau, dt), jnp.full(lay.nf, cfg.w_force, dt),
                            jnp.full(lay.nh, cfg.w_lam, dt)])  # fmt: skip
    H = jnp.zeros((lay.n, lay.n), dt).at[: lay.nv, : lay.nv].set(Hq)
    H = H.at[jnp.arange(lay.nv, lay.n), jnp.arange(lay.nv, lay.n)].set(diag)
    return H, jnp.concatenate([gq, jnp.zeros(lay.n - lay.nv, dt)])


def _tasks(cfg: WbcConfig, d: mjx.Data, target: WbcTarget, torso_quat, torso: PointJac,
           cen: Centroidal):  # fmt: skip
    """(weight, rows, desired acceleration) of the weighted tasks (posture: in _cost)."""
    omega = torso.Jr @ d.qvel
    e = _quat_err(torso_quat, target.torso_quat)
    com_err = target.com - cen.c
    a_com = cfg.kp_com * com_err[:2] - cfg.kd_com * cen.c_dot[:2]
    a_z = cfg.kp_height * com_err[2:] - cfg.kd_height * cen.c_dot[2:]
    return [
        (cfg.w_torso, Rows(torso.Jr, torso.ar), -cfg.kp_torso * e - cfg.kd_torso * omega),
        (cfg.w_com, Rows(cen.com.J[:2], cen.com.bias[:2]), a_com),
        (cfg.w_height, Rows(cen.com.J[2:], cen.com.bias[2:]), a_z),
        (cfg.w_momentum, cen.k, -cfg.kd_momentum * cen.h),
    ]


def inequality_rows(w: Wbc, cfg: WbcConfig, lay: Layout, dt):
    """(C, l, u): the corners' friction pyramids and f_z >= fz_min, torque limits."""
    mu = cfg.friction_scale * w.friction
    per = jnp.array([[1.0, 0.0, -mu], [1.0, 0.0, mu], [0.0, 1.0, -mu], [0.0, 1.0, mu],
                     [0.0, 0.0, 1.0]], dt)  # fmt: skip
    inf = jnp.inf
    lo1 = jnp.array([-inf, 0.0, -inf, 0.0, cfg.fz_min], dt)
    hi1 = jnp.array([0.0, inf, 0.0, inf, inf], dt)
    nc = lay.nf // 3
    Cf = jnp.kron(jnp.eye(nc, dtype=dt), per)  # (5 nc, nf)
    C = jnp.zeros((ROWS_PER_CORNER * nc + lay.nu, lay.n), dt)
    C = C.at[: ROWS_PER_CORNER * nc, lay.nv + lay.nu : lay.nv + lay.nu + lay.nf].set(Cf)
    C = C.at[ROWS_PER_CORNER * nc :, lay.nv : lay.nv + lay.nu].set(jnp.eye(lay.nu, dtype=dt))
    tmax = jnp.asarray(w.tau_max, dt)
    return (
        C,
        jnp.concatenate([jnp.tile(lo1, nc), -tmax]),
        jnp.concatenate([jnp.tile(hi1, nc), tmax]),
    )


def _equalities(w: Wbc, cfg: WbcConfig, d: mjx.Data, M, Jc, feet: Rows, loops: Rows, r_loop,
                lay: Layout):  # fmt: skip
    """(A, b): constrained dynamics, feet, loop closures and rigid springs at the
    acceleration level."""
    dt = M.dtype
    S = jnp.zeros((lay.nv, lay.nu), dt).at[jnp.asarray(w.act_dof), jnp.arange(lay.nu)].set(1.0)
    Ss = _spring_rows(w, dt)
    Jh = jnp.concatenate([loops.J, Ss])
    b_loop = -loops.bias - cfg.kp_loop * r_loop - cfg.kd_loop * (loops.J @ d.qvel)
    bh = jnp.concatenate([b_loop, jnp.zeros(Ss.shape[0], dt)])
    A_dyn = jnp.concatenate([M, -S, -Jc.T, -Jh.T], 1)
    b_dyn = d.qfrc_passive - d.qfrc_bias
    b_feet = -feet.bias - cfg.kd_contact * (feet.J @ d.qvel)
    J = jnp.concatenate([feet.J, Jh])
    A = jnp.concatenate(
        [A_dyn, jnp.concatenate([J, jnp.zeros((J.shape[0], lay.n - lay.nv), dt)], 1)]
    )
    return A, jnp.concatenate([b_dyn, b_feet, bh])


def _spring_rows(w: Wbc, dt) -> jnp.ndarray:
    ns = len(w.spring_dof)
    return jnp.zeros((ns, w.nv), dt).at[jnp.arange(ns), jnp.asarray(w.spring_dof, int)].set(1.0)


class Terms(NamedTuple):
    """The QP of one state and what the controller reports beside it."""

    qp: QP
    torso_error: jnp.ndarray  # () rad
    com: jnp.ndarray  # (3,)


def build_qp(w: Wbc, cfg: WbcConfig, m: mjx.Model, d: mjx.Data, target: WbcTarget) -> Terms:
    """The QP at the state of ``d`` (fwd_position and fwd_velocity done)."""
    lay = _layout(w)
    k = kinematics(w, m, d)
    tb = w.sim.torso_body
    torso = point_jac(w, k, d.xpos[tb], tb)
    cen = centroidal_rows(w, m, k, d)
    Jc, feet = contact_rows(w, k, d)
    loops, r_loop = loop_rows(w, k, d)
    tasks = _tasks(cfg, d, target, d.xquat[tb], torso, cen)
    act = jnp.asarray(w.act_dof)  # posture: qdd[act] -> kp (q* - q) - kd qd
    q, qd = d.qpos[jnp.asarray(w.act_qadr)], d.qvel[act]
    a_post = cfg.kp_posture * (target.q_posture - q) - cfg.kd_posture * qd
    H, g = _cost(w, cfg, d, tasks, lay, cfg.w_posture, a_post)
    A, b = _equalities(w, cfg, d, mjx.full_m(m, d), Jc, feet, loops, r_loop, lay)
    C, lo, hi = inequality_rows(w, cfg, lay, H.dtype)
    err = jnp.linalg.norm(_quat_err(d.xquat[tb], target.torso_quat))
    return Terms(QP(H, g, A, b, C, lo, hi), err, cen.c)


def control(w: Wbc, m: mjx.Model, d: mjx.Data, target: WbcTarget,
            cfg: WbcConfig | None = None):  # fmt: skip
    """One WBC update at the state of ``d`` -> (ctrl (nu,), WbcInfo)."""
    cfg = w.config if cfg is None else cfg
    return solve_terms(w, build_qp(w, cfg, m, d, target), _layout(w))


def solve_terms(w: Wbc, t: Terms, lay: Layout):
    """Solve a built QP -> (ctrl (nu,), WbcInfo); ctrl = tau / gear, clipped."""
    sol = solve_qp(*t.qp, w.qp)
    tau = sol.x[lay.nv : lay.nv + lay.nu]
    f = sol.x[lay.nv + lay.nu : lay.nv + lay.nu + lay.nf].reshape(-1, N_CORNERS, 3)
    raw = tau / jnp.asarray(w.gear, tau.dtype)
    ctrl = jnp.clip(raw, jnp.asarray(w.ctrl_lo, tau.dtype), jnp.asarray(w.ctrl_hi, tau.dtype))
    info = WbcInfo(
        status=sol.status, iterations=sol.iterations, residuals=sol.residuals,
        qdd=sol.x[: lay.nv], tau=tau, force=f, lam=sol.x[lay.n - lay.nh :],
        torso_error=t.torso_error, com=t.com, saturated=raw != ctrl,
    )  # fmt: skip
    return ctrl, info


# ---- the physics step with the controller in it -------------------------------------
_INTEGRATORS = {
    int(mujoco.mjtIntegrator.mjINT_EULER): mjx.euler,
    int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST): mjx.implicit,
    int(mujoco.mjtIntegrator.mjINT_RK4): mjx.rungekutta4,
}


def physics_step(w: Wbc, m: mjx.Model, d: mjx.Data, target: WbcTarget, xfrc, cfg=None):
    """mjx.step with the controller between the velocity and the actuation stages, so it
    sees the current state's quantities without a second forward pass -> (d, WbcInfo)."""
    return controlled_step(w, m, d, lambda d: control(w, m, d, target, cfg), xfrc)


def controlled_step(w: Wbc, m: mjx.Model, d: mjx.Data, ctrl_fn, xfrc):
    """mjx.step with ``ctrl_fn(d) -> (ctrl, info)`` called after fwd_position and
    fwd_velocity -> (d, info)."""
    d = mjx.sensor_pos(m, mjx.fwd_position(m, d))
    d = mjx.sensor_vel(m, mjx.fwd_velocity(m, d))
    ctrl, info = ctrl_fn(d)
    d = mjx.fwd_acceleration(m, mjx.fwd_actuation(m, d.replace(ctrl=ctrl, xfrc_applied=xfrc)))
    if d._impl.efc_J.size == 0:  # as mjx.forward: no constraint rows, nothing to solve
        d = d.replace(qacc=d.qacc_smooth)
    else:
        d = mjx.sensor_acc(m, mjx.solve(m, d))
    return _INTEGRATORS[int(w.robot.sim_mj.opt.integrator)](m, d), info
