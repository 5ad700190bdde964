"""The dense QP solver (hzdjax.solver.qp) against Clarabel (the reference) on random feasible
problems, in both equality treatments; KKT conditions at its solutions; one batch holding
infeasible, unbounded and NaN problems beside feasible ones; edge cases (no equalities, no
inequalities), float32, an exhausted iteration budget, bad options."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzdjax.errors import ConfigError
from hzdjax.solver import Status
from hzdjax.solver.qp import QPOptions, solve_qp

clarabel = pytest.importorskip("clarabel")
sps = pytest.importorskip("scipy.sparse")

N, P, M = 10, 3, 8  # variables, equality rows, inequality rows
N_FEASIBLE = 6
TOL = 1e-10  # the solver's relative KKT tolerance in these tests (its default is 1e-8)
# Both solvers stop at relative KKT residuals ~1e-10 on O(1) data and the optimum is unique
# (H positive definite on the null space of A), so x and the objective agree to about that:
# measured 2e-10 for both (x max-norm, objective relative); 1e-8 leaves room.
X_TOL = 1e-8
OBJ_RTOL = 1e-8
FEAS_TOL = 1e-9  # |Ax - b|, bound violation at a converged point (measured 2e-15, 0)
FLOAT32_TOL = 1e-4  # relative KKT tolerance in float32 (eps 1.2e-7)


def _problem(rng, rank: int):
    """A feasible QP: H = F'F of the given rank, x0 satisfying every row, rows of C
    one-sided (either side) or two-sided around C x0. With rank >= N - P the null space of
    H meets that of A only at 0 (generic A), so the optimum is unique."""
    F = rng.standard_normal((rank, N))
    H = F.T @ F
    g = rng.standard_normal(N)
    A = rng.standard_normal((P, N))
    x0 = rng.standard_normal(N)
    C = rng.standard_normal((M, N))
    lo = C @ x0 - rng.uniform(0.0, 1.0, M)
    hi = C @ x0 + rng.uniform(0.0, 1.0, M)
    kind = np.arange(M) % 3  # 0: two-sided, 1: upper only, 2: lower only
    lo, hi = np.where(kind == 1, -np.inf, lo), np.where(kind == 2, np.inf, hi)
    return H, g, A, A @ x0, C, lo, hi


def _clarabel(H, g, A, b, C, lo, hi):
    fl, fu = np.isfinite(lo), np.isfinite(hi)
    G = np.vstack([A, C[fu], -C[fl]])
    h = np.concatenate([b, hi[fu], -lo[fl]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-11
    cones = [clarabel.ZeroConeT(A.shape[0]), clarabel.NonnegativeConeT(int(fu.sum() + fl.sum()))]
    sol = clarabel.DefaultSolver(
        sps.csc_matrix(np.triu(H)), g, sps.csc_matrix(G), h, cones, s
    ).solve()
    assert str(sol.status) == "Solved"
    return np.array(sol.x), sol.obj_val


def _stack(problems):
    return [jnp.asarray(np.stack(a)) for a in zip(*problems, strict=True)]


@pytest.fixture(scope="module")
def problems():
    rng = np.random.default_rng(0)
    feas = [_problem(rng, N) for _ in range(N_FEASIBLE - 2)] + [
        _problem(rng, N - P) for _ in range(2)
    ]
    # infeasible: an equality x_0 = 0 against a row x_0 >= 1
    H, g, A, b, C, lo, hi = (np.array(a) for a in _problem(rng, N))
    A[0], b[0] = np.eye(N)[0], 0.0
    C[0], lo[0], hi[0] = np.eye(N)[0], 1.0, np.inf
    infeasible = (H, g, A, b, C, lo, hi)
    # unbounded below: H = 0, g = -d with d in the null space of A and of every row of C
    _, _, A0, b0, C0, lo0, hi0 = (np.array(a) for a in _problem(rng, N))
    d = np.linalg.svd(A0)[2][-1]
    C0 = C0 - np.outer(C0 @ d, d)
    x1 = np.linalg.lstsq(A0, b0, rcond=None)[0]
    lo0 = np.where(np.isfinite(lo0), C0 @ x1 - 1.0, -np.inf)  # the same sides, around x1
    hi0 = np.where(np.isfinite(hi0), C0 @ x1 + 1.0, np.inf)
    unbounded = (np.zeros((N, N)), -d, A0, b0, C0, lo0, hi0)
    nan = tuple(np.array(a) for a in _problem(rng, N))
    nan[0][1, 1] = np.nan
    return feas, [infeasible, unbounded, nan]


@pytest.fixture(scope="module", params=["nullspace", "kkt"])
def batch(request, problems):
    """One vmapped solve of the feasible problems and the three bad ones (one compile per
    equality treatment)."""
    feas, bad = problems
    opts = QPOptions(tol=TOL, equalities=request.param)
    f = jax.jit(jax.vmap(lambda *a: solve_qp(*a, opts)))
    return request.param, f, f(*_stack(feas + bad))


def _take(sol, i):
    return jax.tree.map(lambda a: np.asarray(a)[i], sol)


def test_matches_clarabel(problems, batch):
    feas, _ = problems
    _, _, sol = batch
    for i, prob in enumerate(feas):
        s = _take(sol, i)
        x_ref, obj_ref = _clarabel(*prob)
        assert s.status == Status.CONVERGED
        assert s.iterations < 25
        np.testing.assert_allclose(s.x, x_ref, atol=X_TOL)
        assert abs(s.objective - obj_ref) <= OBJ_RTOL * max(1.0, abs(obj_ref))


def test_kkt_conditions(problems, batch):
    """Feasibility, stationarity, sign and complementarity of the multipliers, recomputed
    here from (x, y, z) alone; the reported residuals are the same numbers."""
    feas, _ = problems
    _, _, sol = batch
    for i, (H, g, A, b, C, lo, hi) in enumerate(feas):
        s = _take(sol, i)
        Cx = C @ s.x
        assert np.abs(A @ s.x - b).max() <= FEAS_TOL
        assert np.all(Cx >= lo - FEAS_TOL) and np.all(Cx <= hi + FEAS_TOL)
        dual = H @ s.x + g + A.T @ s.y + C.T @ s.z
        scale = 1 + max(np.abs(H @ s.x).max(), np.abs(g).max(), np.abs(C.T @ s.z).max())
        assert np.abs(dual).max() <= 10 * TOL * scale
        # z > 0 only at an upper bound, z < 0 only at a lower bound
        z_up, z_lo = np.maximum(s.z, 0), np.maximum(-s.z, 0)
        gap_u = np.where(np.isfinite(hi), hi - Cx, 0.0)
        gap_l = np.where(np.isfinite(lo), Cx - lo, 0.0)
        assert np.all(z_up[~np.isfinite(hi)] == 0) and np.all(z_lo[~np.isfinite(lo)] == 0)
        assert max((gap_u * z_up).max(), (gap_l * z_lo).max()) <= 10 * TOL * (1 + abs(s.objective))
        np.testing.assert_allclose(s.residuals.dual, np.abs(dual).max(), rtol=1e-3, atol=1e-14)
        assert s.residuals.eq <= FEAS_TOL and s.residuals.ineq <= FEAS_TOL


def test_bad_problems_have_their_status(problems, batch):
    """Infeasible, unbounded and NaN problems end with their own status, residuals
    reported, and leave the feasible problems of the same batch unaffected."""
    feas, _ = problems
    _, _, sol = batch
    n = len(feas)
    inf, unb, nan = (_take(sol, n + k) for k in range(3))
    assert inf.status == Status.INFEASIBLE
    # x_0 = 0 against x_0 >= 1: a violation of 1 remains, split between the two rows
    assert inf.residuals.eq + inf.residuals.ineq > 0.99
    assert unb.status == Status.FAILED
    assert unb.objective < -1e6
    assert nan.status == Status.NON_FINITE
    assert np.all(np.asarray(sol.status)[:n] == Status.CONVERGED)


def test_batch_is_independent_of_its_neighbours(problems, batch):
    """The same problems in another order (same compiled program): identical results."""
    feas, bad = problems
    _, f, sol = batch
    order = np.roll(np.arange(len(feas) + len(bad)), 3)
    probs = feas + bad
    again = f(*_stack([probs[i] for i in order]))
    for k, i in enumerate(order):
        np.testing.assert_array_equal(np.asarray(again.x)[k], np.asarray(sol.x)[i])
        assert int(np.asarray(again.status)[k]) == int(np.asarray(sol.status)[i])


def test_unbatched_jit_agrees(problems, batch):
    feas, _ = problems
    mode, _, sol = batch
    if mode != "nullspace":
        pytest.skip("one unbatched compile is enough")
    one = jax.jit(lambda *a: solve_qp(*a, QPOptions(tol=TOL)))(*map(jnp.asarray, feas[0]))
    np.testing.assert_allclose(np.asarray(one.x), np.asarray(sol.x)[0], atol=1e-12)
    assert int(one.status) == Status.CONVERGED


@pytest.mark.parametrize("drop", ["equalities", "inequalities"])
def test_without_equalities_or_inequalities(problems, drop):
    H, g, A, b, C, lo, hi = problems[0][0]
    if drop == "equalities":
        A, b = A[:0], b[:0]
    else:
        C, lo, hi = C[:0], lo[:0], hi[:0]
    sol = jax.jit(lambda *a: solve_qp(*a, QPOptions(tol=TOL)))(
        *map(jnp.asarray, (H, g, A, b, C, lo, hi))
    )
    assert int(sol.status) == Status.CONVERGED
    x_ref, _ = _clarabel(H, g, A, b, C, lo, hi)
    np.testing.assert_allclose(np.asarray(sol.x), x_ref, atol=X_TOL)


def test_float32(problems):
    prob = [jnp.asarray(a, jnp.float32) for a in problems[0][0]]
    sol = jax.jit(lambda *a: solve_qp(*a, QPOptions(tol=FLOAT32_TOL)))(*prob)
    assert sol.x.dtype == jnp.float32
    assert int(sol.status) == Status.CONVERGED
    x_ref, _ = _clarabel(*problems[0][0])
    np.testing.assert_allclose(np.asarray(sol.x), x_ref, atol=1e-2)


def test_budget_exhausted_is_reported(problems):
    """Two iterations are too few: max_iterations, with the (large) residuals reported."""
    prob = list(map(jnp.asarray, problems[0][0]))
    sol = jax.jit(lambda *a: solve_qp(*a, QPOptions(max_iter=2)))(*prob)
    assert int(sol.status) == Status.MAX_ITERATIONS
    assert int(sol.iterations) == 2
    res = np.array([float(r) for r in sol.residuals])
    assert np.all(np.isfinite(res)) and res.max() > 1e-3


def test_bad_options():
    with pytest.raises(ConfigError, match="equalities"):
        QPOptions(equalities="schur")
    with pytest.raises(ConfigError, match="QPOptions"):
        QPOptions(tol=0.0)
