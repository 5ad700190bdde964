"""One periodic HZD walking step as a direct-collocation NLP (one grid point of a sweep).

Two-step periodic walking by symmetry: one single-support domain (left foot stance, flat or
point contact), instantaneous double support, rigid plastic impact of the right foot, then
left/right relabelling back to the initial state.

Notation:
  nodes j = 0 .. 2N (Hermite-Simpson: knots at even j, interval midpoints at odd j; the
  trapezoidal scheme has knots only); phase tau_j = t_j / T.
  node vector w = [q (n), v (n), a (n), u (nu), lam_c (nc), lam_l (nl)]; u, lam scaled
  (u_phys = u * u_scale, lam_phys = lam * m g).
  stage k = [knot k, midpoint k] (HS) or [knot k] (trapezoid); the final knot lives in the
  globals g = [T, alpha (n_out * (M + 1)), final knot w_N, impact impulse Lambda].
  outputs y = q[outputs] - alpha @ b(tau): the virtual constraints. The gait starts on the
  zero-dynamics manifold (y = 0, dy/dt = 0 at the first node) and stays on it: d2y/dt2 = 0 at
  every node, T^2 a[outputs] = B''(tau). Written at the acceleration level, the outputs are
  integrated by the same Hermite-Simpson rule as the dynamics, so the collocated motion is
  the closed loop's to the scheme's order (position-level outputs at every node leave the
  output velocities off the Bezier derivative by O(h^2)).

Holonomic constraints (stance foot, loops) are enforced at the acceleration level at every
node, with the dynamics M a + h = B u + J_c^T lam_c + J_l^T lam_l; at the position level the
stance foot is pinned at the origin (x, y); the foot's height and orientation at the first
node follow from the guard at the last node by periodicity (imposing both would repeat
constraints).

The loop closures phi(q) = 0 (Achilles and toe rods) are written with Baumgarte
stabilisation, phi'' + 2 w phi' + w^2 phi = 0 at every node (w = ``loop_omega``). Plain
acceleration rows, phi'' = 0, leave phi = const a solution, so the position closure had to be
imposed at one node; with the impact's J_l v+ = 0, the periodicity and the defects, that row
is implied to first order (a near-dependent Jacobian, singular values ~1e-9 on Digit, and an
optimiser that crawls along it). Stabilised, the loop residual over one step contracts by
(1 + w T) exp(-w T) (about 0.04 for w = 10/s, T = 0.5 s) and the only periodic solution is
phi = 0 to the scheme's order: no position row, no near-dependency.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import hzdjax.hzd.curves as bz
from hzdjax import hybrid
from hzdjax import model as hm
from hzdjax.collocation.nlp import StageNLP
from hzdjax.errors import ConfigError
from hzdjax.model import spatial as sp
from hzdjax.model.dynamics import (
    _crba,
    _rne,
    _velocities,
    bias_motion,
    loops_bias_acc,
    loops_from_kinematics,
    point_bias_acc,
)
from hzdjax.robot import Robot

INF = np.inf
TARGETS = ("step_length", "speed", "step_width", "clearance")
# The factor the solvers multiply the objective by (StageNLP.objective_scale), per cost. The
# torque cost of a Digit gait is ~1e-2 ((Nm / mg)^2 s) and its reduced Hessian at the optimum
# has eigenvalues 4e-11 .. 8e-5 (0.3 m, 0.65 m/s): below IPOPT's first regularisation
# (1e-4), which it then needed at every iteration and crawled (1,000 iterations, 940 s, not
# converged, 43 % above the optimum); scaled by 1e3 it converged in 36 iterations (26 s) to
# our solver's optimum (five-link: 20 -> 15 iterations). The cost of transport is O(0.1-1)
# and stays unscaled: on the five-link walker IPOPT did not converge on it in 300 iterations
# at any factor from 1 to 1e3 (the smoothed |power| integrand is hard on its own).
OBJECTIVE_SCALE = {"torque": 1e3, "cot": 1.0}


@dataclasses.dataclass(frozen=True)
class GaitConfig:
    """Collocation settings (immutable; hashable so compiled functions can be shared)."""

    n_intervals: int = 10
    scheme: str = "hermite_simpson"  # or "trapezoidal"
    degree: int = 5  # Bezier degree M of the virtual constraints
    cost: str = "torque"  # integral of squared torque, or "cot" (cost of transport)
    mu: float | None = None  # friction coefficient (default: the robot's)
    torque_scale: float = 1.0  # scales the torque limits
    # bounds (s) on the step time T, a variable tied to the targets by T speed = step_length:
    # keep them strictly away from every target's step_length / speed (a T on its bound is
    # an equality and an active bound on one variable: no strictly feasible point, degenerate
    # for interior-point methods; with T_min = 0.15 s, IPOPT ran into its iteration limit at
    # 0.15 m, 1.0 m/s). The sweep config checks its grid against them (limits.step_time)
    T_min: float = 0.1
    T_max: float = 2.0
    outputs: tuple[str, ...] | None = None  # output joints (default: the actuated joints)
    stance: str = "left"
    loop_omega: float = 10.0  # Baumgarte rate of the loop closures (1/s), see the module doc
    # node Hessians push this many tangent directions at a time (0: all at once); a memory
    # knob with the same values: Digit's 21 node Hessians need 371 MB of working memory at
    # once, 48 MB in chunks of 12 (XLA CPU buffer assignment), and ran no slower on the CPU.
    # On a GPU 24 is faster (four groups of a Digit node's 96 variables, the intervals' 361
    # at once; H200, 2026-12-24, batch 121: the node-derivative program 106.6 ms against
    # 118.6 at 16, 34.7 MB a gait of temporaries against 21.9, below the rest of the
    # iteration's 45.3, the solver's peak): the Digit sweeps and bench_solve.py set it. On
    # this project's 2-core CPU 24 compiled slower (the Digit gait tests 305 s against 266)
    # (the intervals' Hessians do not use it since 4904a4c: 37 directions, _interval_hessian)
    hessian_chunk: int = 16
    # the solvers' internal objective factor (None: OBJECTIVE_SCALE of the cost, filled in
    # at construction, so equal settings give equal configs); reported costs are unscaled
    objective_scale: float | None = None
    # the least sideways distance (m) between the feet's sites at every node, the swing
    # foot on its own side of the stance foot (3D robots; None: the two feet's widths plus
    # 2 cm, 0.10 m on Digit): without it the optimiser swings the foot of long slow steps
    # through the stance leg, up to 0.64 m across (a third of the 11 x 11 Digit grid)
    foot_gap: float | None = None
    # a bound (m/s) on each component of the swing foot's velocity just before touchdown
    # (linear, and angular times the foot's half-length): a softer landing than the rigid
    # impact the NLP otherwise allows for free; None: no bound
    touchdown_speed: float | None = None

    def __post_init__(self):
        if self.scheme not in ("hermite_simpson", "trapezoidal"):
            raise ConfigError(None, "scheme", f"unknown scheme {self.scheme!r}")
        if self.n_intervals < 2:
            raise ConfigError(None, "n_intervals", f"need at least 2, got {self.n_intervals}")
        if self.degree < 3:
            raise ConfigError(None, "degree", f"Bezier degree must be >= 3, got {self.degree}")
        if self.cost not in ("torque", "cot"):
            raise ConfigError(None, "cost", f"unknown cost {self.cost!r} (torque or cot)")
        if not (isinstance(self.hessian_chunk, int) and self.hessian_chunk >= 0):
            raise ConfigError(
                None, "hessian_chunk", f"must be an int >= 0, got {self.hessian_chunk!r}"
            )
        if not 0 < self.T_min < self.T_max:
            raise ConfigError(
                None, "T_min", f"need 0 < T_min < T_max (s), got {self.T_min}, {self.T_max}"
            )
        if not self.loop_omega > 0:
            raise ConfigError(None, "loop_omega", f"must be > 0 (1/s), got {self.loop_omega}")
        if self.objective_scale is None:  # the cost's default, resolved here once
            object.__setattr__(self, "objective_scale", OBJECTIVE_SCALE[self.cost])
        if not self.objective_scale > 0:
            raise ConfigError(None, "objective_scale", f"must be > 0, got {self.objective_scale}")


class Layout(NamedTuple):
    n: int
    nu: int
    nc: int
    nl: int

    @property
    def size(self) -> int:
        return 3 * self.n + self.nu + self.nc + self.nl

    def split(self, w):
        n, nu, nc = self.n, self.nu, self.nc
        o = np.cumsum([0, n, n, n, nu, nc, self.nl])
        return tuple(w[..., o[i] : o[i + 1]] for i in range(6))


class Gait(NamedTuple):
    """A solved (or guessed) step in physical units, opt coordinates."""

    t: np.ndarray  # (nn,) node times
    q: np.ndarray  # (nn, n)
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray  # (nn, nu) joint torques (Nm)
    lam_c: np.ndarray  # (nn, nc) stance wrench, world frame at the foot site
    lam_l: np.ndarray  # (nn, nl) loop forces
    T: float
    alpha: np.ndarray  # (n_out, M + 1)
    impulse: np.ndarray  # (nc + nl,) impact impulse


class GaitProblem:
    """The collocation NLP of one step for ``robot`` with settings ``config``.

    Targets p (a jnp array, so a batch of problems can share one compiled function):
    [step_length (m), speed (m/s), step_width (m, lateral foot separation; ignored for a
    planar robot), clearance (m, swing-foot height at mid-step)].
    """

    def __init__(self, robot: Robot, config: GaitConfig = GaitConfig()):
        self.robot, self.config = robot, config
        st, sw = config.stance, "right" if config.stance == "left" else "left"
        self.stance, self.swing = robot.contacts[st], robot.contacts[sw]
        self.rows_c = hybrid.contact_rows(robot, self.stance)
        self.rows_sw = hybrid.contact_rows(robot, self.swing)
        opt = robot.opt
        names = config.outputs or robot.actuators
        self.out_idx = np.array([opt.jnt_qposadr[opt.joint_id(j)] for j in names])
        self.lay = Layout(opt.nv, robot.nu, len(self.rows_c), len(opt.loops))
        self.mg = robot.opt.total_mass * float(np.linalg.norm(np.asarray(opt.gravity)))
        self.u_scale = np.where(np.isfinite(robot.u_max), robot.u_max, 100.0)
        self.hs = config.scheme == "hermite_simpson"
        self.per_stage = 2 if self.hs else 1
        self.n_nodes = config.n_intervals * self.per_stage + 1
        self.n_alpha = len(self.out_idx) * (config.degree + 1)
        self.n_imp = len(self.rows_sw) + self.lay.nl
        self.n_cone = hybrid.n_cone_rows(robot, self.stance)
        self.mu = config.mu or robot.friction
        self.site_st = opt.site_id(self.stance.site)
        self.site_sw = opt.site_id(self.swing.site)
        self.planar = robot.base == "planar"
        # the swing foot's side of the stance foot (+1: +y) and the least gap between them
        self.side = -1.0 if config.stance == "left" else 1.0
        gap = config.foot_gap
        if gap is None:
            gap = self.stance.half_width + self.swing.half_width + 0.02
        if not (np.isfinite(gap) and gap >= 0):
            raise ConfigError(None, "foot_gap", f"a distance >= 0 (m), got {gap!r}")
        self.foot_gap = float(gap)
        vt = config.touchdown_speed
        if vt is not None and not (np.isfinite(vt) and vt > 0):
            raise ConfigError(None, "touchdown_speed", f"a speed > 0 (m/s), got {vt!r}")
        self.n_td = 0 if vt is None else 2 * len(self.rows_sw)
        self.nlp = self._build_nlp()

    # ---- targets ----------------------------------------------------------------------
    def targets(self, step_length, speed, step_width=None, clearance=None) -> jnp.ndarray:
        if step_width is None:
            step_width = self.nominal_step_width
        if clearance is None:
            clearance = 0.05 if not self.planar else 0.03
        return jnp.array([step_length, speed, step_width, clearance], dtype=jnp.float64)

    @property
    def nominal_step_width(self) -> float:
        kin = hm.forward_kinematics(self.robot.opt, jnp.asarray(self.robot.q_nominal))
        s = hm.all_sites(self.robot.opt, kin)
        return float(abs(s.pos[self.site_st, 1] - s.pos[self.site_sw, 1]))

    # ---- per-node pieces ------------------------------------------------------------
    def _node(self, w, p):
        """Equality rows (dynamics, contact and loop accelerations) and inequality rows
        (wrench cone, swing height, clearance, on 3D robots the feet's gap) of one node."""
        robot, opt, lay = self.robot, self.robot.opt, self.lay
        q, v, a, u, lc, ll = lay.split(w)

        optd = opt.astype(q.dtype)
        kin = hm.forward_kinematics(optd, q)
        vel = _velocities(optd, kin, v)
        tau_id = _rne(optd, kin, v, a, vel=vel)
        bm = bias_motion(optd, kin, v)
        sites = hm.all_sites(optd, kin)
        Jc = sp.take(sp.take(sites.jac, self.site_st), self.rows_c)
        p_st, p_sw = sp.take(sites.pos, self.site_st), sp.take(sites.pos, self.site_sw)
        loops = loops_from_kinematics(optd, kin)
        Jl = loops.jac
        dJc_v = sp.take(point_bias_acc(bm, optd.site_body[self.site_st], p_st), self.rows_c)
        dJl_v = loops_bias_acc(optd, kin, bm)
        B = jnp.asarray(robot.B, q.dtype)
        f = self.mg
        dyn = (tau_id - B @ (u * self.u_scale) - Jc.T @ (lc * f) - Jl.T @ (ll * f)) / f
        acc_c = Jc @ a + dJc_v
        w_l = self.config.loop_omega
        acc_l = Jl @ a + dJl_v + 2.0 * w_l * (Jl @ v) + w_l**2 * loops.residual
        eq = jnp.concatenate([dyn, acc_c, acc_l])
        cone = hybrid.wrench_cone(lc, self.stance, self.mu)
        rows = [cone, p_sw[2:3], p_sw[2:3] - p[3]]
        if not self.planar:  # the swing foot stays on its side, foot_gap away
            rows.append(self.side * (p_sw[1:2] - p_st[1:2]) - self.foot_gap)
        return eq, jnp.concatenate(rows)

    @property
    def n_node_eq(self) -> int:
        lay = self.lay
        return lay.n + lay.nc + lay.nl

    @property
    def n_node_ineq(self) -> int:
        return self.n_cone + 2 + (0 if self.planar else 1)

    def _running_cost(self, w):
        q, v, a, u, lc, ll = self.lay.split(w)
        if self.config.cost == "torque":
            return jnp.sum((u * self.u_scale) ** 2)
        # cost of transport integrand: positive mechanical power, smoothed
        omega = jnp.asarray(self.robot.B).T @ v
        power = u * self.u_scale * omega
        return jnp.sum(jnp.sqrt(power**2 + 1e-2))

    def _cost_scale(self, p):
        if self.config.cost == "torque":
            return 1.0 / (self.mg**2)  # dimensionless-ish: (Nm / mg)^2 s
        return 1.0 / (self.mg * p[0])  # cost of transport: energy / (m g L)

    # ---- stage and boundary functions ----------------------------------------------
    def _theta(self, theta):
        T = theta[0]
        alpha = theta[1 : 1 + self.n_alpha].reshape(len(self.out_idx), self.config.degree + 1)
        return T, alpha

    def _vc_acc(self, w, alpha, T, tau):
        """Virtual constraint at the acceleration level: T^2 a[out] - B''(tau)."""
        a = self.lay.split(w)[2]
        return T**2 * sp.take(a, self.out_idx) - bz.bezier(alpha, tau, 2)

    @property
    def n_interval(self) -> int:
        """Rows of a stage's interval part: defects, then the nodes' virtual constraints."""
        return (4 if self.hs else 2) * self.lay.n + self.per_stage * len(self.out_idx)

    def _stage_fn(self, x, link, theta, p, d):
        """d = [tau_knot, tau_mid, on_knot_h, on_mid_h, on_knot_clear, on_mid_clear].
        Rows: [node eqs (knot, mid), defects, virtual constraints (knot, mid), node ineqs]."""
        nw = self.lay.size
        eqs, ins = [], []
        for j in range(self.per_stage):
            e, i = self._node(x[j * nw : (j + 1) * nw], p)
            eqs.append(e)
            ins.append(i)
        cost, inter = self._interval(jnp.concatenate([x, link, theta]), p, d)
        return cost, jnp.concatenate([*eqs, inter, *ins])

    def _split_g(self, g):
        nw = self.lay.size
        o = 1 + self.n_alpha
        return g[:o], g[o : o + nw], g[o + nw :]

    def _bnd_fn(self, x0, g, p):
        theta, wN, Lam = self._split_g(g)
        T, alpha = self._theta(theta)
        eq_N, in_N = self._node(wN, p)
        rest, imp_cone = self._bnd_rest(x0, g, p)
        return 0.0 * T, jnp.concatenate([eq_N, rest, in_N[: self.n_cone], imp_cone])

    def _bnd_rest(self, x0, g, p):
        """Boundary rows other than the final node's own: start, guard, impact, periodicity,
        speed (equalities) and the impulse cone and the landing speed (inequalities)."""
        robot, opt, lay = self.robot, self.robot.opt, self.lay
        theta, wN, Lam = self._split_g(g)
        T, alpha = self._theta(theta)
        L, speed, W = p[0], p[1], p[2]
        q0, v0, *_ = lay.split(x0[: lay.size])
        qN, vN, aN, *_ = lay.split(wN)
        kin0 = hm.forward_kinematics(opt, q0)
        s0 = hm.all_sites(opt, kin0)
        kinN = hm.forward_kinematics(opt, qN)
        sN = hm.all_sites(opt, kinN)
        M = self.config.degree
        # start: stance foot pinned at the origin (horizontally), on the manifold
        pin = s0.pos[self.site_st][:1] if self.planar else s0.pos[self.site_st][:2]
        y0 = sp.take(q0, self.out_idx) - alpha[:, 0]
        dy0 = T * sp.take(v0, self.out_idx) - M * (alpha[:, 1] - alpha[:, 0])
        vc_N = T**2 * sp.take(aN, self.out_idx) - bz.bezier(alpha, 1.0, 2)
        # end: guard (swing foot on the ground), step length and width, foot flat, no yaw
        p_sw, R_sw = sN.pos[self.site_sw], sN.mat[self.site_sw]
        guard = [p_sw[2:3], p_sw[0:1] - L]
        if not self.planar:
            guard.append(p_sw[1:2] - self.side * W)
        if self.swing.type == "flat":
            guard.append(jnp.stack([R_sw[0, 2], R_sw[1, 2], R_sw[1, 0]]))
        # impact: M (v+ - v-) = J^T Lambda, J v+ = 0, with v+ the relabelled start velocity
        S = jnp.asarray(robot.mirror, q0.dtype)
        v_plus = S @ v0
        optd = opt.astype(qN.dtype)
        Mq = _crba(optd, kinN)
        J_imp = jnp.concatenate(
            [sp.take(sN.jac[self.site_sw], self.rows_sw), loops_from_kinematics(optd, kinN).jac], 0
        )
        m_tot = robot.opt.total_mass
        imp = jnp.concatenate(
            [(Mq @ (v_plus - vN) - J_imp.T @ (Lam * m_tot)) / m_tot, J_imp @ v_plus]
        )
        keep = np.setdiff1d(np.arange(lay.n), hybrid.horizontal_base(robot))
        period = (q0 - S @ qN)[keep]
        rest = jnp.concatenate([pin, y0, dy0, vc_N, *guard, imp, period,
                                (T * speed - L)[None]])  # fmt: skip
        imp_cone = hybrid.wrench_cone(Lam[: len(self.rows_sw)], self.swing, self.mu)
        if self.n_td:  # the landing: |J_sw v-| per component within touchdown_speed
            v_td = sN.jac[self.site_sw][self.rows_sw] @ vN
            if self.swing.type == "flat":  # [linear (3), angular (3)]: the angular at the toe
                v_td = v_td * jnp.asarray([1.0] * 3 + [self.swing.half_length] * 3, vN.dtype)
            vt = self.config.touchdown_speed
            imp_cone = jnp.concatenate([imp_cone, vt - v_td, vt + v_td])
        return rest, imp_cone

    # ---- derivatives by structure ----------------------------------------------------
    def _node_derivs(self, wn, p, y_eq, y_in, hessian):
        """Jacobians of the node's equality and inequality rows and, with ``hessian``, the
        Hessian of y . rows: one forward pass over the node's variables, through the
        function and its y-weighted gradient together (a Jacobian of (c, grad(y . c)) gives
        both, the tangents of c being computed on the way to those of the gradient)."""
        ne = self.n_node_eq
        rows = lambda w: jnp.concatenate(self._node(w, p))  # noqa: E731
        if not hessian:
            J = jax.jacfwd(rows)(wn)
            return J[:ne], J[ne:], None
        both = _with_weighted_gradient(rows, jnp.concatenate([y_eq, y_in]))
        J, H = _jacfwd_chunked(both, wn, self.config.hessian_chunk)
        return J[:ne], J[ne:], H

    def _interval(self, w, p, d):
        """(cost, [defects, virtual constraints]) of a stage from w = [x, link, theta]."""
        nw, ps = self.lay.size, self.per_stage
        x, link, theta = w[: ps * nw], w[ps * nw : (ps + 1) * nw], w[(ps + 1) * nw :]
        T, alpha = self._theta(theta)
        lay, h = self.lay, T / self.config.n_intervals
        qk, vk, ak, *_ = lay.split(x[:nw])
        qn, vn, an, *_ = lay.split(link)
        rc = self._running_cost
        if self.hs:
            qm, vm, am, *_ = lay.split(x[nw:])
            defect = [
                qm - (0.5 * (qk + qn) + h / 8 * (vk - vn)),
                vm - (0.5 * (vk + vn) + h / 8 * (ak - an)),
                qn - qk - h / 6 * (vk + 4 * vm + vn),
                vn - vk - h / 6 * (ak + 4 * am + an),
            ]
            cost = h / 6 * (rc(x[:nw]) + 4 * rc(x[nw:]) + rc(link))
        else:
            defect = [qn - qk - h / 2 * (vk + vn), vn - vk - h / 2 * (ak + an)]
            cost = h / 2 * (rc(x[:nw]) + rc(link))
        vc = [self._vc_acc(x[j * nw : (j + 1) * nw], alpha, T, d[j]) for j in range(ps)]
        return cost * self._cost_scale(p), jnp.concatenate(defect + vc)

    def _block_layout(self, nlp, z, y):
        """(X, g, stage multipliers (K, ncs), boundary multipliers, the boundary's rows
        between its node equalities and its cones, the stage rows' first inequality)."""
        K = nlp.K
        X, g = nlp.split(z)
        n_rest = (nlp.ncb - self.n_node_eq - self.n_cone
                  - hybrid.n_cone_rows(self.robot, self.swing) - self.n_td)  # fmt: skip
        o_in = self.per_stage * self.n_node_eq + self.n_interval
        return X, g, y[: K * nlp.ncs].reshape(K, nlp.ncs), y[K * nlp.ncs :], n_rest, o_in

    def _node_blocks(self, nlp, z, y, sigma, p, hessian=True):
        """The node derivatives (the dynamics differentiated over one node's variables) of
        every node, stage k's nodes j = 0 .. ps-1 then the final knot, in one vmap: most of
        the derivative code (``StageNLP.blocks_pre``: a program of its own)."""
        nw, ps, ne, ni = self.lay.size, self.per_stage, self.n_node_eq, self.n_node_ineq
        X, g, Ys, yb, n_rest, o_in = self._block_layout(nlp, z, y)
        K, wN = nlp.K, self._split_g(g)[1]
        W = jnp.concatenate([X.reshape(K * ps, nw), wN[None]], 0)
        y_eq = jnp.concatenate([Ys[:, : ps * ne].reshape(K * ps, ne), yb[None, :ne]], 0)
        y_cone_N = yb[ne + n_rest : ne + n_rest + self.n_cone]
        y_in_N = jnp.concatenate([y_cone_N, jnp.zeros(ni - self.n_cone, z.dtype)])
        y_in = jnp.concatenate([Ys[:, o_in : o_in + ps * ni].reshape(K * ps, ni), y_in_N[None]])
        return jax.vmap(lambda w, ye, yi: self._node_derivs(w, p, ye, yi, hessian))(W, y_eq, y_in)

    def _bnd_pre(self, nlp, z, y, sigma, p):
        """The boundary's nonlinear derivatives (:meth:`_bnd_derivs`: the impact's mass
        matrix and contact Jacobian differentiated twice) at the NLP's arguments: the
        second of ``StageNLP.blocks_pre``'s programs."""
        X, g, _, yb, n_rest, _ = self._block_layout(nlp, z, y)
        return self._bnd_derivs(X[0], g, yb, p, True, n_rest)

    def _cost_range(self) -> tuple[int, int]:
        """(start, size) in a node's variables of those the running cost is nonlinear in
        (torque: u; cost of transport: v, a, u, the accelerations entering in neither)."""
        lay = self.lay
        if self.config.cost == "torque":
            return 3 * lay.n, lay.nu
        return lay.n, 2 * lay.n + lay.nu

    def _interval_hessian_layout(self):
        """(T's index t in a stage's argument, the cost block's start in each of its
        ps + 1 nodes (the link last), the block's size): :meth:`_interval_hessian`'s
        directions and where its blocks lie."""
        nw, ps = self.lay.size, self.per_stage
        c0, nc = self._cost_range()
        return (ps + 1) * nw, [j * nw + c0 for j in range(ps + 1)], nc

    def _interval_hessian(self, rows, w, wts):
        """The Hessian of wts . rows(w) over a stage's argument w = [x, link, theta], by
        its structure: the defects and virtual constraints are linear but for products of
        the step time T with velocities and accelerations (h = T / N, T^2 a), the cost is h
        times the nodes' running costs; so the Hessian is T's row and column and one block
        per node over its cost variables (:meth:`_cost_range`). Those 1 + nodes x size
        directions (37 of 361 on Digit, torque cost) are pushed through the weighted
        gradient instead of all of them. Returns (T's row (nw,), [node blocks])."""
        t, starts, nc = self._interval_hessian_layout()  # theta = [T, alpha]
        dirs = np.concatenate([[t], *[s + np.arange(nc) for s in starts]])
        grad = jax.grad(lambda w: jnp.dot(wts, rows(w)))
        basis = jnp.eye(w.shape[0], dtype=w.dtype)[dirs]
        Hd = jax.vmap(lambda v: jax.jvp(grad, (w,), (v,))[1])(basis)  # rows dirs of H
        blocks = [Hd[1 + j * nc : 1 + (j + 1) * nc, s : s + nc] for j, s in enumerate(starts)]
        return Hd[0], blocks

    def _blocks(self, nlp, z, y, sigma, p, hessian, pre=None, compact=False):
        """All derivative blocks at once: the node derivatives (:meth:`_node_blocks`) and
        the boundary's nonlinear ones (:meth:`_bnd_pre`), or ``pre``, the two computed
        apart; the cheap interval parts (defects, virtual constraints, cost) in one vmap
        over stages; the boundary assembled once. The stage Hessian is a
        :class:`~hzdjax.collocation.nlp.StageHessian` (the nodes' blocks, T's row): with
        ``compact`` as such, else dense."""
        from hzdjax.collocation.nlp import StageBlocks, StageHessian

        nw, ps, ne, ni = self.lay.size, self.per_stage, self.n_node_eq, self.n_node_ineq
        X, g, Ys, yb, n_rest, o_in = self._block_layout(nlp, z, y)
        K, n_int, theta = nlp.K, self.n_interval, self._split_g(g)[0]
        if pre is None:
            pre = (self._node_blocks(nlp, z, y, sigma, p, hessian),
                   self._bnd_derivs(X[0], g, yb, p, hessian, n_rest))  # fmt: skip
        (J_eq, J_in, Hn), bnd = pre
        # stage blocks over w_k = [x_k, link_k, theta]
        links = nlp.links(X, g)
        Wst = jnp.concatenate([X, links, jnp.broadcast_to(theta, (K, theta.shape[0]))], 1)
        nwt = Wst.shape[1]
        y_int = Ys[:, ps * ne : ps * ne + n_int]
        d_all = jnp.asarray(nlp.stage_data)

        def interval(w, yd, d):
            fn = lambda w: self._interval(w, p, d)

            def rows(w):  # cost and rows together
                f, c = fn(w)
                return jnp.concatenate([f[None], c])

            J = jax.jacfwd(rows)(w)
            # the cost's gradient (row 0) apart: a slice fused into its consumers kept the
            # whole transposed Jacobian alive through the solver's iteration (3.7 MB a
            # Digit gait at its peak, H200)
            gf = jax.lax.optimization_barrier(J[0])
            if not hessian:
                return J[1:], gf, None, None
            wts = jnp.concatenate([jnp.atleast_1d(jnp.asarray(sigma, w.dtype)), yd])
            line, blocks = self._interval_hessian(rows, w, wts)
            return J[1:], gf, line, blocks

        J_int, gf, line, Hcost = jax.vmap(interval)(Wst, y_int, d_all)
        Jc = jnp.zeros((K, nlp.ncs, nwt), z.dtype)
        Jc = Jc.at[:, ps * ne : ps * ne + n_int].set(J_int)
        for j in range(ps):
            nodes = np.arange(K) * ps + j
            c = slice(j * nw, (j + 1) * nw)
            Jc = Jc.at[:, j * ne : (j + 1) * ne, c].set(J_eq[nodes])
            Jc = Jc.at[:, o_in + j * ni : o_in + (j + 1) * ni, c].set(J_in[nodes])
        if hessian:  # each node's block with its running cost's; the link's cost apart
            t, starts, nc = self._interval_hessian_layout()
            c0 = starts[0]  # the cost block's start within a node
            blocks = [Hn[np.arange(K) * ps + j].at[:, c0 : c0 + nc, c0 : c0 + nc].add(Hcost[j])
                      for j in range(ps)] + [Hcost[ps]]  # fmt: skip
            start = [j * nw for j in range(ps)] + [starts[ps]]
            H = StageHessian(blocks, start, line, t, nwt)
            H = H if compact else H.dense()
        else:
            H = jnp.zeros((0, 0), z.dtype)
        Hn_N = Hn[-1] if hessian else None
        Jb, Hb = self._bnd_blocks(X[0], g, yb, hessian, J_eq[-1], J_in[-1], Hn_N, n_rest, bnd)
        return StageBlocks(Jc, gf, H, Jb, jnp.zeros(Jb.shape[1], z.dtype), Hb)

    def _bnd_index(self):
        """Indices in [x0, g] of the boundary's nonlinear variables (q0, v0, T, qN, vN,
        aN, Lambda), of alpha (entering linearly), and of the final node."""
        nw, lay = self.lay.size, self.lay
        nx = self.per_stage * nw
        gN = nx + 1 + self.n_alpha
        nl = np.concatenate([np.arange(2 * lay.n), [nx], gN + np.arange(3 * lay.n),
                             gN + nw + np.arange(self.n_imp)])  # fmt: skip
        return nl, nx + 1 + np.arange(self.n_alpha), gN + np.arange(nw)

    def _bnd_derivs(self, x0, g, yb, p, hessian, n_rest):
        """Derivatives of the boundary rows other than the final node's own (start, guard,
        impact, periodicity, impact cone) over the nonlinear variables (Jacobian, and with
        ``hessian`` the Hessian of their y-weighted sum) and over alpha (Jacobian)."""
        nx = self.per_stage * self.lay.size
        wb = jnp.concatenate([x0, g])
        ne = self.n_node_eq
        idx_nl, idx_a, _ = self._bnd_index()
        n_ic = yb.shape[0] - ne - n_rest - self.n_cone

        def rest(v_nl, v_a):
            full = sp.put(sp.put(wb, idx_nl, v_nl), idx_a, v_a)
            r, ic = self._bnd_rest(full[:nx], full[nx:], p)
            return jnp.concatenate([r, ic])

        v_nl, v_a = sp.take(wb, idx_nl), sp.take(wb, idx_a)
        y_r = jnp.concatenate([yb[ne : ne + n_rest], yb[yb.shape[0] - n_ic :]])
        if hessian:  # as in _node_derivs: Jacobian and Hessian from one forward pass
            both = _with_weighted_gradient(lambda v: rest(v, v_a), y_r)
            J_r_nl, H_r = _jacfwd_chunked(both, v_nl, self.config.hessian_chunk)
        else:
            J_r_nl, H_r = jax.jacfwd(rest, argnums=0)(v_nl, v_a), None
        J_r_a = jax.jacfwd(rest, argnums=1)(v_nl, v_a)
        return J_r_nl, J_r_a, H_r

    def _bnd_blocks(self, x0, g, yb, hessian, J_eq, J_in, Hn, n_rest, bnd):
        """The boundary blocks from the final node's derivatives and the rest's
        (:meth:`_bnd_derivs`)."""
        wb = jnp.concatenate([x0, g])
        ne = self.n_node_eq
        idx_nl, idx_a, idx_N = self._bnd_index()
        n_ic = yb.shape[0] - ne - n_rest - self.n_cone
        J = jnp.zeros((yb.shape[0], wb.shape[0]), wb.dtype)
        J = J.at[:ne, idx_N].set(J_eq)
        J = J.at[ne + n_rest : ne + n_rest + self.n_cone, idx_N].set(J_in[: self.n_cone])
        J_r_nl, J_r_a, H_r = bnd
        rows = np.concatenate([ne + np.arange(n_rest), yb.shape[0] - n_ic + np.arange(n_ic)])
        J = J.at[rows[:, None], idx_nl[None, :]].set(J_r_nl)
        J = J.at[rows[:, None], idx_a[None, :]].set(J_r_a)
        if not hessian:
            return J, jnp.zeros((0, 0), wb.dtype)
        H = jnp.zeros((wb.shape[0], wb.shape[0]), wb.dtype)
        H = H.at[idx_nl[:, None], idx_nl[None, :]].add(H_r)
        return J, H.at[idx_N[:, None], idx_N[None, :]].add(Hn)

    # ---- assembling the NLP -----------------------------------------------------------
    def _stage_data(self) -> np.ndarray:
        N, hs = self.config.n_intervals, self.hs
        k = np.arange(N)
        tau_k, tau_m = k / N, (k + 0.5) / N
        on_kh = (k > 0).astype(float)  # the swing foot leaves the ground at the first knot
        on_mh = np.ones(N)
        if N % 2 == 0 or not hs:
            on_kc = (k == N // 2).astype(float)
            on_mc = np.zeros(N)
        else:
            on_kc, on_mc = np.zeros(N), (k == N // 2).astype(float)
        return np.stack([tau_k, tau_m, on_kh, on_mh, on_kc, on_mc], 1)

    def _build_nlp(self) -> StageNLP:
        lay, N, robot = self.lay, self.config.n_intervals, self.robot
        nw = lay.size
        ne, ni = self.n_node_eq, self.n_node_ineq
        d = self._stage_data()
        n_def = self.n_interval
        nodes = self.per_stage
        ncs = nodes * ne + n_def + nodes * ni
        cl = np.zeros((N, ncs))
        cu = np.zeros((N, ncs))
        o = nodes * ne + n_def
        for j in range(nodes):  # inequality rows: cone, height, clearance (, foot gap) >= 0
            r = o + j * ni
            cu[:, r : r + ni] = INF
            cl[:, r + self.n_cone] = np.where(d[:, 2 + j] > 0, 0.0, -INF)
            cl[:, r + self.n_cone + 1] = np.where(d[:, 4 + j] > 0, 0.0, -INF)
        # boundary rows: equalities then the final cone and the impulse cone (>= 0)
        x0 = jnp.zeros(self.per_stage * nw)
        g0 = jnp.zeros(1 + self.n_alpha + nw + self.n_imp)
        _, b = jax.eval_shape(self._bnd_fn, x0, g0, jnp.zeros(4))
        ncb = b.shape[0]
        n_ineq_b = self.n_cone + hybrid.n_cone_rows(robot, self.swing) + self.n_td
        cl_b, cu_b = np.zeros(ncb), np.zeros(ncb)
        cu_b[ncb - n_ineq_b :] = INF
        xl1, xu1 = self._node_bounds()
        xl = np.tile(xl1, (N, nodes))
        xu = np.tile(xu1, (N, nodes))
        gl = np.concatenate([[self.config.T_min], np.full(self.n_alpha, -INF), xl1,
                             np.full(self.n_imp, -INF)])  # fmt: skip
        gu = np.concatenate([[self.config.T_max], np.full(self.n_alpha, INF), xu1,
                             np.full(self.n_imp, INF)])  # fmt: skip
        link_g = tuple(range(1 + self.n_alpha, 1 + self.n_alpha + nw))
        return StageNLP(
            K=N, nx=nodes * nw, ng=len(gl), nlink=nw, ntheta=1 + self.n_alpha,
            link_g=link_g, stage_fn=self._stage_fn, bnd_fn=self._bnd_fn, stage_data=d,
            blocks_fn=self._blocks, blocks_pre=(self._node_blocks, self._bnd_pre),
            cl_s=cl, cu_s=cu, cl_b=cl_b, cu_b=cu_b, xl=xl, xu=xu, gl=gl, gu=gu,
            objective_scale=float(self.config.objective_scale),
        )  # fmt: skip

    def _node_bounds(self):
        r, lay = self.robot, self.lay
        ts = self.config.torque_scale
        ql, qu = r.q_lower.copy(), r.q_upper.copy()
        zi = 2  # base height stays positive
        ql[zi if not self.planar else 1] = 0.0
        if self.planar:
            ql[1] = 0.0
        vl, vu = -r.v_max, r.v_max
        a = np.full(lay.n, INF)
        umax = np.where(np.isfinite(r.u_max), r.u_max * ts, INF) / self.u_scale
        lo = np.concatenate([ql, vl, -a, -umax, np.full(lay.nc + lay.nl, -INF)])
        hi = np.concatenate([qu, vu, a, umax, np.full(lay.nc + lay.nl, INF)])
        return lo, hi

    # ---- views ------------------------------------------------------------------------
    def node_times(self, T) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.n_nodes) * T

    def unpack(self, z) -> Gait:
        """Flat solution vector -> :class:`Gait` (physical units)."""
        z = np.asarray(z)
        X, g = z[: self.nlp.K * self.nlp.nx], z[self.nlp.K * self.nlp.nx :]
        nw = self.lay.size
        theta, wN, Lam = np.split(g, [1 + self.n_alpha, 1 + self.n_alpha + nw])
        W = np.concatenate([X.reshape(-1, nw), wN[None]], 0)
        q, v, a, u, lc, ll = self.lay.split(W)
        T, alpha = self._theta(theta)
        return Gait(
            t=self.node_times(float(T)), q=q, v=v, a=a, u=u * self.u_scale,
            lam_c=lc * self.mg, lam_l=ll * self.mg, T=float(T), alpha=np.asarray(alpha),
            impulse=Lam * self.robot.opt.total_mass,
        )  # fmt: skip

    def pack(self, gait: Gait) -> jnp.ndarray:
        """Inverse of :meth:`unpack` (jit-able: a warm start from another gait's arrays)."""
        W = jnp.concatenate(
            [gait.q, gait.v, gait.a, gait.u / self.u_scale, gait.lam_c / self.mg,
             gait.lam_l / self.mg], 1,
        )  # fmt: skip
        X, wN = W[:-1].reshape(-1), W[-1]
        g = jnp.concatenate([jnp.atleast_1d(gait.T), jnp.ravel(gait.alpha), wN,
                             gait.impulse / self.robot.opt.total_mass])  # fmt: skip
        return jnp.concatenate([X, g])

    def size_report(self, sparsity=None) -> dict:
        out = {
            "variables": self.nlp.n,
            "constraints": self.nlp.m,
            "equalities": int(
                np.sum(
                    np.concatenate([self.nlp.cl_s.ravel(), self.nlp.cl_b])
                    == np.concatenate([self.nlp.cu_s.ravel(), self.nlp.cu_b])
                )
            ),  # fmt: skip
            "stages": self.nlp.K,
            "nodes": self.n_nodes,
        }
        if sparsity is not None:
            out |= {"jacobian_nnz": sparsity.nnz_jac, "hessian_nnz": sparsity.nnz_hess}
        return out


def _jacfwd_chunked(f, w, chunk: int):
    """``jax.jacfwd(f)(w)`` with the tangents pushed ``chunk`` at a time (a ``lax.map`` over
    groups of basis vectors, each group vmapped): the same values, the working memory of
    ``chunk`` tangents instead of all of them. Fewer than 4 groups: all at once (the loop
    would cost more compile time than the memory it saves; the five-link walker's case)."""
    n = w.shape[0]
    if chunk == 0 or n < 4 * chunk:
        return jax.jacfwd(f)(w)
    groups = -(-n // chunk)
    basis = jnp.eye(groups * chunk, n, dtype=w.dtype).reshape(groups, chunk, n)
    cols = jax.lax.map(jax.vmap(lambda v: jax.jvp(f, (w,), (v,))[1]), basis)
    return jax.tree_util.tree_map(
        lambda a: jnp.moveaxis(a.reshape(groups * chunk, *a.shape[2:])[:n], 0, -1), cols
    )


def _with_weighted_gradient(c, y):
    """w -> (c(w), grad of y . c at w): its forward Jacobian is (dc/dw, the Hessian of
    y . c), in one pass."""

    def both(w):
        out, vjp = jax.vjp(c, w)
        return out, vjp(y.astype(out.dtype))[0]

    return both
