"""Forward kinematics, motion subspaces (cdof), Jacobians: MuJoCo's mj_kinematics / mj_comPos.

Notation:
  x_pos (nbody, 3), x_mat (nbody, 3, 3): body frames in world;  xi_pos / xi_mat: inertial
  frames;  cdof (nv, 6): motion subspace of each dof as a spatial motion vector about the
  world origin ([angular; linear]), so that the spatial velocity of body b is
  sum_{d moves b} cdof[d] * qvel[d].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hzdjax.model import spatial as sp
from hzdjax.model.tree import BALL, FREE, HINGE, SLIDE, Model


class Kinematics(NamedTuple):
    """Result of forward kinematics (all world frame)."""

    x_pos: jnp.ndarray  # (nbody, 3) body origins
    x_mat: jnp.ndarray  # (nbody, 3, 3) body orientations (columns: body axes)
    xi_pos: jnp.ndarray  # (nbody, 3) centres of mass
    xi_mat: jnp.ndarray  # (nbody, 3, 3) principal inertia frames
    cdof: jnp.ndarray  # (nv, 6) motion subspaces about the world origin


class _Nodes(NamedTuple):
    """Static "joint nodes": each body becomes a chain of one node per joint, so that every
    node carries exactly one joint; a body without joints is a *fixed* node, welded to the
    nearest jointed ancestor with a constant offset. Forward kinematics computes the joint
    motions grouped by joint type and composes the nodes' transforms by pointer jumping
    (:func:`_compose_to_root`), which keeps the traced program small: short compile times,
    also for its second derivatives.

    Offsets (R_off, p_off): a node's frame before its joint, in its parent node's frame.
    """

    parent: np.ndarray  # (nn,) parent node (jointed nodes; 0 = world)
    jnt: np.ndarray  # (nn,) joint of the node
    off_chain: tuple  # per node: bodies whose (pos, quat) compose into its offset
    groups: dict  # joint type -> node ids of that type
    perm: np.ndarray  # concatenated type groups -> node order
    body_node: np.ndarray  # (nbody,) node whose frame is the body frame (-1: fixed body)
    fixed_body: np.ndarray  # bodies welded to a node ...
    fixed_node: np.ndarray  # ... this node (0 = world) ...
    fixed_chain: tuple  # ... through this chain of body offsets
    dof_node: np.ndarray  # (nv,) node of each dof's joint
    dof_comp: np.ndarray  # (nv,) component of the dof within its joint


_NODE_CACHE: dict = {}


def _nodes(model: Model) -> _Nodes:
    key = (model.body_parent, model.body_jnts, model.jnt_type, model.dof_jnt)
    if key in _NODE_CACHE:
        return _NODE_CACHE[key]
    parent, jnt, chain = [0], [-1], [()]
    body_ref = {0: (0, ())}  # body -> (node, chain of body offsets from that node)
    body_node = np.full(model.nbody, -1)
    body_node[0] = 0
    for b in range(1, model.nbody):
        n0, ch = body_ref[model.body_parent[b]]
        ch = ch + (b,)
        if not model.body_jnts[b]:
            body_ref[b] = (n0, ch)
            continue
        prev = n0
        for j in model.body_jnts[b]:
            if model.jnt_type[j] == FREE:  # absolute pose: no offset
                ch = ()
            parent.append(prev)
            jnt.append(j)
            chain.append(ch)
            prev, ch = len(parent) - 1, ()
        body_ref[b] = (prev, ())
        body_node[b] = prev
    jnt = np.array(jnt)
    jt = np.array([model.jnt_type[j] if j >= 0 else -1 for j in jnt])
    groups = {t: np.flatnonzero(jt == t) for t in (HINGE, SLIDE, BALL, FREE)}
    order = np.concatenate([np.array([0])] + [groups[t] for t in (HINGE, SLIDE, BALL, FREE)])
    fixed = [b for b in range(1, model.nbody) if body_node[b] < 0]
    node_of_jnt = {int(j): n for n, j in enumerate(jnt) if j >= 0}
    out = _Nodes(
        parent=np.array(parent), jnt=jnt, off_chain=tuple(chain), groups=groups,
        perm=np.argsort(order), body_node=body_node, fixed_body=np.array(fixed, int),
        fixed_node=np.array([body_ref[b][0] for b in fixed], int),
        fixed_chain=tuple(body_ref[b][1] for b in fixed),
        dof_node=np.array([node_of_jnt[j] for j in model.dof_jnt], int),
        dof_comp=np.array([d - model.jnt_dofadr[j] for d, j in enumerate(model.dof_jnt)], int),
    )  # fmt: skip
    _NODE_CACHE[key] = out
    return out


def _chain_offsets(chains, R_b, p_b):
    """(n, 3, 3), (n, 3): composition of body offsets along each chain (identity if empty).
    Chains of one body (the common case) are a single gather."""
    dt = R_b.dtype
    n = len(chains)
    R = jnp.broadcast_to(jnp.eye(3, dtype=dt), (n, 3, 3))
    p = jnp.zeros((n, 3), dt)
    one = [i for i, c in enumerate(chains) if len(c) == 1]
    if one:
        b = np.array([chains[i][0] for i in one])
        R, p = sp.put(R, np.array(one), sp.take(R_b, b)), sp.put(p, np.array(one), sp.take(p_b, b))
    for i, c in enumerate(chains):
        if len(c) > 1:
            Ri, pi = R_b[c[0]], p_b[c[0]]
            for b in c[1:]:
                Ri, pi = Ri @ R_b[b], pi + Ri @ p_b[b]
            R, p = R.at[i].set(Ri), p.at[i].set(pi)
    return R, p


def _rodrigues(axis, angle):
    """(n, 3, 3) rotations by ``angle`` (n,) about unit ``axis`` (n, 3)."""
    K = sp.skew(axis)
    s, c = jnp.sin(angle)[:, None, None], jnp.cos(angle)[:, None, None]
    return jnp.eye(3, dtype=axis.dtype) + s * K + (1 - c) * (K @ K)


def _local_transforms(model: Model, nd: _Nodes, qpos):
    """Each jointed node's joint motion (R_loc, p_loc), by type group, in node order."""
    dt = qpos.dtype
    Rs, ps = [jnp.eye(3, dtype=dt)[None]], [jnp.zeros((1, 3), dt)]
    for t in (HINGE, SLIDE, BALL, FREE):
        idx = nd.groups[t]
        if len(idx) == 0:
            continue
        j = nd.jnt[idx]
        adr = np.asarray(model.jnt_qposadr)[j]
        jpos, axis = model.jnt_pos[j], model.jnt_axis[j]
        if t in (HINGE, SLIDE):
            x = sp.take(qpos, adr) - model.qpos0[adr]
            if t == HINGE:
                R = _rodrigues(axis, x)
                p = jpos - sp.mat3vec(R, jpos)  # rotation about the anchor
            else:
                R = jnp.broadcast_to(jnp.eye(3, dtype=dt), (len(idx), 3, 3))
                p = axis * x[:, None]
        else:
            off = 3 if t == FREE else 0
            quat = sp.quat_normalize(sp.take(qpos, adr[:, None] + off + np.arange(4)))
            R = sp.quat_to_mat(quat)
            if t == FREE:
                p = sp.take(qpos, adr[:, None] + np.arange(3))
            else:
                p = jpos - sp.mat3vec(R, jpos)
        Rs.append(R)
        ps.append(p)
    return sp.take(jnp.concatenate(Rs), nd.perm), sp.take(jnp.concatenate(ps), nd.perm)


def _compose_to_root(parent: np.ndarray, R, p):
    """World frames of every node from each node's frame in its parent's, ``(R, p)``
    (node 0 the world, its transform the identity), by pointer jumping: each step composes
    every node's transform with that of its ancestor 2^k levels up, so ceil(log2(depth))
    steps over all nodes at once reach the root, where composing level by level takes one
    step per depth level (13 on Digit against 4 here). The traced program, and its
    derivatives' (most of a Hessian's compile time), shrink with the step count; the
    products associate differently, so frames agree with the level-by-level ones to
    rounding."""
    anc = np.asarray(parent).copy()
    anc[0] = 0
    while np.any(anc != 0):
        Ra = sp.take(R, anc)
        R, p = sp.mat3mul(Ra, R), sp.take(p, anc) + sp.mat3vec(Ra, p)
        anc = anc[anc]
    return R, p


@sp.full_precision
def forward_kinematics(model: Model, qpos: jnp.ndarray) -> Kinematics:
    """Body poses and motion subspaces for one configuration ``qpos`` (nq,)."""
    model = model.astype(qpos.dtype)
    dt = qpos.dtype
    nd = _nodes(model)
    R_loc, p_loc = _local_transforms(model, nd, qpos)
    R_b, p_b = sp.quat_to_mat(model.body_quat), model.body_pos
    R_off, p_off = _chain_offsets(nd.off_chain, R_b, p_b)
    R_node = sp.mat3mul(R_off, R_loc)  # node frame in its parent node's frame
    p_node = p_off + sp.mat3vec(R_off, p_loc)
    R, p = _compose_to_root(nd.parent, R_node, p_node)
    x_mat = jnp.zeros((model.nbody, 3, 3), dt)
    x_pos = jnp.zeros((model.nbody, 3), dt)
    jb = np.flatnonzero(nd.body_node >= 0)
    x_mat = sp.put(x_mat, jb, sp.take(R, nd.body_node[jb]))
    x_pos = sp.put(x_pos, jb, sp.take(p, nd.body_node[jb]))
    if len(nd.fixed_body):
        Rc, pc = _chain_offsets(nd.fixed_chain, R_b, p_b)
        Rf, pf = sp.take(R, nd.fixed_node), sp.take(p, nd.fixed_node)
        x_mat = sp.put(x_mat, nd.fixed_body, sp.mat3mul(Rf, Rc))
        x_pos = sp.put(x_pos, nd.fixed_body, pf + sp.mat3vec(Rf, pc))
    xi_pos = x_pos + sp.mat3vec(x_mat, model.body_ipos)
    xi_mat = sp.mat3mul(x_mat, sp.quat_to_mat(model.body_iquat))
    cdof = _cdof(model, nd, R, p, R_off, p_off, x_mat)
    return Kinematics(x_pos, x_mat, xi_pos, xi_mat, cdof)


def _cdof(model: Model, nd: _Nodes, R, p, R_off, p_off, x_mat) -> jnp.ndarray:
    """(nv, 6) motion subspaces (MuJoCo's mj_comPos, about the world origin)."""
    dt = R.dtype
    if len(nd.dof_node) == 0:
        return jnp.zeros((0, 6), dt)
    rows, order = [], []
    jt = np.asarray(model.jnt_type)[nd.jnt[nd.dof_node]]
    for t in (HINGE, SLIDE, BALL, FREE):
        d = np.flatnonzero(jt == t)
        if len(d) == 0:
            continue
        n = nd.dof_node[d]
        j = nd.jnt[n]
        par = nd.parent[n]
        if t in (HINGE, SLIDE):  # axis and anchor in the frame before the joint moves
            Rp = sp.take(R, par)
            R_pre = sp.mat3mul(Rp, sp.take(R_off, n))
            axis = sp.mat3vec(R_pre, model.jnt_axis[j])
            if t == HINGE:
                anchor = (sp.take(p, par) + sp.mat3vec(Rp, sp.take(p_off, n))
                          + sp.mat3vec(R_pre, model.jnt_pos[j]))  # fmt: skip
                rows.append(jnp.concatenate([axis, jnp.cross(anchor, axis)], -1))
            else:
                rows.append(jnp.concatenate([jnp.zeros_like(axis), axis], -1))
        else:  # rotations about the body's own axes (qvel is body-local); free: + translations
            b = np.asarray(model.jnt_body)[j]
            k = nd.dof_comp[d]
            rot = (k - 3) if t == FREE else k
            cols = jnp.swapaxes(x_mat, 1, 2).reshape(-1, 3)  # x_mat[b, :, c] = cols[3 b + c]
            axis = sp.take(cols, 3 * b + np.maximum(rot, 0))
            pn = sp.take(p, n)
            piv = pn if t == FREE else pn + sp.mat3vec(sp.take(R, n), model.jnt_pos[j])
            ang = jnp.concatenate([axis, jnp.cross(piv, axis)], -1)
            if t == FREE:
                e = jnp.eye(3, dtype=dt)[np.minimum(k, 2)]
                lin = jnp.concatenate([jnp.zeros_like(e), e], -1)
                ang = jnp.where((k < 3)[:, None], lin, ang)
            rows.append(ang)
        order.append(d)
    return sp.take(jnp.concatenate(rows), np.argsort(np.concatenate(order)))


class Pose(NamedTuple):
    pos: jnp.ndarray  # (3,) world position
    mat: jnp.ndarray  # (3, 3) world orientation (columns: frame axes)


def site_pose(model: Model, qpos: jnp.ndarray, name: str | int) -> Pose:
    """World position and orientation of a site (MuJoCo's site_xpos / site_xmat)."""
    s = model.site_id(name) if isinstance(name, str) else name
    kin = forward_kinematics(model, qpos)
    return _site_pose(model.astype(qpos.dtype), kin, s)


def _site_pose(model: Model, kin: Kinematics, s: int) -> Pose:
    b = model.site_body[s]
    pos = kin.x_pos[b] + kin.x_mat[b] @ model.site_pos[s]
    return Pose(pos, kin.x_mat[b] @ sp.quat_to_mat(model.site_quat[s]))


def body_pose(model: Model, qpos: jnp.ndarray, name: str | int) -> Pose:
    b = model.body_id(name) if isinstance(name, str) else name
    kin = forward_kinematics(model, qpos)
    return Pose(kin.x_pos[b], kin.x_mat[b])


@sp.full_precision
def point_jacobian(model: Model, kin: Kinematics, body: int, point_w: jnp.ndarray) -> jnp.ndarray:
    """(6, nv) Jacobian [jacp; jacr] of the world point ``point_w`` fixed on ``body``.

    v_point = v_O + w x p, so column d is [lin_d + ang_d x p; ang_d] for dofs moving the body.
    """
    mask = jnp.asarray(model.masks.body_dof[body], kin.cdof.dtype)
    ang, lin = kin.cdof[:, :3], kin.cdof[:, 3:]
    jacp = lin + jnp.cross(ang, point_w)
    return (jnp.concatenate([jacp, ang], -1) * mask[:, None]).T


class Sites(NamedTuple):
    pos: jnp.ndarray  # (nsite, 3) world positions
    mat: jnp.ndarray  # (nsite, 3, 3) world orientations
    jac: jnp.ndarray  # (nsite, 6, nv) world-frame Jacobians [jacp; jacr]


@sp.full_precision
def all_sites(model: Model, kin: Kinematics) -> Sites:
    """Poses and Jacobians of every site from one forward-kinematics result."""
    model = model.astype(kin.cdof.dtype)
    b = np.asarray(model.site_body, int)
    xm = sp.take(kin.x_mat, b)
    pos = sp.take(kin.x_pos, b) + sp.mat3vec(xm, model.site_pos)
    mat = xm @ sp.quat_to_mat(model.site_quat)
    mask = jnp.asarray(model.masks.body_dof[np.asarray(model.site_body, int)], kin.cdof.dtype)
    ang, lin = kin.cdof[:, :3], kin.cdof[:, 3:]  # (nv, 3)
    jacp = lin[None] + jnp.cross(ang[None], pos[:, None, :])  # (nsite, nv, 3)
    jac = jnp.concatenate([jacp, jnp.broadcast_to(ang, jacp.shape)], -1) * mask[..., None]
    return Sites(pos, mat, jnp.swapaxes(jac, -1, -2))


def site_jacobian(model: Model, qpos: jnp.ndarray, name: str | int) -> jnp.ndarray:
    """(6, nv) world-frame Jacobian [jacp; jacr] of a site (MuJoCo's mj_jacSite)."""
    s = model.site_id(name) if isinstance(name, str) else name
    kin = forward_kinematics(model, qpos)
    pose = _site_pose(model.astype(qpos.dtype), kin, s)
    return point_jacobian(model, kin, model.site_body[s], pose.pos)


def body_jacobian(model: Model, qpos: jnp.ndarray, name: str | int) -> jnp.ndarray:
    """(6, nv) Jacobian of a body's origin (MuJoCo's mj_jacBody)."""
    b = model.body_id(name) if isinstance(name, str) else name
    kin = forward_kinematics(model, qpos)
    return point_jacobian(model, kin, b, kin.x_pos[b])


def body_com_jacobian(model: Model, qpos: jnp.ndarray, name: str | int) -> jnp.ndarray:
    """(6, nv) Jacobian of a body's centre of mass (MuJoCo's mj_jacBodyCom)."""
    b = model.body_id(name) if isinstance(name, str) else name
    kin = forward_kinematics(model, qpos)
    return point_jacobian(model, kin, b, kin.xi_pos[b])


def qpos_dot(model: Model, qpos: jnp.ndarray, qvel: jnp.ndarray) -> jnp.ndarray:
    """d qpos / dt for velocity ``qvel`` (quaternion rates for free and ball joints)."""
    parts = []
    for j, t in enumerate(model.jnt_type):
        a, d = model.jnt_qposadr[j], model.jnt_dofadr[j]
        if t == FREE:
            w = qvel[d + 3 : d + 6]
            q = qpos[a + 3 : a + 7]
            parts += [qvel[d : d + 3], 0.5 * sp.quat_mul(q, jnp.concatenate([jnp.zeros(1), w]))]
        elif t == BALL:
            w = qvel[d : d + 3]
            parts.append(0.5 * sp.quat_mul(qpos[a : a + 4], jnp.concatenate([jnp.zeros(1), w])))
        else:
            parts.append(qvel[d : d + 1])
    return jnp.concatenate(parts) if parts else qpos


def integrate_pos(model: Model, qpos: jnp.ndarray, qvel: jnp.ndarray, dt) -> jnp.ndarray:
    """qpos after moving with constant ``qvel`` for ``dt`` (MuJoCo's mj_integratePos)."""
    parts = []
    for j, t in enumerate(model.jnt_type):
        a, d = model.jnt_qposadr[j], model.jnt_dofadr[j]
        if t in (FREE, BALL):
            off = 3 if t == FREE else 0
            if t == FREE:
                parts.append(qpos[a : a + 3] + dt * qvel[d : d + 3])
            w = qvel[d + off : d + off + 3] * dt
            angle = jnp.linalg.norm(w)
            axis = w / jnp.where(angle > 0, angle, 1.0)
            dq = sp.axis_angle_quat(axis, angle)
            parts.append(sp.quat_normalize(sp.quat_mul(qpos[a + off : a + off + 4], dq)))
        else:
            parts.append(qpos[a : a + 1] + dt * qvel[d : d + 1])
    return jnp.concatenate(parts) if parts else qpos


def jac_dot_v(model: Model, qpos, qvel, jac_fn) -> jnp.ndarray:
    """J-dot times qvel for a Jacobian function ``jac_fn(qpos) -> (r, nv)``.

    Differentiates J along the configuration's motion (qpos_dot for qvel), exactly.
    """
    qd = qpos_dot(model, qpos, qvel)
    _, Jdot = jax.jvp(jac_fn, (qpos,), (qd,))
    return Jdot @ qvel


def site_jac_dot(model: Model, qpos, qvel, name: str | int) -> jnp.ndarray:
    """(6, nv) time derivative of the site Jacobian (MuJoCo's mj_jacDot at the site)."""
    qd = qpos_dot(model, qpos, qvel)
    _, Jdot = jax.jvp(lambda q: site_jacobian(model, q, name), (qpos,), (qd,))
    return Jdot
