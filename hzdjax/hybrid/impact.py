"""Rigid plastic impact of the swing foot and left/right relabelling.

At touchdown the swing foot's contact rows (and the loop closures) become constraints:
    [[M, -J^T], [J, 0]] [v+; Lambda] = [M v-; 0]
gives the post-impact velocity v+ (J v+ = 0) and the impulse Lambda (world frame, foot site).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from hzdjax import model as hm
from hzdjax.hybrid.contact import contact_rows
from hzdjax.model.dynamics import loops_from_kinematics
from hzdjax.robot import Robot


class Impact(NamedTuple):
    v_plus: jnp.ndarray  # (nv,) post-impact velocity
    impulse: jnp.ndarray  # (nrow + nloop,) foot impulse rows, then loop impulses
    J: jnp.ndarray  # (nrow + nloop, nv) the impact constraint Jacobian


def impact_jacobian(robot: Robot, q: jnp.ndarray, side: str) -> jnp.ndarray:
    """(nrow + nloop, nv): the landing foot's contact rows stacked on the loop Jacobian."""
    contact = robot.contacts[side]
    kin = hm.forward_kinematics(robot.opt, q)
    s = robot.opt.site_id(contact.site)
    J_foot = hm.all_sites(robot.opt, kin).jac[s][contact_rows(robot, contact)]
    loops = loops_from_kinematics(robot.opt.astype(q.dtype), kin)
    return jnp.concatenate([J_foot, loops.jac], 0)


def impact_map(robot: Robot, q: jnp.ndarray, v_minus: jnp.ndarray, side: str) -> Impact:
    """Plastic impact of foot ``side`` landing at configuration q with velocity v_minus."""
    M = hm.mass_matrix(robot.opt, q)
    J = impact_jacobian(robot, q, side)
    nr = J.shape[0]
    K = jnp.block([[M, -J.T], [J, jnp.zeros((nr, nr), q.dtype)]])
    rhs = jnp.concatenate([M @ v_minus, jnp.zeros(nr, q.dtype)])
    sol = jnp.linalg.solve(K, rhs)
    return Impact(sol[: robot.opt.nv], sol[robot.opt.nv :], J)


def relabel(robot: Robot, x: jnp.ndarray) -> jnp.ndarray:
    """Mirror a configuration or velocity (opt coordinates): left <-> right. An involution."""
    return jnp.asarray(robot.mirror, x.dtype) @ x


def horizontal_base(robot: Robot) -> np.ndarray:
    """Opt indices of the base's horizontal position (x, y; x only for a planar robot): the
    coordinates a step shifts, left out of periodicity."""
    return np.array([0, 1]) if robot.base == "free" else np.array([0])
