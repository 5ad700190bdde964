"""The sim model's initial state of a gait: its first node (opt coordinates, left stance)
mapped to sim qpos/qvel with the loops closed and the springs at rest, then lowered or
raised so that the stance foot just touches the sim model's floor.

The opt model's stance foot is a site at height 0; the sim model's foot is a geom (Digit: a
box below the site, the five-link walker: a sphere on a floor lowered by its radius), so the
two need not agree. The shift is measured, not assumed: the signed distance between the
stance-foot geom and the floor (mj_geomDistance after mj_forward) is driven to
``penetration`` (0: touching) by moving the base vertically.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hzdjax.memo import per_object
from hzdjax.robot import Robot, project_loops

DIST_MAX = 1.0  # m, search range of mj_geomDistance


class InitialState(NamedTuple):
    qpos: np.ndarray  # (nq_sim,)
    qvel: np.ndarray  # (nv_sim,)
    shift: float  # base height change applied (m, + up)
    clearance: np.ndarray  # (2,) left, right foot-floor distance after the shift (m)
    loop_residual: float  # max |loop residual| of the opt q before projection (m)


def base_height_index(robot: Robot) -> int:
    """sim qpos address of the base's vertical position."""
    return 2 if robot.base == "free" else 1


def foot_geoms(robot: Robot) -> tuple[list[int], list[int], int]:
    """(left foot geoms, right foot geoms, floor geom) of the sim model's contact pairs: a
    pair's geom on a foot site's body is that foot's, its other geom (on the world) the
    floor."""
    m = robot.sim_mj
    feet: dict[str, list[int]] = {"left": [], "right": []}
    floor = -1
    body_side = {int(m.site(robot.contacts[s].site).bodyid[0]): s for s in ("left", "right")}
    for p in range(m.npair):
        for g, other in ((m.pair_geom1[p], m.pair_geom2[p]), (m.pair_geom2[p], m.pair_geom1[p])):
            side = body_side.get(int(m.geom_bodyid[g]))
            if side is not None and int(m.geom_bodyid[other]) == 0:
                feet[side].append(int(g))
                floor = int(other)
    if not feet["left"] or not feet["right"] or floor < 0:
        raise ValueError(f"{robot.mjcf_path}: no foot-floor <pair> for each foot site's body")
    return sorted(set(feet["left"])), sorted(set(feet["right"])), floor


def foot_clearance(robot: Robot, qpos: np.ndarray) -> np.ndarray:
    """(2,) signed distance (m) of the left and right foot geoms to the floor at qpos."""
    m = robot.sim_mj
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    left, right, floor = foot_geoms(robot)
    fromto = np.zeros(6)
    return np.array(
        [min(mujoco.mj_geomDistance(m, d, g, floor, DIST_MAX, fromto) for g in gs)
         for gs in (left, right)]
    )  # fmt: skip


def _close_loops_velocity(robot: Robot, q: jnp.ndarray, v: jnp.ndarray) -> jnp.ndarray:
    """v with the loop velocities J_l v = 0 restored on the passive joints (least squares)."""
    from hzdjax import model as hm
    from hzdjax.robot import passive_dofs

    if not robot.opt.loops:
        return v
    J = hm.loop_closures(robot.opt, q).jac
    idx = np.flatnonzero(passive_dofs(robot))
    dv = jnp.linalg.lstsq(J[:, idx], J @ v)[0]
    return v.at[idx].add(-dv)


_START_FNS: dict = {}  # hzdjax.memo.per_object: the jitted opt start -> sim state per robot


def _start_fn(robot: Robot):
    """One jitted function per robot (kept while the robot lives): the opt model's first
    node -> (loop residual before projection, sim qpos, sim qvel). Jitted once instead of
    run eagerly: eager, the loop projection's fori_loop and the kinematics are a few
    thousand dispatches and a dozen compiles per gait (2.2 s a gait on a 2-core CPU)."""

    def start(q0, v0):
        res = jnp.zeros((), q0.dtype)
        if robot.opt.loops:
            from hzdjax import model as hm

            res = jnp.abs(hm.loop_closures(robot.opt, q0).residual).max()
            q0 = project_loops(robot, q0)
            v0 = _close_loops_velocity(robot, q0, v0)
        qpos, qvel = robot.to_sim(q0, v0)
        return res, qpos, qvel

    return per_object(_START_FNS, (robot,), None, lambda: jax.jit(start))


def initial_state(robot: Robot, gait, penetration: float = 0.0) -> InitialState:
    """Sim (qpos, qvel) at the gait's first node, stance foot at ``penetration`` (m, >= 0)
    below the floor surface (0: touching)."""
    q0 = jnp.asarray(gait.q[0], jnp.float64)
    v0 = jnp.asarray(gait.v[0], jnp.float64)
    res, qpos, qvel = _start_fn(robot)(q0, v0)
    qpos, qvel = np.array(qpos), np.array(qvel)
    stance = 0  # the gait's stance is the left foot
    shift = -(foot_clearance(robot, qpos)[stance] + penetration)
    qpos[base_height_index(robot)] += shift
    return InitialState(qpos, qvel, float(shift), foot_clearance(robot, qpos), float(res))
