"""The gait problem on the five-link walker: invariants, derivatives, IPOPT, closed loop."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import hzdjax.hzd.curves as bz
from hzdjax import hybrid
from hzdjax.collocation import GaitConfig, GaitProblem, generic_guess

N_INTERVALS = 12  # HS error ~ h^4: the closed loop returns within ~7e-5 (1e-4 needed)
FEAS_TOL = 1e-8  # IPOPT constraint violation target (issue: <= 1e-8 for the five-link)
RETURN_TOL = 1e-4  # closed-loop state after one step vs the gait's initial state
FD_TOL = 1e-5  # finite-difference agreement (central differences, step 1e-5)

cyipopt = pytest.importorskip("cyipopt")


@pytest.fixture(scope="module")
def prob(fivelink, shared_problem):  # test_ipm.py's too
    return shared_problem(fivelink, N_INTERVALS)


@pytest.fixture(scope="module")
def targets(prob):
    return prob.targets(0.4, 0.8)


@pytest.fixture(scope="module")
def solver(prob, targets, shared_ipopt):
    return shared_ipopt(prob, targets)


@pytest.fixture(scope="module")
def solution(prob, targets, solver):
    z0 = generic_guess(prob, targets)
    return solver.solve(z0, targets)


# ---- Bezier ---------------------------------------------------------------------------


@pytest.mark.parametrize("degree", [3, 5, 7])
def test_bezier_endpoints_and_derivatives(degree, rng):
    alpha = jnp.asarray(rng.normal(size=(3, degree + 1)))
    np.testing.assert_allclose(bz.bezier(alpha, 0.0), alpha[:, 0], atol=1e-14)
    np.testing.assert_allclose(bz.bezier(alpha, 1.0), alpha[:, -1], atol=1e-14)
    np.testing.assert_allclose(
        bz.bezier(alpha, 0.0, 1), degree * (alpha[:, 1] - alpha[:, 0]), atol=1e-12
    )
    np.testing.assert_allclose(
        bz.bezier(alpha, 1.0, 1), degree * (alpha[:, -1] - alpha[:, -2]), atol=1e-12
    )
    for s in (0.1, 0.5, 0.83):
        d1 = jax.jacfwd(lambda s: bz.bezier(alpha, s))(s)
        d2 = jax.jacfwd(jax.jacfwd(lambda s: bz.bezier(alpha, s)))(s)
        np.testing.assert_allclose(bz.bezier(alpha, s, 1), d1, atol=1e-12)
        np.testing.assert_allclose(bz.bezier(alpha, s, 2), d2, atol=1e-10)
    # a Bezier fit of a polynomial of the same degree is exact
    s = np.linspace(0, 1, 20)
    vals = np.asarray(bz.bezier(alpha, s)).T
    np.testing.assert_allclose(bz.fit(s, vals, degree), alpha, atol=1e-10)


# ---- hybrid invariants ------------------------------------------------------------------


def test_relabel_twice_is_identity(fivelink, digit, rng):
    for robot in (fivelink, digit):
        x = jnp.asarray(rng.normal(size=robot.opt.nv))
        np.testing.assert_allclose(hybrid.relabel(robot, hybrid.relabel(robot, x)), x, atol=0)


def test_impact_invariants(prob, solution):
    """J v+ = 0 after impact and the normal impulse is non-negative, at the gait's touchdown."""
    g = prob.unpack(solution.z)
    imp = jax.jit(lambda q, v: hybrid.impact_map(prob.robot, q, v, "right"))(g.q[-1], g.v[-1])
    assert np.abs(np.asarray(imp.J @ imp.v_plus)).max() < 1e-12
    assert float(imp.impulse[1]) > 0.0  # planar point foot rows: (x, z)
    # the impact map agrees with the NLP's impulse and relabelled start velocity
    np.testing.assert_allclose(imp.impulse, g.impulse, atol=1e-6)
    np.testing.assert_allclose(prob.robot.mirror @ imp.v_plus, g.v[0], atol=1e-6)


# ---- derivatives ------------------------------------------------------------------------


def test_check_grads_node_and_interval(prob, targets, rng):
    """JAX's derivatives of the node and interval functions against finite differences
    (first order: second order compiled for ~100 s; the Lagrangian Hessian has its own
    difference check, test_hessian_matches_finite_differences)."""
    w = jnp.asarray(generic_guess(prob, targets)[: prob.lay.size])
    node = jax.jit(lambda w: prob._node(w, targets)[0])
    check_grads(node, (w,), order=1, modes=("fwd", "rev"))
    nw = prob.per_stage * prob.lay.size + prob.lay.size + 1 + prob.n_alpha
    ws = jnp.asarray(rng.uniform(-0.5, 0.5, nw)).at[-prob.n_alpha - 1].set(0.6)
    d = jnp.asarray(prob.nlp.stage_data[1])
    interval = jax.jit(lambda w: prob._interval(w, targets, d)[1])
    check_grads(interval, (ws,), order=1, modes=("fwd", "rev"))


@pytest.mark.slow  # ~2 min; the flat Hessian's check against differences stays in the default run
def test_structured_blocks_equal_generic(prob, targets, rng):
    """The structure-aware derivative blocks equal plain JAX differentiation of the stage
    and boundary functions (a small problem, to keep compilation short)."""
    small = GaitProblem(prob.robot, GaitConfig(n_intervals=3))
    generic = dataclasses.replace(small.nlp, blocks_fn=None)
    z = jnp.asarray(rng.uniform(-0.5, 0.5, small.nlp.n))
    y = jnp.asarray(rng.normal(size=small.nlp.m))
    a = small.nlp.blocks_jit(z, y, 0.7, targets, hessian=True)
    b = generic.blocks_jit(z, y, 0.7, targets, hessian=True)
    for name in ("Jc", "gf", "H", "Jb", "gF", "Hb"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-11, err_msg=name)


def test_compact_stage_hessian_equals_generic(prob, targets, rng):
    """The solver's stage Hessian in parts (StageHessian: the nodes' blocks and the step
    time's row, the interval's Hessian pushed along those directions only) equals plain
    JAX differentiation, dense and through the operations the KKT code uses; on the cost
    of transport and the trapezoidal scheme (the structured-blocks test above covers the
    torque cost and Hermite-Simpson; the solver tests run that case through the KKT code)."""
    from hzdjax.collocation.nlp import StageHessian

    small = GaitProblem(prob.robot, GaitConfig(n_intervals=2, cost="cot", scheme="trapezoidal"))
    nlp = small.nlp
    generic = dataclasses.replace(nlp, blocks_fn=None)
    z = jnp.asarray(rng.uniform(-0.5, 0.5, nlp.n))
    y = jnp.asarray(rng.normal(size=nlp.m))
    a = jax.jit(lambda z, y: nlp.stage_blocks(z, y, 0.7, targets, compact=True))(z, y)
    b = generic.blocks_jit(z, y, 0.7, targets, hessian=True)
    assert isinstance(a.H, StageHessian) and a.H.shape == b.H.shape
    scale = float(jnp.abs(b.H).max())
    np.testing.assert_allclose(a.H.dense(), b.H, atol=1e-12 * scale)
    np.testing.assert_allclose(a.H.stage(1), b.H[1], atol=1e-12 * scale)
    np.testing.assert_allclose(a.H.sum_stages(), b.H.sum(0), atol=1e-12 * scale)
    V = jnp.asarray(rng.normal(size=b.H.shape[:2]))
    np.testing.assert_allclose(a.H.matvec(V), jnp.einsum("kvw,kw->kv", b.H, V),
                               atol=1e-11 * scale)  # fmt: skip
    for name in ("Jc", "gf", "Jb", "gF", "Hb"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-11, err_msg=name)


def test_hessian_matches_finite_differences(prob, targets, solver, rng):
    """Flat sparse Lagrangian Hessian (IPOPT's input) against central differences of the
    Lagrangian gradient along random directions."""
    nlp, sp = prob.nlp, solver.sparsity
    z = jnp.asarray(generic_guess(prob, targets))
    y = jnp.asarray(rng.normal(size=nlp.m))
    vals = solver.flat.hessian(z, y, 1.0, targets)
    H = np.zeros((nlp.n, nlp.n))
    H[sp.hess_rows, sp.hess_cols] = vals
    H = H + np.tril(H, -1).T
    grad_L = jax.jit(jax.grad(lambda z: nlp.lagrangian(z, y, 1.0, targets)))
    eps = 1e-5
    for _ in range(3):
        d = jnp.asarray(rng.normal(size=nlp.n))
        fd = (grad_L(z + eps * d) - grad_L(z - eps * d)) / (2 * eps)
        np.testing.assert_allclose(H @ np.asarray(d), fd, atol=FD_TOL * max(1, np.abs(fd).max()))
    # and the sparse Jacobian against the dense autodiff Jacobian
    J = np.zeros((nlp.m, nlp.n))
    J[sp.jac_rows, sp.jac_cols] = solver.flat.jacobian(z, targets)
    J_ad = np.asarray(jax.jit(jax.jacfwd(nlp.constraints))(z, targets))
    np.testing.assert_allclose(J, J_ad, atol=1e-10)


# ---- IPOPT and the closed loop ----------------------------------------------------------


def test_ipopt_finds_periodic_gait(prob, solution):
    from hzdjax.solver import Status

    assert solution.status in (Status.CONVERGED, Status.ACCEPTABLE), solution.message
    assert solution.max_violation <= FEAS_TOL
    g = prob.unpack(solution.z)
    assert abs(g.T - 0.5) < 1e-9  # step length / speed
    assert np.all(np.abs(g.u) <= prob.robot.u_max + 1e-6)


def test_closed_loop_returns_to_initial_state(prob, solution):
    from hzdjax.hybrid.simulate import simulate_step

    res = simulate_step(prob, prob.unpack(solution.z), steps=3000)
    assert res.error <= RETURN_TOL, res.error


@pytest.mark.slow  # ~75 s; our solver's: test_sweep.py::test_infeasible_point_not_converged
def test_infeasible_target_reported(prob, solver):
    """A 2 m step for 0.8 m legs: IPOPT's infeasibility, not a crash or a false success."""
    from hzdjax.solver import Status
    from hzdjax.solver.ipopt import IpoptOptions

    p = prob.targets(2.0, 0.7)
    # at 0.7 m/s IPOPT stops as locally infeasible after ~410 iterations; at 1.0 m/s its
    # path is round-off sensitive (it can wander to the iteration limit instead)
    sol = solver.solve(generic_guess(prob, p), p, IpoptOptions(max_iter=1000))
    assert sol.status not in (Status.CONVERGED, Status.ACCEPTABLE)
    assert sol.status == Status.INFEASIBLE, sol.message
    assert sol.max_violation > 1e-3


@pytest.mark.parametrize("chunk", [0, 1, 2, 50])
def test_chunked_jacobian_and_hessian_in_one_pass(rng, chunk):
    """The one-pass (Jacobian, Hessian of y . c) in tangent chunks (2 of 7: groups that do
    not divide the size) against jax.jacfwd and jax.hessian."""
    from hzdjax.collocation.gait import _jacfwd_chunked, _with_weighted_gradient

    A, y = jnp.asarray(rng.normal(size=(5, 7))), jnp.asarray(rng.normal(size=5))
    w = jnp.asarray(rng.normal(size=7))

    def c(w):
        return jnp.sin(A @ w) * jnp.sum(w**2)

    J, H = _jacfwd_chunked(_with_weighted_gradient(c, y), w, chunk)
    np.testing.assert_allclose(J, jax.jacfwd(c)(w), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(H, jax.hessian(lambda w: y @ c(w))(w), rtol=1e-12, atol=1e-12)


def test_foot_gap_row(digit, fivelink, rng):
    """Digit's node inequalities end with the feet's sideways gap: (y_st - y_sw) - gap for a
    left stance (the swing foot to the right), from the opt model's kinematics, at the
    nominal pose and at a pose that swings the right foot across; the default gap is the
    feet's widths plus 2 cm; a planar robot has no such row; a negative gap is refused."""
    from hzdjax import model as hm
    from hzdjax.errors import ConfigError

    prob = GaitProblem(digit, GaitConfig(n_intervals=2))
    hw = prob.stance.half_width + prob.swing.half_width
    assert prob.foot_gap == pytest.approx(hw + 0.02)
    assert prob.n_node_ineq == prob.n_cone + 3
    p = prob.targets(0.3, 0.6)
    opt = digit.opt
    crossed = np.asarray(digit.q_nominal, float).copy()
    crossed[opt.jnt_qposadr[opt.joint_id("right_hip_roll")]] -= 0.6  # right foot to the left
    for q in (np.asarray(digit.q_nominal, float), crossed):
        w = np.zeros(prob.lay.size)
        w[: prob.lay.n] = q
        _, ineq = prob._node(jnp.asarray(w), p)
        pos = hm.all_sites(opt, hm.forward_kinematics(opt, jnp.asarray(q))).pos
        gap = float(pos[prob.site_st, 1] - pos[prob.site_sw, 1])
        assert float(ineq[-1]) == pytest.approx(gap - prob.foot_gap, abs=1e-12)
    assert float(ineq[-1]) < 0  # the crossed pose violates it
    assert GaitProblem(fivelink, GaitConfig(n_intervals=2)).n_node_ineq == hybrid.n_cone_rows(
        fivelink, fivelink.contacts["left"]) + 2  # fmt: skip
    with pytest.raises(ConfigError, match="foot_gap"):
        GaitProblem(digit, GaitConfig(n_intervals=2, foot_gap=-0.1))


def test_touchdown_speed_rows(digit, rng):
    """limits.touchdown_speed adds 12 boundary inequalities on Digit: the bound minus and
    plus the swing foot's velocity just before touchdown (its site Jacobian times the final
    node's v; angular rows times the foot's half-length); off by default; <= 0 refused."""
    from hzdjax import model as hm
    from hzdjax.errors import ConfigError

    base = GaitProblem(digit, GaitConfig(n_intervals=2))
    prob = GaitProblem(digit, GaitConfig(n_intervals=2, touchdown_speed=0.5))
    assert base.n_td == 0 and prob.n_td == 12
    assert prob.nlp.ncb == base.nlp.ncb + 12
    assert np.all(np.isinf(prob.nlp.cu_b[-12:])) and np.all(prob.nlp.cl_b[-12:] == 0)
    x0 = jnp.zeros(prob.per_stage * prob.lay.size)
    theta_n = 1 + prob.n_alpha
    q, v = np.asarray(digit.q_nominal, float), rng.normal(size=prob.lay.n)
    wN = np.zeros(prob.lay.size)
    wN[: prob.lay.n], wN[prob.lay.n : 2 * prob.lay.n] = q, v
    g = np.concatenate([[0.5], np.zeros(theta_n - 1), wN, np.zeros(prob.n_imp)])
    _, ic = prob._bnd_rest(x0, jnp.asarray(g), prob.targets(0.3, 0.6))
    s = hm.all_sites(digit.opt, hm.forward_kinematics(digit.opt, jnp.asarray(q)))
    v_td = np.array(s.jac[prob.site_sw][prob.rows_sw] @ v)
    v_td[3:] *= prob.swing.half_length
    np.testing.assert_allclose(ic[-12:], np.concatenate([0.5 - v_td, 0.5 + v_td]), atol=1e-12)
    with pytest.raises(ConfigError, match="touchdown_speed"):
        GaitProblem(digit, GaitConfig(n_intervals=2, touchdown_speed=0.0))


def test_guess_batch_in_sub_batches_on_cpu(prob, monkeypatch):
    """On the CPU a batch of guesses larger than CPU_GUESS_BATCH is computed in calls of that
    size (jax 0.10.2 hung on a batch of 121 Digit guesses): each row is its target's guess
    (the unbatched one, to rounding), in order, padded or not."""
    from hzdjax.collocation import guess

    if jax.default_backend() != "cpu":
        pytest.skip("the sub-batches are the CPU backend's")
    P = np.stack([np.asarray(prob.targets(a, b)) for a, b in ((0.3, 0.6), (0.4, 0.8), (0.5, 0.7))])
    one = np.stack([generic_guess(prob, p) for p in P])  # the module's unbatched program
    monkeypatch.setattr(guess, "CPU_GUESS_BATCH", 2)
    split = guess.generic_guess_batch(prob, P)  # calls of 2, the last one padded
    assert split.shape == one.shape
    np.testing.assert_allclose(split, one, rtol=0, atol=1e-12)
    padded = guess.generic_guess_batch(prob, P[:1], pad_to=3)
    np.testing.assert_allclose(padded, one[:1], rtol=0, atol=1e-12)
    assert np.abs(one[0] - one[2]).max() > 1e-3  # distinct targets, distinct guesses


def test_guess_program_makes_lapack_calls_in_order(prob):
    """The batched guesses' program (on the CPU) makes its LAPACK calls (the IK's solves,
    the impact's, the forces' least squares) one after the other: two at once hung jaxlib
    0.10's CPU runtime on this 2-core machine (a 3 x 3 Digit grid's guesses in 9 of 14
    runs, 2026-12-25; hzdjax.xla_cpu)."""
    from hzdjax.collocation import guess
    from hzdjax.xla_cpu import concurrent_lapack

    if jax.default_backend() != "cpu":
        pytest.skip("XLA's CPU programs")
    P = np.stack([np.asarray(prob.targets(a, b)) for a, b in ((0.3, 0.6), (0.4, 0.8))])
    guess.generic_guess_batch(prob, P)
    f = guess._CACHE[("batch", id(prob))][1]
    hlo = f.lower(jnp.asarray(P)).compile().as_text()
    assert "lapack_" in hlo  # the program has LAPACK calls to order
    assert concurrent_lapack(hlo) == []
