"""Compare hzdjax's JAX dynamics with MuJoCo's on random states (used by ``hzdjax check``
and the tests)."""

from __future__ import annotations

import jax
import mujoco
import numpy as np

import hzdjax.model as hm
from hzdjax.model.tree import BALL, FREE

QUANTITIES = ("M", "bias", "passive", "site_pos", "site_mat", "jac", "jacdot", "com", "com_jac")


def random_states(m: mujoco.MjModel, n: int, seed: int = 0):
    """Random qpos within joint ranges (quaternions random, base near upright) and qvel."""
    rng = np.random.default_rng(seed)
    qpos = np.tile(m.qpos0, (n, 1))
    for j in range(m.njnt):
        a, t = m.jnt_qposadr[j], m.jnt_type[j]
        if t == FREE:
            qpos[:, a : a + 3] = rng.normal(size=(n, 3)) * 0.3 + [0, 0, 1]
            quat = rng.normal(size=(n, 4))
            qpos[:, a + 3 : a + 7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        elif t == BALL:
            quat = rng.normal(size=(n, 4)) * [1, 0.2, 0.2, 0.2] + [2, 0, 0, 0]
            qpos[:, a : a + 4] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        else:
            lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi)
            qpos[:, a] = rng.uniform(lo, hi, size=n)
    qvel = rng.normal(size=(n, m.nv)) * 2.0
    return qpos, qvel


def mujoco_quantities(m, qpos, qvel):
    d = mujoco.MjData(m)
    out = {k: [] for k in ("M", "bias", "passive", "site_pos", "site_mat", "jac", "jacdot", "com")}
    out["com_jac"] = []
    for q, v in zip(qpos, qvel, strict=True):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        out["M"].append(M)
        out["bias"].append(d.qfrc_bias.copy())
        out["passive"].append(d.qfrc_passive.copy())
        out["site_pos"].append(d.site_xpos.copy())
        out["site_mat"].append(d.site_xmat.reshape(-1, 3, 3).copy())
        jac, jacdot = [], []
        for s in range(m.nsite):
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, jp, jr, s)
            jac.append(np.vstack([jp, jr]))
            mujoco.mj_jacDot(m, d, jp, jr, d.site_xpos[s], m.site_bodyid[s])
            jacdot.append(np.vstack([jp, jr]))
        out["jac"].append(np.stack(jac))
        out["jacdot"].append(np.stack(jacdot))
        out["com"].append(d.subtree_com[0].copy())
        jc = np.zeros((3, m.nv))
        mujoco.mj_jacSubtreeCom(m, d, jc, 0)
        out["com_jac"].append(jc)
    return {k: np.stack(v) for k, v in out.items()}


def jax_quantities(model: hm.Model):
    def sites(q):
        return hm.all_sites(model, hm.forward_kinematics(model, q))

    def one(q, v):
        dyn = hm.dynamics(model, q, v)
        qd = hm.qpos_dot(model, q, v)
        s, s_dot = jax.jvp(sites, (q,), (qd,))
        c = hm.com(model, q)
        return {
            "M": dyn.M,
            "bias": dyn.bias,
            "passive": hm.passive_force(model, q, v),
            "site_pos": s.pos,
            "site_mat": s.mat,
            "jac": s.jac,
            "jacdot": s_dot.jac,
            "com": c.pos,
            "com_jac": c.jac,
        }

    return jax.jit(jax.vmap(one))


def rel_err(a, b):
    """Per-state max-norm relative error, worst over the batch."""
    axes = tuple(range(1, b.ndim))
    scale = np.maximum(np.abs(b).max(axis=axes), 1e-3)
    return float((np.abs(a - b).max(axis=axes) / scale).max())
