"""Rigid-body models and their JAX dynamics, generic over MJCF trees (MuJoCo conventions).

Public API::

    model = hzdjax.model.from_mjcf("assets/digit/digit.xml")
    M = hzdjax.model.mass_matrix(model, qpos)            # (nv, nv), armature included
    h = hzdjax.model.bias_force(model, qpos, qvel)       # (nv,), MuJoCo's qfrc_bias
    pose = hzdjax.model.site_pose(model, qpos, "left_foot")
    J = hzdjax.model.site_jacobian(model, qpos, "left_foot")   # (6, nv) [jacp; jacr]

Every function is pure, jit- and vmap-able, in float64 or float32 (the dtype of qpos).
"""

from hzdjax.model.dynamics import (
    CentreOfMass,
    Dynamics,
    LoopState,
    bias_force,
    body_inertias,
    centroidal_momentum_matrix,
    com,
    dynamics,
    inverse_dynamics,
    loop_closures,
    mass_matrix,
    passive_force,
)
from hzdjax.model.kinematics import (
    Kinematics,
    Pose,
    Sites,
    all_sites,
    body_com_jacobian,
    body_jacobian,
    body_pose,
    forward_kinematics,
    integrate_pos,
    jac_dot_v,
    point_jacobian,
    qpos_dot,
    site_jac_dot,
    site_jacobian,
    site_pose,
)
from hzdjax.model.tree import Loop, Model, from_mjcf, from_mjmodel, load_mjmodel

__all__ = [
    "CentreOfMass",
    "Dynamics",
    "Kinematics",
    "Loop",
    "LoopState",
    "Model",
    "Pose",
    "Sites",
    "all_sites",
    "bias_force",
    "body_com_jacobian",
    "body_inertias",
    "body_jacobian",
    "body_pose",
    "centroidal_momentum_matrix",
    "com",
    "dynamics",
    "forward_kinematics",
    "from_mjcf",
    "from_mjmodel",
    "integrate_pos",
    "inverse_dynamics",
    "jac_dot_v",
    "load_mjmodel",
    "loop_closures",
    "mass_matrix",
    "passive_force",
    "point_jacobian",
    "qpos_dot",
    "site_jac_dot",
    "site_jacobian",
    "site_pose",
]
