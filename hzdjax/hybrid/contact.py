"""Stance contact as holonomic constraints, contact wrenches and their cones, the guard.

Notation (one foot, opt model):
  rows: which of the site Jacobian's 6 rows [jacp; jacr] the contact fixes: flat foot all 6
  (position and orientation), point foot the 3 positions (2, x and z, for a planar robot).
  lam: contact wrench in the world frame at the foot site, in the same rows: [f; tau].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hzdjax import model as hm
from hzdjax.robot import Contact, Robot


def contact_rows(robot: Robot, contact: Contact) -> np.ndarray:
    if contact.type == "flat":
        return np.arange(6)
    return np.array([0, 2]) if robot.base == "planar" else np.arange(3)


class FootState(NamedTuple):
    pos: jnp.ndarray  # (3,) site position, world
    mat: jnp.ndarray  # (3, 3) site orientation
    J: jnp.ndarray  # (nrow, nv) constraint Jacobian rows
    Jdot_v: jnp.ndarray  # (nrow,) J-dot times v


def foot_state(robot: Robot, kin_fn, q, v, contact: Contact) -> FootState:
    """Pose, contact Jacobian rows and J-dot v of a foot site (opt model, q Euclidean)."""
    s = robot.opt.site_id(contact.site)
    rows = contact_rows(robot, contact)

    def site(q):
        st = hm.all_sites(robot.opt, kin_fn(q))
        return st.pos[s], st.mat[s], st.jac[s][rows]

    (pos, mat, J), (_, _, Jdot) = jax.jvp(site, (q,), (v,))
    return FootState(pos, mat, J, Jdot @ v)


def wrench_cone(lam: jnp.ndarray, contact: Contact, mu: float, yaw_mu: float = 0.0):
    """Rows g(lam) >= 0 of the linearised friction cone (inscribed pyramid, mu / sqrt 2 per
    axis), the centre of pressure inside the foot rectangle and a yaw-moment bound, for a
    wrench lam in a frame whose z is the ground normal (the flat stance foot's frame)."""
    m = mu / np.sqrt(2.0)
    if contact.type != "flat":
        if lam.shape[-1] == 2:  # planar point foot: (fx, fz)
            fx, fz = lam[..., 0], lam[..., 1]
            return jnp.stack([fz, mu * fz - fx, mu * fz + fx], -1)
        fx, fy, fz = lam[..., 0], lam[..., 1], lam[..., 2]
        return jnp.stack([fz, m * fz - fx, m * fz + fx, m * fz - fy, m * fz + fy], -1)
    fx, fy, fz, tx, ty, tz = (lam[..., i] for i in range(6))
    hl, hw = contact.half_length, contact.half_width
    # CoP x = -ty / fz in [-hl, hl], CoP y = tx / fz in [-hw, hw]; |tz| <= yaw_mu fz
    yaw_mu = yaw_mu or mu * min(hl, hw)
    friction = [fz, m * fz - fx, m * fz + fx, m * fz - fy, m * fz + fy]
    cop = [hl * fz - ty, hl * fz + ty, hw * fz - tx, hw * fz + tx]
    return jnp.stack(friction + cop + [yaw_mu * fz - tz, yaw_mu * fz + tz], -1)


def n_cone_rows(robot: Robot, contact: Contact) -> int:
    if contact.type == "flat":
        return 11
    return 3 if robot.base == "planar" else 5


def rotation_error(R: jnp.ndarray) -> jnp.ndarray:
    """Rotation vector of R (zero iff R = I), smooth near the identity."""
    w = jnp.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) * 0.5
    return w  # sin(angle) * axis: exact zero set, regular near I
