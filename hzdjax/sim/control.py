"""HZD output tracking on the sim model: PD on the actuated joints towards a gait's Bezier
references plus the gait's feedforward torques, touchdown detection, stance switching.

One pure JAX function :func:`control` serves both simulators: MJX rollouts call it inside
``lax.scan``, the MuJoCo C loop calls its jitted form with numpy arrays; what it needs of the
simulator comes in a :class:`Sensed` (time, qpos, qvel, foot normal forces, foot x).

Notation:
  tau: the phase. ``phase="time"``: tau = (t - t_td) / T (t_td the last touchdown), clipped
  to [0, 1], dtau/dt = 1 / T inside. ``phase="state"``: tau = (theta - theta+) /
  (theta- - theta+) with theta = base x - stance-foot x (the hip's progress over the stance
  foot), theta+/- its values at the gait's first and last node, dtau/dt = xdot_base /
  (theta- - theta+) (stance foot at rest); the references are then the gait's outputs
  re-fitted as Bezier curves of this phase (least squares over the nodes, same degree, end
  values kept). ``phase="auto"``: per gait, the time phase for steps with lambda T <
  ``AUTO_LAMBDA_T`` (lambda = sqrt(g / h) of the gait's pendulum, ``ControlParams.lip_lambda``),
  the state phase for longer ones (see ``AUTO_LAMBDA_T``).
  r(tau) = B(alpha, tau), dr/dt = B'(alpha, tau) dtau/dt, u_ff(tau): Gait.u interpolated.
  Left stance (the gait's own labelling) uses r, u_ff as they are. Right stance uses the
  mirror: with S = robot.mirror on opt coordinates and P = S restricted to the actuated
  joints (S maps actuated joints onto actuated joints), the mirrored state S q is a
  left-stance state, so the references are (S q)[act] = r, i.e. q[act] = P r (P = P^-1);
  torques transform like velocities: u = P u_ff. Continuity check: P r(0) = r(1) for a
  periodic gait (the reference does not jump at the switch).
  u = u_ff + kp (r - q_act) + kd (dr/dt - qdot_act), joint side; ctrl = u / gear, clipped
  to the actuator ctrlrange. Sim actuators that are not gait outputs (Digit's arms, locked
  in the opt model) hold their opt-model weld angle with the same PD law.

Default gains are per joint: kp = I omega^2, kd = 2 zeta omega I with I the joint's diagonal
entry of the opt model's mass matrix at the nominal pose (armature included), so one
(omega, zeta) serves both robots. The opt model has no joint damping or dry friction; the sim
model's (Digit: 1 Nm/(rad/s), 0.5-1 Nm on every motor) are fed forward along the reference
velocity (``friction_ff``; it cuts Digit's tracking error from 0.020 to 0.0075 rad RMS).

Touchdown: the swing foot's normal contact force above ``touchdown_force`` m g once
``min_phase`` of the step has elapsed; without contact the phase holds at 1 (the final pose)
and the stance switches anyway at ``fallback_phase``. The sim's foot lands 1-2 % of a step
late or early (tracking lag, soft contact, springs), so a fallback at 1.0 switches stance
with the swing foot still in the air; waiting for the contact resets the clock on the actual
touchdown, which is what keeps a time-phased point-foot gait upright (see tests/test_sim.py).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import hzdjax.hzd.curves as bz
from hzdjax import model as hm
from hzdjax.errors import ConfigError
from hzdjax.memo import per_object
from hzdjax.robot import Robot

LEFT, RIGHT = 0, 1
PHASES = ("time", "state", "auto")
# phase="auto": steps with lambda T below this use the time phase, longer ones the state
# phase. Digit under the walking QP (20 steps, 2026-12-21): the time phase walks T 0.15-0.50 s
# (lambda T 0.5-1.6; speed within 1 %) and falls at 0.69 s and above (it speeds up 20-60 %);
# the state phase walks 0.19-1.02 s and falls on the 0.15-0.18 s steps (7-10 % fast, the
# swing leg lagging the phase: joint RMS 0.11-0.14 rad against the time phase's 0.06)
AUTO_LAMBDA_T = 1.0
FRICTION_V = 0.05  # rad/s, smoothing of the dry-friction feedforward's sign


V_BIAS_MAX = 0.5  # m/s, the integral action's clamp (anti-windup)


class ControlConfig(NamedTuple):
    """Controller settings (static: they shape the compiled program)."""

    omega: float = 20.0  # rad/s PD bandwidth (per joint, scaled by its inertia)
    zeta: float = 1.0  # damping ratio
    phase: str = "time"  # "time", "state" or "auto" (per gait; see the module notes)
    touchdown_force: float = 0.05  # swing-foot normal force (fraction of m g) for touchdown
    min_phase: float = 0.5  # (t - t_td) / T before a touchdown is accepted
    fallback_phase: float = 1.5  # (t - t_td) / T at which the stance switches regardless
    feedforward: bool = True
    friction_ff: bool = True  # add the sim joints' damping and dry friction (the opt model has
    # neither) along the reference velocity: d dr/dt + f_loss tanh((dr/dt) / FRICTION_V)
    placement_gain: float = 0.0  # s; swing-foot placement by the base velocity error (0: off)
    placement_integral: float = 0.0  # per step: integral action on the speed through the
    # placement (each touchdown adds this times the step's mean speed error to a velocity
    # bias the placement acts on; 0: off; needs placement_gain > 0), see :func:`_placement`
    torso_gain: float = 0.0  # torso roll/pitch error fed back through the stance hip (0: off,
    # 1: the whole error; free-floating bases only), see :func:`torso_map`
    placement_law: str = "velocity"  # "velocity": dp = placement_gain (v - v_gait); "lip":
    # the linear inverted pendulum's deadbeat step-to-step law on the predicted end-of-step
    # position and velocity errors (placement_gain > 0 switches it on), see :func:`_placement`


class ControlParams(NamedTuple):
    """Per-gait arrays (vmap over gaits); outputs in the robot's actuator order."""

    alpha: jnp.ndarray  # (nu, M + 1) Bezier coefficients of r(tau), left stance
    T: jnp.ndarray  # () step duration (s)
    tau_nodes: jnp.ndarray  # (nn,) phase at the gait's nodes (feedforward interpolation)
    u_nodes: jnp.ndarray  # (nn, nu) joint torques at the nodes (Nm)
    theta_plus: jnp.ndarray  # () state phase: theta at the first node (m)
    theta_minus: jnp.ndarray  # () ... and at the last node
    kp: jnp.ndarray  # (nu_sim,) joint-side gains of every sim actuator (Nm/rad)
    kd: jnp.ndarray  # (nu_sim,) (Nm s/rad)
    v_nodes: jnp.ndarray  # (nn, 2) the gait's base velocity (world x, y; m/s) at its nodes
    torso_nodes: jnp.ndarray  # (nn, 3) the gait's base roll, pitch, yaw (rad) at its nodes
    height_nodes: jnp.ndarray  # (nn, 2) the gait's base height (m) and its rate (m/s)
    p_nodes: jnp.ndarray  # (nn, 2) the gait's base x, y relative to the stance foot (m)
    a_nodes: jnp.ndarray  # (nn, 2) the gait's base acceleration (world x, y; m/s^2)
    lip_lambda: jnp.ndarray  # () sqrt(g / h), h the gait's mean base height over the foot (1/s)
    state_phase: jnp.ndarray = 1.0  # () phase="auto": 1 for the state phase, 0 for the time
    # phase (alpha, tau_nodes are that phase's); ignored by "time" and "state"


class ControlState(NamedTuple):
    t_touchdown: jnp.ndarray  # () time of the last touchdown (s)
    stance: jnp.ndarray  # () int, LEFT or RIGHT
    steps: jnp.ndarray  # () int, touchdowns so far
    x_touchdown: jnp.ndarray = 0.0  # () base x at the last touchdown (m)
    v_bias: jnp.ndarray = 0.0  # () speed bias of the placement's integral action (m/s)


class Sensed(NamedTuple):
    """What the controller reads from a simulator."""

    t: jnp.ndarray  # ()
    qpos: jnp.ndarray  # (nq_sim,)
    qvel: jnp.ndarray  # (nv_sim,)
    foot_force: jnp.ndarray  # (2,) normal force on the left, right foot (N)
    foot_x: jnp.ndarray  # (2,) world x of the left, right foot sites (m)
    foot_y: jnp.ndarray  # (2,) world y of the left, right foot sites (m)


class ControlInfo(NamedTuple):
    tau: jnp.ndarray  # () phase used
    error: jnp.ndarray  # (nu,) q_act - r, tracking error of the outputs (rad)
    saturated: jnp.ndarray  # (nu_sim,) bool, ctrl clipped
    touchdown: jnp.ndarray  # () bool, a touchdown was detected at this call
    ctrl: jnp.ndarray  # (nu_sim,) the motor-side command sent


@dataclasses.dataclass(frozen=True)
class Controller:
    """Static structure of the controller for one robot (indices, gear, mirror)."""

    config: ControlConfig
    act_qadr: np.ndarray  # (nu_sim,) sim qpos address of each sim actuator's joint
    act_dadr: np.ndarray  # (nu_sim,) sim dof address
    out_of_act: np.ndarray  # (nu_sim,) index into the outputs, -1 for held joints
    sim_of_out: np.ndarray  # (nu,) sim actuator index of each output
    q_hold: np.ndarray  # (nu_sim,) hold angle of the non-output actuators
    gear: np.ndarray  # (nu_sim,)
    ctrl_lo: np.ndarray  # (nu_sim,)
    ctrl_hi: np.ndarray
    P: np.ndarray  # (nu, nu) mirror on the outputs
    force_threshold: float  # N
    damping: np.ndarray  # (nu_sim,) sim dof damping of each actuator's joint
    frictionloss: np.ndarray  # (nu_sim,) sim dof dry friction
    placement: np.ndarray  # (nu, 2) output offset per swing-foot displacement (x, y), left stance
    mirror_y: float  # -1: the mirror flips world y (right stance seen as left), else 1
    torso: np.ndarray  # (nu, 2) stance-hip output change per torso (roll, pitch) change
    lateral: bool  # the base moves sideways (free base; planar robots: x only)


def make_controller(robot: Robot, config: ControlConfig | None = None) -> Controller:
    config = config or ControlConfig()
    if config.phase not in PHASES:
        raise ConfigError(None, "phase", f"expected one of {PHASES}, got {config.phase!r}")
    if config.placement_law not in ("velocity", "lip"):
        got = config.placement_law
        raise ConfigError(None, "placement_law", f"expected 'velocity' or 'lip', got {got!r}")
    if config.torso_gain != 0.0 and robot.base != "free":
        raise ConfigError(None, "torso_gain", "torso feedback needs a free-floating base")
    m, opt = robot.sim_mj, robot.opt
    out_names = list(robot.actuators)
    joint_of = [m.joint(int(m.actuator_trnid[a, 0])).name for a in range(m.nu)]
    qadr = np.array([m.joint(j).qposadr[0] for j in joint_of])
    dadr = np.array([m.joint(j).dofadr[0] for j in joint_of])
    out_of_act = np.array([out_names.index(j) if j in out_names else -1 for j in joint_of])
    opt_idx = np.array([opt.jnt_qposadr[opt.joint_id(j)] for j in out_names])
    P = np.asarray(robot.mirror)[np.ix_(opt_idx, opt_idx)]
    if not np.allclose(P @ P, np.eye(len(out_names))):
        raise ConfigError(robot.path, "mirror", "the mirror does not map actuated joints onto "
                          "actuated joints")  # fmt: skip
    lo = np.where(m.actuator_ctrllimited > 0, m.actuator_ctrlrange[:, 0], -np.inf)
    hi = np.where(m.actuator_ctrllimited > 0, m.actuator_ctrlrange[:, 1], np.inf)
    mg = robot.opt.total_mass * float(np.linalg.norm(np.asarray(opt.gravity)))
    flips_y = robot.base != "planar" and float(np.asarray(robot.mirror)[1, 1]) < 0
    return Controller(
        config=config, act_qadr=qadr, act_dadr=dadr, out_of_act=out_of_act,
        sim_of_out=np.flatnonzero(out_of_act >= 0)[np.argsort(out_of_act[out_of_act >= 0])],
        q_hold=np.asarray(robot.sim_map.fixed_qpos)[qadr], gear=m.actuator_gear[:, 0].copy(),
        ctrl_lo=lo, ctrl_hi=hi, P=P, force_threshold=config.touchdown_force * mg,
        damping=m.dof_damping[dadr].copy(), frictionloss=m.dof_frictionloss[dadr].copy(),
        placement=placement_map(robot), mirror_y=-1.0 if flips_y else 1.0,
        torso=torso_map(robot) if robot.base == "free" else np.zeros((len(out_names), 2)),
        lateral=robot.base != "planar",
    )  # fmt: skip


def placement_map(robot: Robot) -> np.ndarray:
    """(nu, 2): for a swing-foot (right foot, left stance) displacement (dx, dy), the change
    of the outputs that makes it at the nominal pose, through one joint per direction: the
    right-leg output that moves the right foot most along x (then y, another joint), from
    the site Jacobian with the base held. Planar robots: x only."""
    opt = robot.opt
    kin = hm.forward_kinematics(opt, jnp.asarray(robot.q_nominal))
    sites = hm.all_sites(opt, kin)
    J_sw = np.asarray(sites.jac[opt.site_id(robot.contacts["right"].site)])[:3]
    J_st = np.asarray(sites.jac[opt.site_id(robot.contacts["left"].site)])[:3]
    dof = np.array([opt.jnt_dofadr[opt.joint_id(j)] for j in robot.actuators])
    swing_only = np.abs(J_st[:, dof]).max(0) < 1e-9
    axes = 1 if robot.base == "planar" else 2
    return _one_joint_per_axis(J_sw[:axes][:, dof], swing_only, 2)


def _one_joint_per_axis(rate: np.ndarray, eligible: np.ndarray, n_axes: int) -> np.ndarray:
    """(nu, n_axes) G: axis a moved through the eligible joint j with the largest
    |rate[a, j]| (not used by an earlier axis), G[j, a] = 1 / rate[a, j]; rate (k, nu),
    k <= n_axes rows (missing ones: zero columns)."""
    G = np.zeros((rate.shape[1], n_axes))
    used: list[int] = []
    for axis, row in enumerate(rate):
        gain = np.where(eligible, np.abs(row), 0.0)
        gain[used] = 0.0
        j = int(np.argmax(gain))
        if gain[j] > 1e-6:
            G[j, axis] = 1.0 / row[j]
            used.append(j)
    return G


def torso_map(robot: Robot) -> np.ndarray:
    """(nu, 2): for a change (d roll, d pitch) of the base angles with the stance (left)
    foot held, the change of the outputs that makes it at the nominal pose, through one
    stance-leg joint per angle (the one that turns that angle most, from the constrained
    motion J_base dq_base = -J_joint dq_joint of the stance foot's 6D Jacobian)."""
    opt = robot.opt
    kin = hm.forward_kinematics(opt, jnp.asarray(robot.q_nominal))
    J = np.asarray(hm.all_sites(opt, kin).jac[opt.site_id(robot.contacts["left"].site)])
    from hzdjax.robot import BASE_JOINTS

    base = np.array([opt.jnt_dofadr[opt.joint_id(j)] for j in BASE_JOINTS])
    dof = np.array([opt.jnt_dofadr[opt.joint_id(j)] for j in robot.actuators])
    dbase = -np.linalg.solve(J[:, base], J[:, dof])  # (6, nu) base coordinates per output
    stance = np.abs(J[:, dof]).max(0) > 1e-9
    return _one_joint_per_axis(dbase[[5, 4]], stance, 2)  # roll, pitch


_SITE_FNS: dict = {}  # hzdjax.memo.per_object: (model, site) -> jitted node positions


def _site_fn(opt, site: int):
    """The site's positions at a gait's nodes, jitted once per (model, site): a fresh
    jit per gait traced and compiled the kinematics again each time."""
    pos = lambda q: hm.all_sites(opt, hm.forward_kinematics(opt, q)).pos[site]  # noqa: E731
    return per_object(_SITE_FNS, (opt,), site, lambda: jax.jit(jax.vmap(pos)))


def _base_rel_nodes(prob, gait) -> np.ndarray:
    """(nn, 3) base position minus the stance foot's (site) at every node (opt model; the
    base's y and z are 0 where the robot has no such coordinate)."""
    opt = prob.robot.opt
    foot = np.asarray(_site_fn(opt, int(prob.site_st))(jnp.asarray(gait.q)))
    q = np.asarray(gait.q)
    col = lambda j: q[:, opt.jnt_qposadr[opt.joint_id(j)]] if j in opt.jnt_names else 0 * q[:, 0]
    return np.stack([col("base_x"), col("base_y"), col("base_z")], 1) - foot


def _theta_nodes(prob, gait) -> np.ndarray:
    """theta = base x - stance-foot x at every node (opt model)."""
    return _base_rel_nodes(prob, gait)[:, 0]


class StatePhase(NamedTuple):
    tau_nodes: np.ndarray  # (nn,) state phase at the gait's nodes
    alpha: np.ndarray  # (n_out, M + 1) outputs re-fitted over it, gait output order
    theta_plus: float
    theta_minus: float


def state_phase(prob, gait) -> StatePhase:
    """The state phase of a gait (see the module notes) and its re-fitted Bezier curves."""
    theta = _theta_nodes(prob, gait)
    tau = (theta - theta[0]) / (theta[-1] - theta[0])
    if np.any(np.diff(tau) <= 0):
        raise ConfigError(None, "phase", "state phase: theta is not monotonic over the gait")
    q_out = np.asarray(gait.q)[:, np.asarray(prob.out_idx)]
    alpha = _fit_endpoints(tau, q_out, np.asarray(gait.alpha).shape[1] - 1)
    return StatePhase(tau, alpha, float(theta[0]), float(theta[-1]))


def _fit_endpoints(s: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    """(n_out, M + 1) least-squares Bezier fit of y (n, n_out) over s with the end values
    interpolated (alpha_0 = y[0], alpha_M = y[-1]), so the mirrored references meet at the
    stance switch as the gait's own do."""
    A = np.asarray(bz.basis(degree, s))
    rhs = y - np.outer(A[:, 0], y[0]) - np.outer(A[:, -1], y[-1])
    inner = np.linalg.lstsq(A[:, 1:-1], rhs, rcond=None)[0]
    return np.concatenate([y[:1], inner, y[-1:]]).T


def control_params(ctl: Controller, robot: Robot, prob, gait) -> ControlParams:
    """Per-gait controller arrays from a GaitProblem's Gait (left stance at the start)."""
    _check_outputs(robot, prob)
    order = _output_order(robot, prob)  # gait output row of each actuator
    T = float(gait.T)
    rel = _base_rel_nodes(prob, gait)
    theta = rel[:, 0]
    g = float(np.linalg.norm(np.asarray(robot.opt.gravity)))
    h = float(np.mean(rel[:, 2]))  # the pendulum's length: the base over the stance foot
    if not h > 0:
        raise ConfigError(None, "gait", f"the base is not above the stance foot (mean {h:.3g} m)")
    lam = np.sqrt(g / h)
    use_state = uses_state_phase(ctl.config.phase, lam, T)
    if use_state:
        sp = state_phase(prob, gait)
        alpha, tau_nodes = sp.alpha[order], sp.tau_nodes
    else:
        alpha, tau_nodes = np.asarray(gait.alpha)[order], np.asarray(gait.t) / T
    kp, kd = _gains(ctl, robot)
    v = np.asarray(gait.v)
    xy = lambda a: np.stack([a[:, 0], a[:, 1] if robot.base != "planar" else 0.0 * a[:, 0]], 1)
    v_nodes, a_nodes = xy(v), xy(np.asarray(gait.a))
    q = np.asarray(gait.q)
    opt = robot.opt
    col = lambda a, j: a[:, opt.jnt_qposadr[opt.joint_id(j)]] if j in opt.jnt_names else 0 * a[:, 0]
    torso_nodes = np.stack([col(q, "base_roll"), col(q, "base_pitch"), col(q, "base_yaw")], 1)
    height_nodes = np.stack([col(q, "base_z"), col(v, "base_z")], 1)
    return ControlParams(
        alpha=jnp.asarray(alpha), T=jnp.asarray(T), tau_nodes=jnp.asarray(tau_nodes),
        u_nodes=jnp.asarray(np.asarray(gait.u)[:, order]), theta_plus=jnp.asarray(theta[0]),
        theta_minus=jnp.asarray(theta[-1]), kp=jnp.asarray(kp), kd=jnp.asarray(kd),
        v_nodes=jnp.asarray(v_nodes), torso_nodes=jnp.asarray(torso_nodes),
        height_nodes=jnp.asarray(height_nodes), p_nodes=jnp.asarray(rel[:, :2]),
        a_nodes=jnp.asarray(a_nodes), lip_lambda=jnp.asarray(lam),
        state_phase=jnp.asarray(float(use_state)),
    )  # fmt: skip


def uses_state_phase(phase: str, lam: float, T: float) -> bool:
    """Whether a gait of step T (s) and pendulum lambda (1/s) runs on the state phase."""
    return phase == "state" or (phase == "auto" and lam * T >= AUTO_LAMBDA_T)


def _check_outputs(robot, prob) -> None:
    opt = robot.opt
    act_idx = sorted(int(opt.jnt_qposadr[opt.joint_id(j)]) for j in robot.actuators)
    if sorted(int(i) for i in prob.out_idx) != act_idx:
        raise ConfigError(None, "outputs", "the sim controller tracks the actuated joints: "
                          "GaitConfig.outputs must be the robot's actuators")  # fmt: skip


def _output_order(robot, prob) -> np.ndarray:
    opt = robot.opt
    out = [int(i) for i in prob.out_idx]
    return np.array([out.index(int(opt.jnt_qposadr[opt.joint_id(j)])) for j in robot.actuators])


_GAINS: dict = {}  # hzdjax.memo.per_object: (controller, robot) -> (kp, kd), for every gait


def _gains(ctl: Controller, robot: Robot):
    """kp = I omega^2, kd = 2 zeta omega I per sim actuator, I from the opt mass matrix at
    the nominal pose (held joints: the sim model's own diagonal at the nominal pose);
    computed once per (controller, robot)."""
    return per_object(_GAINS, (ctl, robot), None, lambda: _gains_of(ctl, robot))


def _gains_of(ctl: Controller, robot: Robot):
    c = ctl.config
    M_opt = np.asarray(jax.jit(lambda q: hm.mass_matrix(robot.opt, q))(robot.q_nominal))
    m = robot.sim_mj
    d = mujoco.MjData(m)
    d.qpos[:] = robot.qpos_nominal_sim
    mujoco.mj_forward(m, d)
    M_sim = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M_sim)
    inertia = np.diag(M_sim)[ctl.act_dadr].copy()
    opt = robot.opt
    for a, o in enumerate(ctl.out_of_act):
        if o >= 0:
            i = opt.jnt_dofadr[opt.joint_id(robot.actuators[o])]
            inertia[a] = M_opt[i, i]
    return inertia * c.omega**2, 2.0 * c.zeta * c.omega * inertia


def initial_control_state(dtype=jnp.float64, x0=0.0) -> ControlState:
    """At t = 0, left stance, no steps; ``x0`` the base's initial x (qpos[0])."""
    z = jnp.zeros((), dtype)
    return ControlState(z, jnp.asarray(LEFT), jnp.asarray(0), z + x0, z)


def _phase(ctl: Controller, p: ControlParams, st: ControlState, s: Sensed):
    """(tau, dtau/dt) of the current step."""
    if ctl.config.phase == "time":
        return _time_phase(p, st, s)
    if ctl.config.phase == "state":
        return _state_phase(p, st, s)
    (tt, dt), (ts, ds) = _time_phase(p, st, s), _state_phase(p, st, s)
    use = p.state_phase > 0.5
    return jnp.where(use, ts, tt), jnp.where(use, ds, dt)


def _time_phase(p: ControlParams, st: ControlState, s: Sensed):
    raw = (s.t - st.t_touchdown) / p.T
    inside = (raw >= 0.0) & (raw <= 1.0)
    return jnp.clip(raw, 0.0, 1.0), jnp.where(inside, 1.0 / p.T, 0.0)


def _state_phase(p: ControlParams, st: ControlState, s: Sensed):
    span = p.theta_minus - p.theta_plus
    theta = s.qpos[0] - jnp.where(st.stance == LEFT, s.foot_x[0], s.foot_x[1])
    raw = (theta - p.theta_plus) / span
    # before the start (the hip behind theta+ after a touchdown, or by rounding at t = 0)
    # the reference is held at tau = 0 but keeps the gait's starting rate: a zero rate there
    # asked the outputs to stop at the step's fastest moment (a D-term kick of ~130 Nm on the
    # five-link walker when the start's phase came out -1e-17 instead of 0); past the end
    # (a late touchdown) the reference stops
    return jnp.clip(raw, 0.0, 1.0), jnp.where(raw <= 1.0, s.qvel[0] / span, 0.0)


def references(ctl: Controller, p: ControlParams, stance, tau, dtau, offset=0.0, d_offset=0.0):
    """(r, dr/dt, u_ff) of the outputs (nu,) for the given stance (mirrored for RIGHT);
    ``offset`` (nu,) and its rate are added in the gait's (left-stance) labelling."""
    r = bz.bezier(p.alpha, tau) + offset
    dr = bz.bezier(p.alpha, tau, 1) * dtau + d_offset
    u = at_phase(p, tau, p.u_nodes)
    if not ctl.config.feedforward:
        u = jnp.zeros_like(u)
    P = jnp.asarray(ctl.P, r.dtype)
    right = stance == RIGHT
    return (jnp.where(right, P @ r, r), jnp.where(right, P @ dr, dr),
            jnp.where(right, P @ u, u))  # fmt: skip


def detect_touchdown(ctl: Controller, p: ControlParams, st: ControlState, s: Sensed):
    """New controller state after a touchdown check (swing-foot force after min_phase, or
    the fallback phase), and whether one happened."""
    c = ctl.config
    elapsed = (s.t - st.t_touchdown) / p.T
    f_swing = jnp.where(st.stance == LEFT, s.foot_force[1], s.foot_force[0])
    td = (elapsed >= c.min_phase) & (
        (f_swing > ctl.force_threshold) | (elapsed >= c.fallback_phase)
    )
    v_bias = st.v_bias
    if c.placement_integral:  # the step's mean speed against the gait's (step length / T)
        speed = (s.qpos[0] - st.x_touchdown) / jnp.maximum(s.t - st.t_touchdown, 1e-3)
        err = speed - (p.theta_minus - p.theta_plus) / p.T
        v_bias = jnp.where(td, jnp.clip(v_bias + c.placement_integral * err, -V_BIAS_MAX,
                                        V_BIAS_MAX), v_bias)  # fmt: skip
    new = ControlState(
        t_touchdown=jnp.where(td, s.t, st.t_touchdown),
        stance=jnp.where(td, 1 - st.stance, st.stance),
        steps=st.steps + td.astype(st.steps.dtype),
        x_touchdown=jnp.where(td, s.qpos[0], st.x_touchdown),
        v_bias=v_bias,
    )
    return new, td


def at_phase(p: ControlParams, tau, nodes):
    """(nn, k) node values -> (k,) linearly interpolated at phase tau."""
    return jax.vmap(lambda col: jnp.interp(tau, p.tau_nodes, col), in_axes=1)(nodes)


def stance_sign(ctl: Controller, st: ControlState):
    """(2,) world x, y -> the gait's (left-stance) frame: y mirrored in right stance, 0 for
    planar robots (its own inverse on the plane)."""
    flip = jnp.where(st.stance == RIGHT, ctl.mirror_y, 1.0)
    return jnp.stack([jnp.ones_like(flip), (1.0 if ctl.lateral else 0.0) * flip])


def base_over_stance(sign, st: ControlState, s: Sensed):
    """(2,) the base's x, y relative to the stance foot, in the frame of ``sign``."""
    foot = jnp.where(st.stance == LEFT, jnp.stack([s.foot_x[0], s.foot_y[0]]),
                     jnp.stack([s.foot_x[1], s.foot_y[1]]))  # fmt: skip
    return sign * (s.qpos[:2] - foot)


def _placement(ctl: Controller, p: ControlParams, st: ControlState, s: Sensed, tau, dtau):
    """Swing-foot placement: the foot lands dp further (x, y; right stance: seen in the
    mirrored world), phased in linearly over the step (no jump at touchdown); outputs offset
    by ``placement @ dp`` in the gait's labelling. ``placement_gain`` k = 0: off.

    ``placement_law="velocity"`` (Raibert-style): dp = k (v - v_gait(tau) + b), v the base
    velocity. b = (v_bias, 0): the integral action (``placement_integral``; zero when off),
    the sum of the past steps' mean speed errors times that gain: the proportional placement
    alone leaves a steady speed error (the sim's springs and friction differ from the opt
    model).

    ``placement_law="lip"``: the linear inverted pendulum (lambda = sqrt(g / h), h the
    gait's base height over its stance foot) predicts the errors of the base's position
    relative to the stance foot, e_p = (p - p_gait(tau)), and of its velocity, e_v = v -
    v_gait(tau) + b, at the end of the step (the time left taken as (1 - tau) T): e_T =
    exp(A (1 - tau) T) (e_p, e_v). The step-to-step deadbeat placement of the pendulum
    (H-LIP, Xiong and Ames) puts the foot e_T,p + coth(lambda T) / lambda e_T,v off the
    gait's landing point; the outputs move the foot relative to the base, which carries
    e_T,p already, so dp = coth(lambda T) / lambda e_T,v: at touchdown the velocity law with
    the pendulum's gain, before it the error predicted from position and velocity.
    Under the state phase the sagittal e_p is zero inside the step (tau is that position)."""
    c = ctl.config
    if c.placement_gain == 0.0:
        return 0.0, 0.0
    sign = stance_sign(ctl, st)
    v = sign * s.qvel[:2]  # planar: placement[:, 1] = 0
    e_v = v - at_phase(p, tau, p.v_nodes) + jnp.stack([st.v_bias, 0.0 * st.v_bias])
    if c.placement_law == "velocity":
        dp = c.placement_gain * e_v
    else:
        rel = base_over_stance(sign, st, s)
        dp = lip_placement(rel - at_phase(p, tau, p.p_nodes), e_v, p.lip_lambda, p.T,
                           jnp.clip(1.0 - tau, 0.0, 1.0) * p.T)  # fmt: skip
    G = jnp.asarray(ctl.placement, dp.dtype)
    return G @ (dp * tau), G @ (dp * dtau)


def lip_placement(e_p, e_v, lam, T, t_left):
    """The linear inverted pendulum's deadbeat foot placement relative to the base (see
    :func:`_placement`): position and velocity errors e_p, e_v now, t_left before the
    touchdown, steps of T (s)."""
    e_tv = e_p * lam * jnp.sinh(lam * t_left) + e_v * jnp.cosh(lam * t_left)
    return e_tv / (lam * jnp.tanh(lam * T))


def _torso_feedback(ctl: Controller, p: ControlParams, st: ControlState, s: Sensed, tau):
    """Stance-hip offset -k G e (gait labelling): e the torso's (roll, pitch) minus the
    gait's at this phase, roll seen in the mirrored world in right stance, k ``torso_gain``;
    a free joint's quaternion qpos[3:7] gives the measured angles (ZYX, as the opt base)."""
    k = ctl.config.torso_gain
    if k == 0.0:
        return 0.0
    w, x, y, z = s.qpos[3], s.qpos[4], s.qpos[5], s.qpos[6]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    flip = jnp.where(st.stance == RIGHT, ctl.mirror_y, 1.0)
    ref = at_phase(p, tau, p.torso_nodes)
    e = jnp.stack([flip * roll, pitch]) - ref[:2]
    return -k * jnp.asarray(ctl.torso, e.dtype) @ e


def control(ctl: Controller, p: ControlParams, st: ControlState, s: Sensed):
    """One control update: -> (ControlState, ctrl (nu_sim,), ControlInfo)."""
    st, td = detect_touchdown(ctl, p, st, s)
    tau, dtau = _phase(ctl, p, st, s)
    offset, d_offset = _placement(ctl, p, st, s, tau, dtau)
    offset = offset + _torso_feedback(ctl, p, st, s, tau)
    r, dr, u_ff = references(ctl, p, st.stance, tau, dtau, offset, d_offset)
    q = s.qpos[ctl.act_qadr]
    dq = s.qvel[ctl.act_dadr]
    held = jnp.asarray(ctl.out_of_act < 0)
    oi = jnp.asarray(np.maximum(ctl.out_of_act, 0))
    q_ref = jnp.where(held, jnp.asarray(ctl.q_hold, q.dtype), r[oi])
    dq_ref = jnp.where(held, 0.0, dr[oi])
    u = jnp.where(held, 0.0, u_ff[oi]) + p.kp * (q_ref - q) + p.kd * (dq_ref - dq)
    if ctl.config.friction_ff:
        u = u + ctl.damping * dq_ref + ctl.frictionloss * jnp.tanh(dq_ref / FRICTION_V)
    raw = u / jnp.asarray(ctl.gear, u.dtype)
    ctrl = jnp.clip(raw, jnp.asarray(ctl.ctrl_lo, u.dtype), jnp.asarray(ctl.ctrl_hi, u.dtype))
    err = q[jnp.asarray(ctl.sim_of_out)] - r
    info = ControlInfo(tau=tau, error=err, saturated=raw != ctrl, touchdown=td, ctrl=ctrl)
    return st, ctrl, info
