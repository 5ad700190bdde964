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
    x_quat: jnp.ndarray  # (nbody, 4)
    x_mat: jnp.ndarray  # (nbody, 3, 3)
    xi_pos: jnp.ndarray  # (nbody, 3) centres of mass
    xi_mat: jnp.ndarray  # (nbody, 3, 3) principal inertia frames
    cdof: jnp.ndarray  # (nv, 6) motion subspaces about the world origin


class _Nodes(NamedTuple):
    """Static "joint nodes": each body becomes a chain of one node per joint (one node if it
    has none), so that every node carries at most one joint. Node 0 is the world.
    Forward kinematics then composes transforms level by level (vectorised within a level),
    which keeps the traced program small (compile time) and short (GPU latency)."""

    parent: np.ndarray  # (nn,) parent node
    body: np.ndarray  # (nn,) body of the node
    first: np.ndarray  # (nn,) bool: first node of its body (carries the body offset)
    jtype: np.ndarray  # (nn,) joint type or -1
    jnt: np.ndarray  # (nn,) joint id or -1
    qadr: np.ndarray  # (nn,) qpos address of the joint (0 if none)
    levels: tuple  # node ids by depth (excluding the world)
    body_last: np.ndarray  # (nbody,) last node of each body
    dof_node: np.ndarray  # (nv,) node of each dof's joint
    dof_comp: np.ndarray  # (nv,) component of the dof within its joint
    dof_type: np.ndarray  # (nv,)


_NODE_CACHE: dict = {}


def _nodes(model: Model) -> _Nodes:
    key = (model.body_parent, model.body_jnts, model.jnt_type, model.jnt_qposadr, model.dof_jnt)
    if key in _NODE_CACHE:
        return _NODE_CACHE[key]
    parent, body, first, jtype, jnt, qadr, depth = [0], [0], [False], [-1], [-1], [0], [0]
    body_last = [0] * model.nbody
    for b in range(1, model.nbody):
        prev = body_last[model.body_parent[b]]
        for k, j in enumerate(model.body_jnts[b] or (-1,)):
            parent.append(prev)
            body.append(b)
            first.append(k == 0)
            jtype.append(model.jnt_type[j] if j >= 0 else -1)
            jnt.append(j)
            qadr.append(model.jnt_qposadr[j] if j >= 0 else 0)
            depth.append(depth[prev] + 1)
            prev = len(parent) - 1
        body_last[b] = prev
    depth = np.array(depth)
    levels = tuple(np.flatnonzero(depth == d) for d in range(1, depth.max() + 1))
    node_of_jnt = {j: n for n, j in enumerate(jnt) if j >= 0}
    dof_node = np.array([node_of_jnt[j] for j in model.dof_jnt], dtype=int)
    dof_comp = np.array([d - model.jnt_dofadr[j] for d, j in enumerate(model.dof_jnt)], int)
    dof_type = np.array([model.jnt_type[j] for j in model.dof_jnt], dtype=int)
    out = _Nodes(
        np.array(parent), np.array(body), np.array(first), np.array(jtype), np.array(jnt),
        np.array(qadr), levels, np.array(body_last), dof_node, dof_comp, dof_type,
    )  # fmt: skip
    _NODE_CACHE[key] = out
    return out


def _local_transforms(model: Model, nd: _Nodes, qpos):
    """Each node's transform relative to its parent node: body offset then joint motion."""
    dt = qpos.dtype
    nn = len(nd.parent)
    j = np.maximum(nd.jnt, 0)
    t = nd.jtype
    has_j = (nd.jnt >= 0)[:, None]
    jpos = jnp.where(has_j, model.jnt_pos[j], 0.0)
    axis = jnp.where(has_j, model.jnt_axis[j], jnp.array([0.0, 0, 1], dt))
    off_pos = jnp.where((nd.first & (t != FREE))[:, None], model.body_pos[nd.body], 0.0)
    ident = jnp.array([1.0, 0, 0, 0], dt)
    off_quat = jnp.where((nd.first & (t != FREE))[:, None], model.body_quat[nd.body], ident)
    off_quat = off_quat.at[0].set(ident)
    off_pos = off_pos.at[0].set(0.0)
    scalar = qpos[nd.qadr] - model.qpos0[nd.qadr]  # hinge angle / slide displacement
    qoff = np.where(t == FREE, 3, 0)[:, None] + np.arange(4)[None]
    quat_q = sp.quat_normalize(
        jnp.where(
            (t == FREE)[:, None] | (t == BALL)[:, None],
            qpos[np.minimum(nd.qadr[:, None] + qoff, len(qpos) - 1)],
            ident,
        )  # fmt: skip
    )
    q_loc = jnp.where((t == HINGE)[:, None], sp.axis_angle_quat(axis, scalar), quat_q)
    q_loc = jnp.where((t == SLIDE)[:, None] | (t < 0)[:, None], ident, q_loc)
    p_rot = jpos - jnp.einsum("nij,nj->ni", sp.quat_to_mat(q_loc), jpos)  # rotate about anchor
    p_loc = jnp.where((t == SLIDE)[:, None], axis * scalar[:, None], p_rot)
    p_free = qpos[np.minimum(nd.qadr[:, None] + np.arange(3)[None], len(qpos) - 1)]
    p_loc = jnp.where((t == FREE)[:, None], p_free, p_loc)
    R_off = sp.quat_to_mat(off_quat)
    local_quat = sp.quat_mul(off_quat, q_loc)
    local_pos = off_pos + jnp.einsum("nij,nj->ni", R_off, p_loc)
    assert local_quat.shape == (nn, 4)
    return local_pos, local_quat, off_pos, off_quat, jpos, axis


def forward_kinematics(model: Model, qpos: jnp.ndarray) -> Kinematics:
    """Body poses and motion subspaces for one configuration ``qpos`` (nq,)."""
    model = model.astype(qpos.dtype)
    dt = qpos.dtype
    nd = _nodes(model)
    local_pos, local_quat, off_pos, off_quat, jpos, axis = _local_transforms(model, nd, qpos)
    nn = len(nd.parent)
    x_pos = jnp.zeros((nn, 3), dt)
    x_quat = jnp.zeros((nn, 4), dt).at[0, 0].set(1.0)
    for lv in nd.levels:  # compose down the tree, one vectorised step per depth level
        par = nd.parent[lv]
        pq = x_quat[par]
        x_quat = x_quat.at[lv].set(sp.quat_normalize(sp.quat_mul(pq, local_quat[lv])))
        x_pos = x_pos.at[lv].set(
            x_pos[par] + jnp.einsum("nij,nj->ni", sp.quat_to_mat(pq), local_pos[lv])
        )
    # frame of each node before its joint moves (where MuJoCo reads xanchor / xaxis)
    R_par = sp.quat_to_mat(x_quat[nd.parent])
    pre_pos = x_pos[nd.parent] + jnp.einsum("nij,nj->ni", R_par, off_pos)
    R_pre = sp.quat_to_mat(sp.quat_mul(x_quat[nd.parent], off_quat))
    anchor = pre_pos + jnp.einsum("nij,nj->ni", R_pre, jpos)
    axis_w = jnp.einsum("nij,nj->ni", R_pre, axis)
    b_pos, b_quat = x_pos[nd.body_last], x_quat[nd.body_last]
    b_mat = sp.quat_to_mat(b_quat)
    xi_pos = b_pos + jnp.einsum("bij,bj->bi", b_mat, model.body_ipos)
    xi_mat = b_mat @ sp.quat_to_mat(model.body_iquat)
    return Kinematics(b_pos, b_quat, b_mat, xi_pos, xi_mat, _cdof(nd, anchor, axis_w, b_pos, b_mat))


def _cdof(nd: _Nodes, anchor, axis_w, b_pos, b_mat) -> jnp.ndarray:
    """(nv, 6) motion subspaces (MuJoCo's mj_comPos, about the world origin)."""
    dt = anchor.dtype
    if len(nd.dof_node) == 0:
        return jnp.zeros((0, 6), dt)
    n, k, t = nd.dof_node, nd.dof_comp, nd.dof_type
    b = nd.body[n]
    # ball / free rotations: about the body's own axes (qvel is body-local)
    rot_k = np.where(t == FREE, np.maximum(k - 3, 0), np.minimum(k, 2))
    body_axis = b_mat[b, :, rot_k]  # (nv, 3)
    is_rot_body = (t == BALL) | ((t == FREE) & (k >= 3))
    w = jnp.where(is_rot_body[:, None], body_axis, axis_w[n])
    w = jnp.where(((t == SLIDE) | ((t == FREE) & (k < 3)))[:, None], 0.0, w)
    piv = jnp.where((t == FREE)[:, None], b_pos[b], anchor[n])
    lin = jnp.cross(piv, w)
    lin = jnp.where((t == SLIDE)[:, None], axis_w[n], lin)
    e = jnp.eye(3, dtype=dt)[np.minimum(k, 2)]
    lin = jnp.where(((t == FREE) & (k < 3))[:, None], e, lin)
    return jnp.concatenate([w, lin], -1)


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


def all_sites(model: Model, kin: Kinematics) -> Sites:
    """Poses and Jacobians of every site from one forward-kinematics result."""
    model = model.astype(kin.cdof.dtype)
    b = jnp.asarray(model.site_body, int)
    pos = kin.x_pos[b] + jnp.einsum("sij,sj->si", kin.x_mat[b], model.site_pos)
    mat = kin.x_mat[b] @ sp.quat_to_mat(model.site_quat)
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
