"""JAX dynamics against MuJoCo on random states of every asset (sim and opt models)."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import hzdjax.model as hm
from hzdjax.model.check import QUANTITIES, jax_quantities, mujoco_quantities, random_states, rel_err

N_STATES = 200
REL_TOL = 1e-10  # float64 round-off on O(1..100) quantities is ~1e-14; any modelling slip is >1e-4
FLOAT32_TOL = 1e-4  # same computations in float32


def _models(digit, fivelink):
    return {
        "digit-sim": (digit.sim_mj, digit.sim),
        "digit-opt": (mujoco.MjModel.from_xml_string(digit.opt_xml), digit.opt),
        "fivelink": (fivelink.sim_mj, fivelink.sim),
    }


@pytest.fixture(scope="module")
def comparisons(digit, fivelink):
    out = {}
    for name, (m, model) in _models(digit, fivelink).items():
        qpos, qvel = random_states(m, N_STATES)
        ref = mujoco_quantities(m, qpos, qvel)
        ours = {k: np.asarray(v) for k, v in jax_quantities(model)(qpos, qvel).items()}
        out[name] = (ref, ours, model, qpos, qvel)
    return out


@pytest.mark.parametrize("asset", ["digit-sim", "digit-opt", "fivelink"])
@pytest.mark.parametrize("quantity", QUANTITIES)
def test_matches_mujoco(comparisons, asset, quantity):
    ref, ours, *_ = comparisons[asset]
    assert rel_err(ours[quantity], ref[quantity]) <= REL_TOL


def test_opt_model_mjcf_is_our_model(digit):
    """The opt model written as MJCF compiles to the same tree hzdjax uses."""
    m = mujoco.MjModel.from_xml_string(digit.opt_xml)
    assert (m.nq, m.nv) == (digit.opt.nq, digit.opt.nv)
    np.testing.assert_allclose(m.body_mass, np.asarray(digit.opt.body_mass), rtol=1e-12)
    assert abs(m.body_mass.sum() - digit.sim_mj.body_mass.sum()) < 1e-9  # rod mass lumped


def test_float32(comparisons):
    ref, _, model, qpos, qvel = comparisons["digit-sim"]
    f = jax.jit(jax.vmap(lambda q, v: hm.dynamics(model, q, v)[:2]))
    M, bias = f(jnp.asarray(qpos[:8], jnp.float32), jnp.asarray(qvel[:8], jnp.float32))
    assert M.dtype == jnp.float32
    assert rel_err(np.asarray(M), ref["M"][:8]) < FLOAT32_TOL
    assert rel_err(np.asarray(bias), ref["bias"][:8]) < FLOAT32_TOL


def test_centroidal_momentum(comparisons):
    """A_G v: linear part = total mass x COM velocity; angular part = sum of body angular
    momenta about the COM, computed body by body from MuJoCo's cvel / cinert."""
    ref, _, model, qpos, qvel = comparisons["fivelink"]
    A = jax.jit(jax.vmap(lambda q: hm.centroidal_momentum_matrix(model, q)))(qpos[:20])
    mass = model.total_mass
    lin = np.einsum("nij,nj->ni", np.asarray(A[:, 3:]), qvel[:20])
    np.testing.assert_allclose(lin, mass * np.einsum("nij,nj->ni", ref["com_jac"][:20], qvel[:20]),
                               atol=1e-10)  # fmt: skip
    ang = np.einsum("nij,nj->ni", np.asarray(A[:, :3]), qvel[:20])
    np.testing.assert_allclose(
        ang, _angular_momentum_mujoco(model, qpos[:20], qvel[:20]), atol=1e-9
    )


def _angular_momentum_mujoco(model, qpos, qvel):
    m = mujoco.MjModel.from_xml_path(model.source)
    d = mujoco.MjData(m)
    out = []
    for q, v in zip(qpos, qvel, strict=True):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        c = d.subtree_com[0]
        L = np.zeros(3)
        for b in range(1, m.nbody):
            R = d.ximat[b].reshape(3, 3)
            res = np.zeros(6)  # body COM velocity: [ang; lin] in world frame
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, res, 0)
            w, vlin = res[:3], res[3:]
            vcom = vlin  # mjOBJ_BODY: the velocity of the body's centre of mass
            I = R @ np.diag(m.body_inertia[b]) @ R.T
            L += I @ w + m.body_mass[b] * np.cross(d.xipos[b] - c, vcom)
        out.append(L)
    return np.stack(out)


def test_loop_closures_match_mujoco_connect(digit, rng):
    """connect residuals equal MuJoCo's efc_pos rows and their Jacobians its efc_J rows."""
    m = digit.sim_mj
    d = mujoco.MjData(m)
    qpos, _ = random_states(m, 5, seed=3)
    loops = jax.jit(lambda q: hm.loop_closures(digit.sim, q))
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        ls = loops(q)
        rows = np.flatnonzero(d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        np.testing.assert_allclose(np.asarray(ls.residual), d.efc_pos[rows], atol=1e-12)
        J = d.efc_J.reshape(d.nefc, m.nv)[rows]
        np.testing.assert_allclose(np.asarray(ls.jac), J, atol=1e-12)


def test_loop_jacobian_is_derivative(digit):
    """Distance-loop Jacobian of the opt model equals the autodiff Jacobian of its residual."""
    q = jnp.asarray(digit.q_nominal) + 0.05
    ls = jax.jit(lambda q: hm.loop_closures(digit.opt, q))(q)
    Jad = jax.jit(jax.jacfwd(lambda q: hm.loop_closures(digit.opt, q).residual))(q)
    np.testing.assert_allclose(np.asarray(ls.jac), np.asarray(Jad), atol=1e-12)


def test_loops_of_mixed_kinds_keep_loop_order(digit):
    """All loops at once, connect and distance mixed: each loop's rows (residual, Jacobian,
    J-dot v) in loop order, as each loop computes them alone."""
    import dataclasses

    from hzdjax.model.dynamics import bias_motion, loops_bias_acc, loops_from_kinematics

    lps = [lp._replace(kind="connect") if i in (1, 4) else lp
           for i, lp in enumerate(digit.opt.loops)]  # fmt: skip
    mixed = dataclasses.replace(digit.opt, loops=tuple(lps))
    q = jnp.asarray(digit.q_nominal) + 0.05
    v = jnp.linspace(-0.5, 0.5, digit.opt.nv)

    @jax.jit
    def rows(q, v):
        out = []
        for m in [mixed] + [dataclasses.replace(mixed, loops=(lp,)) for lp in lps]:
            kin = hm.forward_kinematics(m, q)
            ls = loops_from_kinematics(m, kin)
            out.append((ls.residual, ls.jac, loops_bias_acc(m, kin, bias_motion(m, kin, v))))
        return out

    (r, J, a), *singles = rows(q, v)
    assert r.shape == (len(lps) + 2 * 2,)
    for got, want in zip((r, J, a), zip(*singles, strict=True), strict=True):
        want = np.concatenate([np.asarray(w) for w in want])
        np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-14)


def _scatter_adds(text: str) -> tuple[int, int]:
    """(scatter-adds whose indices are declared unique, those not) in a lowered program."""
    ops = re.findall(r'"stablehlo\.scatter"\(.*?\n\s*\}\)', text, re.S)
    adds = [op for op in ops if "stablehlo.add" in op]
    uniq = sum("unique_indices = true" in op for op in adds)
    return uniq, len(adds) - uniq


def test_deterministic_gathers(digit, monkeypatch):
    """HZDJAX_DETERMINISTIC: the dynamics' gathers with repeated indices (a parent's
    children, a body's dofs, pointer jumping's ancestors) differentiate through one-hot
    products, and unique ones are declared unique, so that no derivative needs a scatter-add
    over repeated indices (on a GPU, atomic adds whose order varies from run to run): the
    same gradient and Hessian-vector product, and in the lowered Hessian-vector program no
    scatter-add left whose indices are not declared unique (without it there are)."""
    m = digit.opt
    rng = np.random.default_rng(3)
    q0 = jnp.asarray(digit.q_nominal) + 0.05 * rng.standard_normal(m.nq)
    v0, a0 = (jnp.asarray(rng.standard_normal(m.nv)) for _ in range(2))
    w = [jnp.asarray(rng.standard_normal(s)) for s in (m.nv, 3 * len(m.site_body))]

    def f(x):
        q, v, a = x[: m.nq], x[m.nq : m.nq + m.nv], x[m.nq + m.nv :]
        ls = hm.loop_closures(m, q)
        kin = hm.forward_kinematics(m, q)
        return (w[0] @ hm.inverse_dynamics(m, q, v, a) + jnp.sum(ls.residual**2)
                + jnp.sum(ls.jac**2) + w[1] @ hm.all_sites(m, kin).pos.reshape(-1))  # fmt: skip

    x = jnp.concatenate([q0, v0, a0])
    t = jnp.asarray(rng.standard_normal(x.shape[0]))
    hvp = lambda x, t: jax.jvp(jax.grad(f), (x,), (t,))  # noqa: E731
    out = {}
    for det in ("0", "1"):
        monkeypatch.setenv("HZDJAX_DETERMINISTIC", det)
        lowered = jax.jit(lambda x, t: hvp(x, t)).lower(x, t)  # traced now, in this mode
        res = [np.asarray(r) for r in lowered.compile()(x, t)]
        out[det] = res, _scatter_adds(lowered.as_text())
    (g0, h0), (_, racy) = out["0"]
    (g1, h1), (uniq, left) = out["1"]
    np.testing.assert_allclose(g1, g0, rtol=1e-12, atol=1e-12 * np.abs(g0).max())
    np.testing.assert_allclose(h1, h0, rtol=1e-12, atol=1e-12 * np.abs(h0).max())
    assert racy > 0 and left == 0 and uniq > 0, (racy, uniq, left)
