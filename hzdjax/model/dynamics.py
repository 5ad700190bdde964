"""Mass matrix (CRBA), bias forces (RNEA), passive forces, centre of mass, centroidal
momentum, loop closures: MuJoCo's mj_crb / mj_rne / mj_passive / subtree_com, in JAX.

Every spatial quantity is expressed in the world frame about the world origin, so
propagation along the tree is a sum over ancestors (or descendants): each algorithm is a few
masked matrix products over the static ancestry masks of :class:`TreeMasks`.

Notation:
  I_O (nbody, 6, 6): body spatial inertias about the origin;  crb: composite (subtree) ones;
  cvel (nbody, 6): body spatial velocities;  cacc: velocity-product accelerations (qacc = 0)
  including -gravity at the root (the gravity trick of RNEA).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from hzdjax.model import spatial as sp
from hzdjax.model.kinematics import Kinematics, forward_kinematics
from hzdjax.model.tree import FREE, HINGE, SLIDE, Model


@sp.full_precision
def body_inertias(model: Model, kin: Kinematics) -> jnp.ndarray:
    """(nbody, 6, 6) spatial inertia of each body about the world origin."""
    I_com = kin.xi_mat @ (model.body_inertia[:, :, None] * jnp.swapaxes(kin.xi_mat, -1, -2))
    return sp.spatial_inertia(model.body_mass, kin.xi_pos, I_com)


def _mask(model: Model, name: str, dtype):
    return jnp.asarray(getattr(model.masks, name), dtype)


def mass_matrix(model: Model, qpos: jnp.ndarray) -> jnp.ndarray:
    """(nv, nv) joint-space inertia matrix incl. armature (MuJoCo's mj_fullM of qM)."""
    model = model.astype(qpos.dtype)
    kin = forward_kinematics(model, qpos)
    return _crba(model, kin)


@sp.full_precision
def _crba(model: Model, kin: Kinematics) -> jnp.ndarray:
    dt = kin.cdof.dtype
    crb = jnp.einsum("bc,cij->bij", _mask(model, "subtree", dt), body_inertias(model, kin))
    # F[d] = crb(body of d) cdof[d];  M[d, e] = cdof[e] . F[d] for e an ancestor of d
    F = jnp.einsum("dij,dj->di", sp.take(crb, np.asarray(model.dof_body)), kin.cdof)
    lower = (F @ kin.cdof.T) * _mask(model, "dof_anc", dt)
    M = lower + lower.T - jnp.diag(jnp.diag(lower))
    return M + jnp.diag(model.dof_armature)


@sp.full_precision
def _velocities(model: Model, kin: Kinematics, qvel: jnp.ndarray):
    """Body velocities cvel (nbody, 6) and velocity-product accelerations cacc (nbody, 6)."""
    dt = qvel.dtype
    V = kin.cdof * qvel[:, None]  # each dof's contribution to spatial velocity
    cvel = _mask(model, "body_dof", dt) @ V
    cvel_before = _mask(model, "dof_frame", dt) @ V  # velocity of the frame each dof rides on
    cdof_dot = sp.cross_motion(cvel_before, kin.cdof)
    grav = jnp.concatenate([jnp.zeros(3, dt), -model.gravity])
    cacc = grav + _mask(model, "body_dof", dt) @ (cdof_dot * qvel[:, None])
    return cvel, cacc


def bias_force(model: Model, qpos: jnp.ndarray, qvel: jnp.ndarray) -> jnp.ndarray:
    """(nv,) Coriolis, centrifugal and gravity forces C(q, v) v + g (MuJoCo's qfrc_bias)."""
    model = model.astype(qpos.dtype)
    kin = forward_kinematics(model, qpos)
    return _rne(model, kin, qvel)


def inverse_dynamics(model: Model, qpos, qvel, qacc) -> jnp.ndarray:
    """(nv,) generalised forces M(q) qacc + C(q, v) v + g (RNEA with accelerations, armature
    included): MuJoCo's mj_rne(flg_acc=1) plus armature * qacc."""
    model = model.astype(qpos.dtype)
    kin = forward_kinematics(model, qpos)
    return _rne(model, kin, qvel, qacc)


@sp.full_precision
def _rne(model: Model, kin: Kinematics, qvel: jnp.ndarray, qacc=None, vel=None) -> jnp.ndarray:
    dt = qvel.dtype
    I_O = body_inertias(model, kin)
    cvel, cacc = _velocities(model, kin, qvel) if vel is None else vel
    if qacc is not None:
        cacc = cacc + _mask(model, "body_dof", dt) @ (kin.cdof * qacc[:, None])
    h = jnp.einsum("bij,bj->bi", I_O, cvel)
    f = jnp.einsum("bij,bj->bi", I_O, cacc) + sp.cross_force(cvel, h)
    f_sub = _mask(model, "subtree", dt) @ f  # force transmitted by each body's joint(s)
    tau = jnp.sum(kin.cdof * sp.take(f_sub, np.asarray(model.dof_body)), -1)
    return tau if qacc is None else tau + model.dof_armature * qacc


class BiasMotion(NamedTuple):
    """Body velocities and velocity-product accelerations (qacc = 0, no gravity)."""

    cvel: jnp.ndarray  # (nbody, 6) spatial velocities about the origin
    cacc: jnp.ndarray  # (nbody, 6) d/dt cvel at qacc = 0


def bias_motion(model: Model, kin: Kinematics, qvel: jnp.ndarray) -> BiasMotion:
    cvel, cacc = _velocities(model, kin, qvel)
    grav = jnp.concatenate([jnp.zeros(3, qvel.dtype), -model.gravity])
    return BiasMotion(cvel, cacc - grav)


def point_bias_acc(bm: BiasMotion, body, p_w: jnp.ndarray) -> jnp.ndarray:
    """(6,) J-dot v of a world point p fixed on ``body``: [linear; angular] acceleration at
    qacc = 0 ((k, 6) for k bodies (k,) and points (k, 3)). a_p = a_O + alpha x p + w x v_p
    (classical acceleration of a body point)."""
    cv, ca = sp.take(bm.cvel, body), sp.take(bm.cacc, body)
    w, vO, al, aO = cv[..., :3], cv[..., 3:], ca[..., :3], ca[..., 3:]
    v_p = vO + jnp.cross(w, p_w)
    return jnp.concatenate([aO + jnp.cross(al, p_w) + jnp.cross(w, v_p), al], -1)


def point_velocity(bm: BiasMotion, body: int, p_w: jnp.ndarray) -> jnp.ndarray:
    cv = sp.take(bm.cvel, body)
    w, vO = cv[..., :3], cv[..., 3:]
    return vO + jnp.cross(w, p_w)


class Dynamics(NamedTuple):
    M: jnp.ndarray  # (nv, nv) mass matrix incl. armature
    bias: jnp.ndarray  # (nv,) C v + g
    kin: Kinematics


def dynamics(model: Model, qpos: jnp.ndarray, qvel: jnp.ndarray) -> Dynamics:
    """Mass matrix and bias forces from one forward-kinematics pass."""
    model = model.astype(qpos.dtype)
    kin = forward_kinematics(model, qpos)
    return Dynamics(_crba(model, kin), _rne(model, kin, qvel), kin)


def passive_force(model: Model, qpos: jnp.ndarray, qvel: jnp.ndarray) -> jnp.ndarray:
    """(nv,) joint springs and dampers (MuJoCo's qfrc_passive without fluid forces)."""
    model = model.astype(qpos.dtype)
    parts = []
    for j, t in enumerate(model.jnt_type):
        a, k = model.jnt_qposadr[j], model.jnt_stiffness[j]
        if t in (HINGE, SLIDE):
            parts.append(-k * (qpos[a : a + 1] - model.qpos_spring[a : a + 1]))
            continue
        off = 3 if t == FREE else 0
        lin = [-k * (qpos[a : a + 3] - model.qpos_spring[a : a + 3])] if t == FREE else []
        q, q_ref = qpos[a + off : a + off + 4], model.qpos_spring[a + off : a + off + 4]
        # MuJoCo's mju_subQuat: rotation vector of q_ref^-1 * q, in the joint's local frame
        dq = sp.quat_to_rotvec(sp.quat_mul(sp.quat_conj(q_ref), sp.quat_normalize(q)))
        parts += lin + [-k * dq]
    spring = jnp.concatenate(parts) if parts else jnp.zeros(0, qpos.dtype)
    return spring - model.dof_damping * qvel


class CentreOfMass(NamedTuple):
    pos: jnp.ndarray  # (3,) world position of the whole-body centre of mass
    jac: jnp.ndarray  # (3, nv) its Jacobian


@sp.full_precision
def com(model: Model, qpos: jnp.ndarray) -> CentreOfMass:
    """Whole-body centre of mass and its Jacobian (MuJoCo's subtree_com[0], mj_jacSubtreeCom)."""
    model = model.astype(qpos.dtype)
    kin = forward_kinematics(model, qpos)
    m = model.body_mass
    total = jnp.sum(m)
    pos = jnp.sum(m[:, None] * kin.xi_pos, 0) / total
    # J_com = sum_b m_b J_b(com_b) / M, with J_b the body-COM point Jacobians
    ang, lin = kin.cdof[:, :3], kin.cdof[:, 3:]
    Jp = lin[None] + jnp.cross(ang[None], kin.xi_pos[:, None, :])  # (nbody, nv, 3)
    Jp = Jp * jnp.asarray(model.masks.body_dof, qpos.dtype)[:, :, None]
    jac = jnp.einsum("b,bdi->id", m, Jp) / total
    return CentreOfMass(pos, jac)


@sp.full_precision
def centroidal_momentum_matrix(model: Model, qpos: jnp.ndarray) -> jnp.ndarray:
    """(6, nv) centroidal momentum matrix A_G: [angular momentum about the COM; linear
    momentum] = A_G qvel (Orin & Goswami)."""
    model = model.astype(qpos.dtype)
    kin = forward_kinematics(model, qpos)
    dt = qpos.dtype
    crb = jnp.einsum("bc,cij->bij", _mask(model, "subtree", dt), body_inertias(model, kin))
    # momentum about the origin: h_O = sum_b I_O,b cvel_b = sum_d crb(body d) cdof_d qvel_d
    A_O = jnp.einsum("dij,dj->id", sp.take(crb, np.asarray(model.dof_body)), kin.cdof)
    c = jnp.sum(model.body_mass[:, None] * kin.xi_pos, 0) / jnp.sum(model.body_mass)
    # shift the angular part to the COM: L_G = L_O - c x p
    L = A_O[:3] - jnp.cross(c[None, :], A_O[3:].T).T
    return jnp.concatenate([L, A_O[3:]], 0)


# ---- loop closures ------------------------------------------------------------------


class LoopState(NamedTuple):
    residual: jnp.ndarray  # (nr,) stacked residuals of all loops (m)
    jac: jnp.ndarray  # (nr, nv) their Jacobian


def loop_closures(model: Model, qpos: jnp.ndarray) -> LoopState:
    """Residuals and Jacobians of the model's loop closures.

    connect: p1 - p2 (3 rows, MuJoCo's efc_pos order); distance: |p1 - p2| - L (1 row).
    """
    model = model.astype(qpos.dtype)
    kin = forward_kinematics(model, qpos)
    return loops_from_kinematics(model, kin)


class _LoopIndex(NamedTuple):
    """Static arrays of a model's loops, all loops at once (L = number of loops)."""

    body1: np.ndarray  # (L,)
    body2: np.ndarray  # (L,)
    anchor1: np.ndarray  # (L, 3) body frames
    anchor2: np.ndarray  # (L, 3)
    length: np.ndarray  # (L,) distance loops' lengths (0 for connect)
    conn: np.ndarray  # connect loops' ids
    dist: np.ndarray  # distance loops' ids
    order: np.ndarray | None  # rows [connect loops' 3 each, distance loops' 1 each] -> loop
    # order; None where that is already the loop order (loops of one kind)


def _loop_index(model: Model) -> _LoopIndex:
    lps = model.loops
    kinds = np.array([lp.kind for lp in lps])
    conn, dist = np.flatnonzero(kinds == "connect"), np.flatnonzero(kinds != "connect")
    first = np.cumsum([0] + [3 if k == "connect" else 1 for k in kinds])  # each loop's row
    rows = np.concatenate([first[i] + np.arange(3) for i in conn] + [first[dist]]).astype(int)
    order = None if (rows == np.arange(len(rows))).all() else np.argsort(rows)
    return _LoopIndex(
        body1=np.array([lp.body1 for lp in lps], int),
        body2=np.array([lp.body2 for lp in lps], int),
        anchor1=np.array([lp.anchor1 for lp in lps], float).reshape(-1, 3),
        anchor2=np.array([lp.anchor2 for lp in lps], float).reshape(-1, 3),
        length=np.array([0.0 if lp.kind == "connect" else lp.length for lp in lps]),
        conn=conn, dist=dist, order=order,
    )  # fmt: skip


def _loop_points(kin: Kinematics, li: _LoopIndex):
    """(L, 3) world positions of the loops' two anchors."""
    dt = kin.x_pos.dtype
    a1, a2 = jnp.asarray(li.anchor1, dt), jnp.asarray(li.anchor2, dt)
    p1 = sp.take(kin.x_pos, li.body1) + sp.mat3vec(sp.take(kin.x_mat, li.body1), a1)
    p2 = sp.take(kin.x_pos, li.body2) + sp.mat3vec(sp.take(kin.x_mat, li.body2), a2)
    return p1, p2


def _by_kind(li: _LoopIndex, conn_rows, dist_rows):
    """Stack the connect loops' rows (Lc, 3, ...) and the distance loops' (Ld, ...) into
    loop order (nr, ...)."""
    out = jnp.concatenate([conn_rows.reshape(-1, *conn_rows.shape[2:]), dist_rows])
    return out if li.order is None else sp.take(out, li.order)


@sp.full_precision
def loops_from_kinematics(model: Model, kin: Kinematics) -> LoopState:
    """Loop closures from a forward-kinematics result (model already in kin's dtype): all
    loops at once (one traced computation for any number of loops: small programs and
    derivatives)."""
    dt = kin.cdof.dtype
    if not model.loops:
        return LoopState(jnp.zeros(0, dt), jnp.zeros((0, model.nv), dt))
    li = _loop_index(model)
    p1, p2 = _loop_points(kin, li)
    # linear rows of the two points' Jacobians (L, 3, nv): v_p = v_O + w x p over the dofs
    # moving each body (point_jacobian, vectorised over the loops)
    ang, lin = kin.cdof[:, :3], kin.cdof[:, 3:]
    bd = jnp.asarray(model.masks.body_dof, dt)

    def jacp(b, pt):
        return jnp.swapaxes((lin + jnp.cross(ang, pt[:, None, :])) * bd[b][:, :, None], 1, 2)

    J = jacp(li.body1, p1) - jacp(li.body2, p2)
    d = p1 - p2
    dd, Jd = sp.take(d, li.dist), sp.take(J, li.dist)
    n = jnp.linalg.norm(dd, axis=-1)
    r_dist = n - jnp.asarray(li.length[li.dist], dt)
    J_dist = jnp.sum((dd / n[:, None])[:, :, None] * Jd, 1)
    return LoopState(_by_kind(li, sp.take(d, li.conn), r_dist),
                     _by_kind(li, sp.take(J, li.conn), J_dist))  # fmt: skip


@sp.full_precision
def loops_bias_acc(model: Model, kin: Kinematics, bm: BiasMotion) -> jnp.ndarray:
    """(nr,) J-dot v of the loop closures (same row order as :func:`loop_closures`), all
    loops at once."""
    dt = kin.cdof.dtype
    if not model.loops:
        return jnp.zeros(0, dt)
    li = _loop_index(model)
    p1, p2 = _loop_points(kin, li)
    a = point_bias_acc(bm, li.body1, p1)[:, :3] - point_bias_acc(bm, li.body2, p2)[:, :3]
    # r = |d| - L:  d/dt (d^ . d_dot) = d^ . d_ddot + (|d_dot|^2 - (d^ . d_dot)^2) / |d|
    k = li.dist
    d = sp.take(p1 - p2, k)
    dd = (point_velocity(bm, li.body1[k], sp.take(p1, k))
          - point_velocity(bm, li.body2[k], sp.take(p2, k)))  # fmt: skip
    n = jnp.linalg.norm(d, axis=-1)
    dh = d / n[:, None]
    hd = jnp.sum(dh * dd, -1)
    a_dist = jnp.sum(dh * sp.take(a, k), -1) + (jnp.sum(dd * dd, -1) - hd**2) / n
    return _by_kind(li, sp.take(a, li.conn), a_dist)
