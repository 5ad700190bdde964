"""A primal-dual interior-point method in pure JAX for a StageNLP, batched with vmap.

The algorithm follows IPOPT's (Waechter & Biegler 2006) in its main lines, so that the two
reach the same local solutions from the same start:

- inequality rows get slacks s (cl <= s <= cu), variable and slack bounds a log barrier
  with the monotone (Fiacco-McCormick) decrease of mu;
- the Newton step solves the KKT system through the NLP's stage structure
  (:mod:`hzdjax.solver.kkt`: block-tridiagonal plus arrowhead, linear in the stages), with
  one step of iterative refinement;
- inertia correction without inertia (Chiang & Zavala 2016): the step is accepted when the
  Hessian has positive curvature along its tangential component, else dw grows; or
  (``IpmOptions.inertia = "inertia"``) IPOPT's own test, exactly m negative eigenvalues of
  the KKT matrix (counted by :func:`hzdjax.solver.kkt.factor`), which follows IPOPT's path
  where the Hessian is indefinite (the curvature test accepts steps IPOPT regularises, and
  the two may end in different local optima);
- fraction-to-boundary rule, a filter line search on (infeasibility, barrier objective)
  with the switching condition and Armijo rule;
- gradient-based scaling of the objective and the constraint rows at the start point,
  times the NLP's ``objective_scale`` for the objective (IPOPT's ``obj_scaling_factor``);
- exact Lagrangian Hessian from JAX; float64.

Contract (optimistix style): an immutable :class:`IpmOptions`, ``init`` / ``step`` /
``terminated``, one driver (``run_steps``; ``solve_one`` for a whole solve) owning the
``while_loop``, statuses from :class:`~hzdjax.solver.results.Status` per problem.
``IpmSolver.solve_batch`` vmaps over targets and initial guesses, in chunks, with one of two
drivers giving the same iterates: the split driver (the default where the NLP has
``blocks_pre``) runs the loop on the host, an iteration being a few programs, the parts of
``blocks_pre`` (``pre_blocks``; the gait NLP's: the node derivatives, most of the code, and
the boundary's) and the rest (``split_step``), compiled side by side in threads with
``init``'s (compile time is most of a cold run, and XLA compiles a
program on one core); the one-program driver (``split=False``) vmaps ``run_steps``, two
programs in all, ``init``'s and the loop's. A point that hits a NaN ends with
``non_finite`` and leaves the others untouched. Differences from IPOPT: no restoration
phase (a run of failed line searches ends the point as infeasible or failed), no second-order
correction, multipliers start at zero; and a feasibility polish (``IpmOptions.polish``): once
the optimality error is within ``tol`` but the violation is not within
``constr_viol_tol``, the step is the least-change correction of the constraints alone
(Hessian dropped, primal diagonal Sigma + 1, multipliers kept), accepted on a decrease of the
infeasibility. On flat, ill-conditioned problems (Digit's short fast gaits) full Newton steps
slide along the optimal valley and keep re-opening the last 1e-6 of violation for a hundred
iterations; the polish closes it in a few.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hzdjax.collocation.nlp import StageBlocks, StageNLP
from hzdjax.solver import kkt
from hzdjax.solver.results import Solution, Status, max_violation

RUNNING = -1


@dataclasses.dataclass(frozen=True)
class IpmOptions:
    tol: float = 1e-8  # scaled optimality error (IPOPT's tol)
    constr_viol_tol: float = 1e-8  # unscaled constraint violation
    max_iter: int = 500
    mu_init: float = 0.1
    mu_min: float | None = None  # default tol / 10
    kappa_eps: float = 10.0
    kappa_mu: float = 0.2
    theta_mu: float = 1.5
    tau_min: float = 0.99
    bound_push: float = 1e-2
    bound_frac: float = 1e-2
    max_gradient: float = 100.0  # gradient-based scaling target
    obj_scale: float | None = None  # objective factor on top (None: nlp.objective_scale)
    delta_c: float = 1e-10  # regularisation of equality rows
    delta_w0: float = 1e-4
    delta_w_max: float = 1e40
    max_corrections: int = 14
    curvature: float = 1e-8  # tangential curvature test
    max_backtracks: int = 25
    max_ls_failures: int = 10
    refine: int = 1
    filter_size: int = 64
    kappa_sigma: float = 1e10
    polish: bool = True  # feasibility-only steps once optimal to tol (module docstring)
    # the Newton matrix's acceptance: "curvature" (inertia-free, Chiang & Zavala: positive
    # curvature along the step's tangential component) or "inertia" (IPOPT's: exactly m
    # negative eigenvalues, counted by kkt.factor; dearer, the Schur pivots' eigenvalues)
    inertia: str = "curvature"
    # the stage pivots' LU: "lapack" (jax.lax.linalg.lu: LAPACK on a CPU, cuBLAS's
    # batched getrf on a GPU) or "blocked" (hzdjax.solver.lu: panels by a Pallas kernel,
    # updates by matrix products; for a GPU, not the default: its batch-16 tail programs
    # compiled for minutes on an H200, benchmarks/README.md). The same pivots and factors
    # to rounding either way.
    lu: str = "lapack"
    # the stage chain's elimination (kkt.factor's elimination): "forward", "two_ended" (from
    # both ends at once: 6 dependent LUs instead of Digit's 10, ~10 % off a GPU solve, ~9 MB
    # a gait more; benchmarks/README.md) or "auto": "two_ended" on a GPU, "forward" on a CPU
    # (where it has no GPU's concurrency to gain and costs the memory; jaxlib 0.10.2's
    # runtime hung on its Digit program, as on the inertia variant's batches, until their
    # LAPACK calls were ordered: hzdjax.xla_cpu). The same solutions to rounding.
    elimination: str = "auto"

    def __post_init__(self):
        if self.inertia not in ("curvature", "inertia"):
            raise ValueError(f"IpmOptions.inertia: 'curvature' or 'inertia', got {self.inertia!r}")
        if self.lu not in kkt.LU_METHODS:
            raise ValueError(f"IpmOptions.lu: 'lapack' or 'blocked', got {self.lu!r}")
        if self.elimination not in ("auto", *kkt.ELIMINATIONS):
            raise ValueError(f"IpmOptions.elimination: 'auto', 'forward' or 'two_ended', "
                             f"got {self.elimination!r}")  # fmt: skip
        if self.elimination == "two_ended" and self.lu != "lapack":
            raise ValueError(f"IpmOptions.elimination 'two_ended' takes lu 'lapack', "
                             f"got {self.lu!r}")  # fmt: skip

    def stage_elimination(self) -> str:
        """The elimination the factorisation uses ("auto" resolved for jax's default
        backend; "forward" with the blocked LU)."""
        if self.elimination != "auto":
            return self.elimination
        return "forward" if jax.default_backend() == "cpu" or self.lu != "lapack" else "two_ended"


class Problem(NamedTuple):
    """Static data of one problem family (shared by a batch): bounds, masks, scales."""

    zl: jnp.ndarray
    zu: jnp.ndarray
    sl: jnp.ndarray  # scaled row bounds
    su: jnp.ndarray
    eq: jnp.ndarray  # (m,) bool: equality rows
    free: jnp.ndarray  # (m,) bool: rows without finite bounds
    hzl: jnp.ndarray
    hzu: jnp.ndarray
    hsl: jnp.ndarray
    hsu: jnp.ndarray


class IpmState(NamedTuple):
    z: jnp.ndarray
    s: jnp.ndarray
    y: jnp.ndarray  # multipliers of the scaled rows
    zL: jnp.ndarray
    zU: jnp.ndarray
    vL: jnp.ndarray
    vU: jnp.ndarray
    f: jnp.ndarray  # scaled objective at z
    c: jnp.ndarray  # scaled constraints at z
    sf: jnp.ndarray  # objective scale
    sr: jnp.ndarray  # (m,) row scales (0 on free rows)
    mu: jnp.ndarray
    filt: jnp.ndarray  # (F, 2) filter entries (theta, phi); inf where empty
    n_filt: jnp.ndarray
    theta_max: jnp.ndarray
    theta_min: jnp.ndarray
    dw_last: jnp.ndarray
    it: jnp.ndarray
    ls_fail: jnp.ndarray
    status: jnp.ndarray
    err: jnp.ndarray  # last optimality error (mu = 0)


# ---- problem data ---------------------------------------------------------------------
def problem_data(nlp: StageNLP) -> tuple[Problem, np.ndarray, np.ndarray]:
    """Bounds and row classes (numpy cl, cu are returned for the unscaled violation)."""
    zl, zu, cl, cu = nlp.bounds()
    eq = np.isfinite(cl) & (cl == cu)
    hsl, hsu = np.isfinite(cl) & ~eq, np.isfinite(cu) & ~eq
    free = ~eq & ~hsl & ~hsu
    P = Problem(
        jnp.asarray(zl), jnp.asarray(zu), jnp.asarray(cl), jnp.asarray(cu),
        jnp.asarray(eq), jnp.asarray(free), jnp.asarray(np.isfinite(zl)),
        jnp.asarray(np.isfinite(zu)), jnp.asarray(hsl), jnp.asarray(hsu),
    )  # fmt: skip
    return P, cl, cu


def _scaled_blocks(blk: StageBlocks, sf, sr, K: int, ncs: int) -> StageBlocks:
    """Derivative blocks of the scaled problem (objective sf f, rows sr c) from blocks
    whose Hessian already carries the weights (sf, y sr)."""
    srs, srb = sr[: K * ncs].reshape(K, ncs), sr[K * ncs :]
    return StageBlocks(blk.Jc * srs[:, :, None], blk.gf * sf, blk.H, blk.Jb * srb[:, None],
                       blk.gF * sf, blk.Hb)  # fmt: skip


def _where(m, a, b=0.0):
    return jnp.where(m, a, b)


def _gaps(P: Problem, z, s):
    """Distances to the finite bounds (1 where a bound is absent)."""
    return (_where(P.hzl, z - P.zl, 1.0), _where(P.hzu, P.zu - z, 1.0),
            _where(P.hsl, s - P.sl, 1.0), _where(P.hsu, P.su - s, 1.0))  # fmt: skip


def _barrier(P: Problem, f, z, s, mu):
    gl, gu, hl, hu = _gaps(P, z, s)
    logs = (_where(P.hzl, jnp.log(gl)).sum() + _where(P.hzu, jnp.log(gu)).sum()
            + _where(P.hsl, jnp.log(hl)).sum() + _where(P.hsu, jnp.log(hu)).sum())  # fmt: skip
    return f - mu * logs


def _theta(P: Problem, c, s):
    return jnp.sum(jnp.abs(_where(P.free, 0.0, c - s)))


# ---- init -----------------------------------------------------------------------------
def _push(x, lo, hi, hl, hu, push, frac):
    """IPOPT's bound push: move x inside [lo, hi] by a margin."""
    lo_f, hi_f = jnp.where(hl, lo, 0.0), jnp.where(hu, hi, 0.0)
    pl = jnp.minimum(push * jnp.maximum(1.0, jnp.abs(lo_f)), frac * (hi_f - lo_f))
    pu = jnp.minimum(push * jnp.maximum(1.0, jnp.abs(hi_f)), frac * (hi_f - lo_f))
    pl = jnp.where(hu, pl, push * jnp.maximum(1.0, jnp.abs(lo_f)))
    pu = jnp.where(hl, pu, push * jnp.maximum(1.0, jnp.abs(hi_f)))
    x = jnp.where(hl, jnp.maximum(x, lo_f + pl), x)
    x = jnp.where(hu, jnp.minimum(x, hi_f - pu), x)
    both = hl & hu & (lo_f + pl > hi_f - pu)
    return jnp.where(both, 0.5 * (lo_f + hi_f), x)


def init(nlp: StageNLP, P: Problem, z0, p, o: IpmOptions) -> IpmState:
    """The start point, unscaled: no derivatives here. The scaling (which needs the
    Jacobian at the start) is set by the first ``step`` from the derivative blocks it
    computes anyway (:func:`_start_scaling`), so the solver's program holds one copy of
    the derivative code instead of two (compile time)."""
    z = _push(z0, P.zl, P.zu, P.hzl, P.hzu, o.bound_push, o.bound_frac)
    m = nlp.m
    f, c = nlp.evaluate(z, p)
    finite = jnp.isfinite(f) & jnp.all(jnp.isfinite(c)) & jnp.all(jnp.isfinite(z))
    ones = lambda mask: _where(mask, 1.0)  # noqa: E731
    F = o.filter_size
    return IpmState(
        z=z, s=c, y=jnp.zeros(m), zL=ones(P.hzl), zU=ones(P.hzu), vL=ones(P.hsl),
        vU=ones(P.hsu), f=f, c=c, sf=jnp.asarray(1.0), sr=_where(P.free, 0.0, 1.0),
        mu=jnp.asarray(o.mu_init), filt=jnp.full((F, 2), jnp.inf), n_filt=jnp.asarray(0),
        theta_max=jnp.asarray(jnp.inf), theta_min=jnp.asarray(0.0),
        dw_last=jnp.asarray(0.0), it=jnp.asarray(0), ls_fail=jnp.asarray(0),
        status=jnp.where(finite, RUNNING, int(Status.NON_FINITE)), err=jnp.asarray(jnp.inf),
    )  # fmt: skip


def _start_scaling(nlp: StageNLP, P: Problem, st: IpmState, blk: StageBlocks,
                   o: IpmOptions) -> IpmState:  # fmt: skip
    """The first iteration's completion of ``init``: gradient-based scaling of the
    objective and rows from the start point's blocks (``blk``: unscaled, objective weight
    1), the scaled f and c, the slacks pushed inside their scaled bounds, the filter's
    theta bounds."""
    grad = kkt.gradient(nlp, blk)
    row_max = jnp.concatenate([jnp.abs(blk.Jc).max(2).reshape(-1), jnp.abs(blk.Jb).max(1)])
    sr = jnp.minimum(1.0, o.max_gradient / jnp.maximum(row_max, 1e-300))
    sr = _where(P.free, 0.0, sr)
    sf = jnp.minimum(1.0, o.max_gradient / jnp.maximum(jnp.abs(grad).max(), 1e-300))
    sf = sf * (nlp.objective_scale if o.obj_scale is None else o.obj_scale)  # IPOPT's way
    f, c = st.f * sf, st.c * sr
    Ps = _scale_rows(P, sr)
    s = _push(c, Ps.sl, Ps.su, Ps.hsl, Ps.hsu, o.bound_push, o.bound_frac)
    s = jnp.where(P.eq, Ps.sl, jnp.where(P.free, c, s))
    th = _theta(Ps, c, s)
    return st._replace(s=s, f=f, c=c, sf=sf, sr=sr, theta_max=1e4 * jnp.maximum(1.0, th),
                       theta_min=1e-4 * jnp.maximum(1.0, th))  # fmt: skip


def _scale_rows(P: Problem, sr) -> Problem:
    """Row bounds of the scaled problem (free rows: both infinite)."""
    sl = jnp.where(P.free, -jnp.inf, P.sl * jnp.where(P.free, 1.0, sr))
    su = jnp.where(P.free, jnp.inf, P.su * jnp.where(P.free, 1.0, sr))
    return P._replace(sl=sl, su=su)


# ---- one iteration ----------------------------------------------------------------------
class _Residuals(NamedTuple):
    grad: jnp.ndarray
    r_d: jnp.ndarray
    r_s: jnp.ndarray
    r_p: jnp.ndarray


def _residuals(nlp, P, st: IpmState, blk) -> _Residuals:
    grad = kkt.gradient(nlp, blk)
    r_d = grad + kkt.jacT_vec(nlp, blk, st.y) - st.zL + st.zU
    ineq = ~P.eq & ~P.free
    r_s = _where(ineq, -st.y - st.vL + st.vU)
    r_p = _where(P.free, 0.0, st.c - st.s)
    return _Residuals(grad, r_d, r_s, r_p)


def _error(P, st: IpmState, res: _Residuals, mu):
    """IPOPT's scaled optimality error E_mu."""
    gl, gu, hl, hu = _gaps(P, st.z, st.s)
    n, m = st.z.shape[0], st.y.shape[0]
    s_max = 100.0
    bnd = jnp.abs(st.zL).sum() + jnp.abs(st.zU).sum() + jnp.abs(st.vL).sum() + jnp.abs(st.vU).sum()
    s_d = jnp.maximum(s_max, (jnp.abs(st.y).sum() + bnd) / (n + m)) / s_max
    s_c = jnp.maximum(s_max, bnd / (n + m)) / s_max
    dual = jnp.maximum(jnp.abs(res.r_d).max(), jnp.abs(res.r_s).max(initial=0.0))
    compl = jnp.concatenate([
        _where(P.hzl, st.zL * gl - mu), _where(P.hzu, st.zU * gu - mu),
        _where(P.hsl, st.vL * hl - mu), _where(P.hsu, st.vU * hu - mu),
    ])  # fmt: skip
    return jnp.maximum(jnp.maximum(dual / s_d, jnp.abs(res.r_p).max()),
                       jnp.abs(compl).max() / s_c)  # fmt: skip


class _Direction(NamedTuple):
    dz: jnp.ndarray
    ds: jnp.ndarray
    dy: jnp.ndarray
    dw: jnp.ndarray
    ok: jnp.ndarray


def _direction(nlp, P, st: IpmState, blk, res: _Residuals, mu, o: IpmOptions,
               polish=False) -> _Direction:  # fmt: skip
    """The Newton step; with ``polish`` (a traced bool), the least-change step onto the
    linearised constraints instead: no Hessian, primal diagonal Sigma + 1, no dual part."""
    gl, gu, hl, hu = _gaps(P, st.z, st.s)
    ineq = ~P.eq & ~P.free
    Sz = st.zL / gl + st.zU / gu
    Ss = _where(ineq, st.vL / hl + st.vU / hu)
    Dinv = jnp.where(ineq, 1.0 / jnp.maximum(Ss, 1e-300), 0.0)
    D = jnp.where(P.eq, o.delta_c, jnp.where(P.free, 1.0, Dinv))
    rd_hat = (res.grad + kkt.jacT_vec(nlp, blk, st.y) - _where(P.hzl, mu / gl)
              + _where(P.hzu, mu / gu))  # fmt: skip
    rs_hat = _where(ineq, -st.y - _where(P.hsl, mu / hl) + _where(P.hsu, mu / hu))
    rd_hat = jnp.where(polish, 0.0, rd_hat)
    rs_hat = jnp.where(polish, 0.0, rs_hat)
    ry = jnp.where(P.free, st.y, -res.r_p - rs_hat * Dinv)
    rhs = jnp.concatenate([-rd_hat, ry])
    rhs_n = jnp.concatenate([jnp.zeros_like(rd_hat), ry])
    n = nlp.n
    blk = blk._replace(hs=jnp.where(polish, 0.0, 1.0))  # no Hessian: a factor, not a zeroed copy
    Sz = Sz + jnp.where(polish, 1.0, 0.0)

    def attempt(dw):
        zd = Sz + dw
        fac = kkt.factor(nlp, blk, zd, D, inertia=o.inertia == "inertia", lu=o.lu,
                         elimination=o.stage_elimination())  # fmt: skip
        # the step and its normal component in one solve (two right-hand sides: one copy of
        # the solve's code, its couplings rebuilt once), then the refinement's, in a loop
        u, un = jax.vmap(lambda r: kkt.solve(nlp, blk, fac, r))(jnp.stack([rhs, rhs_n]))
        u = jax.lax.fori_loop(0, o.refine, lambda _, u: u + kkt.solve(
            nlp, blk, fac, rhs - kkt.matvec(nlp, blk, zd, D, u)), u)  # fmt: skip
        t = u[:n] - un[:n]
        Jt = kkt.jac_vec(nlp, blk, t)
        curv = t @ (kkt.hess_vec(nlp, blk, t) + zd * t) + jnp.sum(Ss * Jt**2)
        good = curv >= o.curvature * (t @ t)
        if o.inertia == "inertia":  # polish steps (no Hessian): the curvature test stays
            good = jnp.where(polish, good, fac.neg == nlp.m)
        return u, good & jnp.all(jnp.isfinite(u))

    def cond(c):
        _, ok, k, _ = c
        return ~ok & (k <= o.max_corrections)

    def body(c):  # k = 0: no regularisation; then IPOPT's dw schedule
        _, _, k, dw = c
        first = jnp.where(st.dw_last == 0.0, o.delta_w0, jnp.maximum(1e-20, st.dw_last / 3))
        grow = jnp.where(st.dw_last == 0.0, 100.0, 8.0)
        dw = jnp.where(k == 0, 0.0, jnp.where(k == 1, first, dw * grow))
        u, ok = attempt(dw)
        return u, ok, k + 1, dw

    c0 = _tied((jnp.zeros(n + nlp.m, rhs.dtype), False, 0, 0.0), st.mu)
    u, ok, _, dw = jax.lax.while_loop(cond, body, c0)
    dz, dy = u[:n], jnp.where(polish, 0.0, u[n:])
    ds = _where(ineq, kkt.jac_vec(nlp, blk, dz) + res.r_p)
    return _Direction(dz, ds, dy, dw, ok & (dw <= o.delta_w_max))


def _tied(carry, ref):
    """A loop's initial carry (a pytree; Python scalars become arrays of their types)
    made to depend on ``ref``, an array of the point's own, with its values unchanged
    (``where(isnan(ref), x, x)``, which XLA folds to x). Under vmap every carry is then
    batched from the start, as the loop's predicate is: vmap's while_loop rule finds which
    carries are batched by batching the body again until they stop changing, and an
    unbatched counter or flag costs one more pass over the whole body (the step program's
    two loops: 4.8 -> 3.0 s of tracing, Digit on a 2-core CPU, 2026-12-25)."""
    t = jnp.isnan(jnp.ravel(ref)[0])
    return jax.tree_util.tree_map(lambda x: jnp.where(t, x, x), carry)


def _max_step(x, dx, has, tau):
    """Largest a in (0, 1] with x + a dx >= (1 - tau) x on the masked entries (x > 0)."""
    ratio = jnp.where(has & (dx < 0), -tau * x / jnp.where(dx < 0, dx, -1.0), jnp.inf)
    return jnp.minimum(1.0, ratio.min(initial=jnp.inf))


def _weights(st: IpmState):
    """The blocks' multipliers and objective weight: the state's (the first iteration's
    objective weight 1, see :func:`_prepare`)."""
    return st.y * st.sr, jnp.where(st.it == 0, 1.0, st.sf)


def raw_blocks(nlp, p, st: IpmState, pre=None) -> StageBlocks:
    """The derivative blocks of an iteration, unscaled; ``pre``: :func:`pre_blocks` at
    ``st``, computed apart."""
    y, w = _weights(st)
    return nlp.stage_blocks(st.z, y, w, p, hessian=True, pre=pre, compact=True)


def pre_blocks(nlp, p, st: IpmState, part: int = 0):
    """Part ``part`` of the bulk of an iteration's derivative work (``StageNLP.blocks_pre``),
    a program of the split driver's."""
    y, w = _weights(st)
    return nlp.blocks_pre[part](nlp, st.z, y, w, p)


def _prepare(nlp, P0: Problem, st: IpmState, raw: StageBlocks, o: IpmOptions):
    """The scaled blocks at the iterate (from :func:`raw_blocks`), the scaled problem
    data, and the state; the first iteration (it = 0, y = 0) also sets the scaling
    (:func:`_start_scaling`): its blocks are computed with objective weight 1 and their
    Hessian (sf times the objective's, as y = 0) multiplied by sf once it is known."""
    first = st.it == 0
    st = jax.tree_util.tree_map(lambda a, b: jnp.where(first, a, b),
                                _start_scaling(nlp, P0, st, raw, o), st)  # fmt: skip
    w = jnp.where(first, st.sf, 1.0)
    raw = raw._replace(H=jax.tree_util.tree_map(lambda a: a * w, raw.H), Hb=raw.Hb * w)
    return st, _scale_rows(P0, st.sr), _scaled_blocks(raw, st.sf, st.sr, nlp.K, nlp.ncs)


def step(nlp, P0, p, st: IpmState, o: IpmOptions) -> IpmState:
    """One iteration; ``P0`` the unscaled problem data (scaled here by the state's rows)."""
    return step_from_blocks(nlp, P0, p, st, raw_blocks(nlp, p, st), o)


def step_from_blocks(nlp, P0, p, st: IpmState, raw: StageBlocks, o: IpmOptions) -> IpmState:
    """The iteration given its derivative blocks (:func:`raw_blocks` at ``st``)."""
    st, P, blk = _prepare(nlp, P0, st, raw, o)
    res = _residuals(nlp, P, st, blk)
    err0 = _error(P, st, res, 0.0)
    viol = _unscaled_violation(P, st)
    converged = (err0 <= o.tol) & (viol <= o.constr_viol_tol)
    finite = jnp.isfinite(err0)
    # barrier update (monotone), possibly several times
    mu_min = o.mu_min if o.mu_min is not None else o.tol / 10

    def dec(_, mu):
        small = _error(P, st, res, mu) <= o.kappa_eps * mu
        new = jnp.maximum(mu_min, jnp.minimum(o.kappa_mu * mu, mu**o.theta_mu))
        return jnp.where(small & (mu > mu_min), new, mu)

    mu = jax.lax.fori_loop(0, 4, dec, st.mu)
    reset = mu < st.mu
    filt = jnp.where(reset, jnp.inf, st.filt)
    n_filt = jnp.where(reset, 0, st.n_filt)
    polish = o.polish & (err0 <= o.tol) & ~converged
    d = _direction(nlp, P, st, blk, res, mu, o, polish)
    new = _line_search(nlp, P, p, st._replace(mu=mu, filt=filt, n_filt=n_filt), d, res, o,
                       polish)  # fmt: skip
    status = jnp.where(
        converged, int(Status.CONVERGED),
        jnp.where(~finite, int(Status.NON_FINITE),
                  jnp.where(st.it >= o.max_iter, int(Status.MAX_ITERATIONS), RUNNING)),
    )  # fmt: skip
    status = jnp.where((status == RUNNING) & ~d.ok, int(Status.FAILED), status)
    status = jnp.where((status == RUNNING) & (new.ls_fail >= o.max_ls_failures),
                       jnp.where(viol > 1e3 * o.constr_viol_tol, int(Status.INFEASIBLE),
                                 int(Status.FAILED)), status)  # fmt: skip
    stop = status != RUNNING
    out = jax.tree_util.tree_map(lambda a, b: jnp.where(stop, a, b), st, new)
    return out._replace(status=status, err=err0, it=jnp.where(stop, st.it, new.it))


def _unscaled_violation(P: Problem, st: IpmState):
    c = jnp.where(st.sr > 0, st.c / jnp.where(st.sr > 0, st.sr, 1.0), 0.0)
    lo = jnp.where(P.free, -jnp.inf, P.sl / jnp.where(st.sr > 0, st.sr, 1.0))
    hi = jnp.where(P.free, jnp.inf, P.su / jnp.where(st.sr > 0, st.sr, 1.0))
    v = jnp.maximum(jnp.maximum(lo - c, c - hi), 0.0)
    return jnp.max(_where(P.free, 0.0, v))


def _line_search(nlp, P, p, st: IpmState, d: _Direction, res, o: IpmOptions,
                 polish=False) -> IpmState:  # fmt: skip
    """Filter line search; a polish step (see _direction) is accepted on a decrease of the
    infeasibility alone, leaves the filter and the bound multipliers as they are."""
    mu = st.mu
    tau = jnp.maximum(o.tau_min, 1.0 - mu)
    gl, gu, hl, hu = _gaps(P, st.z, st.s)
    a_p = jnp.minimum(
        jnp.minimum(_max_step(gl, d.dz, P.hzl, tau), _max_step(gu, -d.dz, P.hzu, tau)),
        jnp.minimum(_max_step(hl, d.ds, P.hsl, tau), _max_step(hu, -d.ds, P.hsu, tau)),
    )
    dzL = _where(P.hzl, mu / gl - st.zL - st.zL / gl * d.dz)
    dzU = _where(P.hzu, mu / gu - st.zU + st.zU / gu * d.dz)
    dvL = _where(P.hsl, mu / hl - st.vL - st.vL / hl * d.ds)
    dvU = _where(P.hsu, mu / hu - st.vU + st.vU / hu * d.ds)
    a_d = jnp.minimum(
        jnp.minimum(_max_step(st.zL, dzL, P.hzl, tau), _max_step(st.zU, dzU, P.hzu, tau)),
        jnp.minimum(_max_step(st.vL, dvL, P.hsl, tau), _max_step(st.vU, dvU, P.hsu, tau)),
    )
    theta = _theta(P, st.c, st.s)
    phi = _barrier(P, st.f, st.z, st.s, mu)
    dphi = (res.grad - _where(P.hzl, mu / gl) + _where(P.hzu, mu / gu)) @ d.dz + (
        -_where(P.hsl, mu / hl) + _where(P.hsu, mu / hu)
    ) @ d.ds
    g_th, g_ph, eta, s_phi, s_th = 1e-5, 1e-8, 1e-8, 2.3, 1.1

    def trial(a):
        z = st.z + a * d.dz
        f, c = nlp.evaluate(z, p)
        f, c = f * st.sf, c * st.sr
        s = jnp.where(P.free, c, st.s + a * d.ds)
        th = _theta(P, c, s)
        ph = _barrier(P, f, z, s, mu)
        ok_num = jnp.isfinite(th) & jnp.isfinite(ph)
        switching = (theta <= st.theta_min) & (dphi < 0) & (
            a * (-dphi) ** s_phi > theta**s_th
        )  # fmt: skip
        armijo = ph <= phi + eta * a * dphi
        sufficient = (th <= (1 - g_th) * theta) | (ph <= phi - g_ph * theta)
        in_filter = jnp.all((th < st.filt[:, 0]) | (ph < st.filt[:, 1]))
        ftype = switching & armijo
        ok = ok_num & (th <= st.theta_max) & in_filter & jnp.where(switching, armijo, sufficient)
        ok = jnp.where(polish, ok_num & (th <= (1 - g_th) * theta), ok)
        return ok, ftype, (z, s, f, c)

    def cond(c):
        ok, _, j, _, _ = c
        return ~ok & (j < o.max_backtracks)

    def body(c):
        _, _, j, a, _ = c
        a = jnp.where(j == 0, a_p, 0.5 * a)
        ok, ftype, pt = trial(a)
        return ok, ftype, j + 1, a, pt

    pt0 = (st.z, st.s, st.f, st.c)
    c0 = _tied((False, False, 0, a_p, pt0), a_p)
    ok, ftype, _, a, (z, s, f, c) = jax.lax.while_loop(cond, body, c0)
    # augment the filter after h-type steps
    add = ok & ~ftype & ~polish
    entry = jnp.stack([(1 - g_th) * theta, phi - g_ph * theta])
    filt = jnp.where(add, st.filt.at[st.n_filt % st.filt.shape[0]].set(entry), st.filt)
    n_filt = st.n_filt + add.astype(st.n_filt.dtype)
    # a failed line search takes the shortest trial step and forgets the filter
    filt = jnp.where(ok, filt, jnp.inf)
    n_filt = jnp.where(ok, n_filt, 0)
    a_d = jnp.where(polish, 0.0, a_d)
    zL = st.zL + a_d * dzL
    zU = st.zU + a_d * dzU
    vL = st.vL + a_d * dvL
    vU = st.vU + a_d * dvU
    # keep the bound multipliers near the central path (IPOPT's kappa_sigma safeguard)
    ngl, ngu, nhl, nhu = _gaps(P, z, s)
    ks = o.kappa_sigma

    def safe(v, gap, has):
        return _where(has, jnp.clip(v, mu / (ks * gap), ks * mu / gap))

    return st._replace(
        z=z, s=s, y=st.y + a * d.dy, zL=safe(zL, ngl, P.hzl), zU=safe(zU, ngu, P.hzu),
        vL=safe(vL, nhl, P.hsl), vU=safe(vU, nhu, P.hsu), f=f, c=c, filt=filt, n_filt=n_filt,
        dw_last=jnp.where(d.dw > 0, d.dw, st.dw_last), it=st.it + 1,
        ls_fail=jnp.where(ok, 0, st.ls_fail + 1),
    )  # fmt: skip


# ---- driver -------------------------------------------------------------------------
def _strong(st: IpmState) -> IpmState:
    """The state without weak types (init's Python scalars, step's where): a segment's output
    then has its input's signature, and the segment function compiles once."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, a.dtype), st)


def terminated(st: IpmState) -> jnp.ndarray:
    """Whether the point has stopped (its status is set)."""
    return st.status != RUNNING


def run_steps(nlp: StageNLP, P: Problem, p, st: IpmState, o: IpmOptions, k) -> IpmState:
    """At most ``k`` (traced) more iterations of one point: the driver's while_loop."""
    c = jax.lax.while_loop(lambda c: ~terminated(c[0]) & (c[1] < k),
                           lambda c: (step(nlp, P, p, c[0], o), c[1] + 1),
                           _tied((st, jnp.zeros_like(k)), st.mu))  # fmt: skip
    return _strong(c[0])


def split_step(nlp: StageNLP, P: Problem, p, st: IpmState, pre, o: IpmOptions) -> IpmState:
    """The split driver's last program: one iteration from ``pre``, the results of the
    :func:`pre_blocks` parts at ``st`` (a tuple); a point that has stopped keeps its state,
    as in the vmapped while_loop of :func:`run_steps`."""
    new = step_from_blocks(nlp, P, p, st, raw_blocks(nlp, p, st, pre), o)
    done = terminated(st)
    return _strong(jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), st, new))


class _Pre(tuple):
    """The split driver's derivative programs, called as one: ``pre(st, P)`` -> their
    results (a tuple, what :func:`split_step` takes)."""

    def __call__(self, st, P):
        return tuple(f(st, P) for f in self)


# XLA options for the tail batch's programs, by backend. They compile while the chunk's solve
# keeps the card busy, and on a GPU XLA's autotuner times candidate kernels on the card: on
# an H200 (2026-12-24, a chunk of 666) the tail's programs took 2 min 49 s to compile beside
# the solve, with "Delay kernel timed out" from the autotuner's timer, and were not ready
# for the library's second chunk, whose stragglers (90 iterations) then ran in the whole
# batch. Level 0 takes cuBLAS's default algorithms instead (the tail's batch is small).
TAIL_COMPILER_OPTIONS = {"gpu": {"xla_gpu_autotune_level": 0}}  # jax.default_backend()'s names
# Backends where the tail's XLA compiles wait for the chunk's own (lowered beside them, as
# everywhere): on a GPU the solve needs one host core, so the tail's compiles, which were not
# ready for the first solve anyway in cold H100 runs, go after the chunk's instead of
# sharing the host with them (2026-12-25: the chunk's four programs finished together at
# 46-52 s where the step alone took 17 s after its lowering). On a CPU the solve needs the
# cores itself: the tail compiles beside the chunk's, as before.
TAIL_AFTER_CHUNK = {"gpu": True}


def _compile(lowered, options=None):
    """``lowered.compile`` with XLA ``options`` (a dict, or None); if this jaxlib does not
    know one of them, the compilation without any."""
    if not options:
        return lowered.compile()
    try:
        return lowered.compile(compiler_options=options)
    except Exception as e:  # noqa: BLE001 (jaxlib's error types vary across versions)
        if "compile option" not in str(e):
            raise
        warnings.warn(f"XLA options {options} not all known to this jaxlib ({e}): compiled "
                      "without them", RuntimeWarning, stacklevel=2)  # fmt: skip
        return lowered.compile()


def _future_state(fut):
    """A background compilation's state, for the record: None (none), "ready", "compiling"
    or "failed: <error>"."""
    if fut is None:
        return None
    if not fut.done():
        return "compiling"
    e = fut.exception()
    return "ready" if e is None else f"failed: {type(e).__name__}: {e}"


@jax.jit
def _take(st, i):
    """The states of slots ``i`` (a fixed-size gather: one program per length of i)."""
    return jax.tree_util.tree_map(lambda a: a[i], st)


@jax.jit
def _put_back(full, st, i):
    """``full`` with slots ``i`` set to the states ``st`` (index ``len(full)``: dropped,
    the tail's padding; fixed shapes: one program)."""
    return jax.tree_util.tree_map(lambda a, b: a.at[i].set(b, mode="drop"), full, st)


def _tail_index(run: np.ndarray, T: int, B: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(gather, scatter) indices of the tail batch for the running slots ``run`` of a
    batch of B: padded to T with copies of the first (gathered) or with B (dropped when
    put back). int32: the programs compiled ahead (``_tail_programs``) take int32."""
    pad = T - run.size
    take = np.concatenate([run, np.repeat(run[:1], pad)]).astype(np.int32)
    back = np.concatenate([run, np.full(pad, B)]).astype(np.int32)
    return jnp.asarray(take), jnp.asarray(back)


def _bucket(i: np.ndarray) -> jnp.ndarray:
    """Indices ``i`` padded with copies of the first to a power of two in length (so that
    :func:`_take` compiles for a few lengths, not for every count of stopped points)."""
    n = 1 << int(np.ceil(np.log2(max(len(i), 1))))
    return jnp.asarray(np.concatenate([i, np.repeat(i[:1], n - len(i))]))


@jax.jit
def _refill(st, Pd, pend, Pp, src, mask):
    """Slots where ``mask`` take the pending states ``pend[src]`` and targets ``Pp[src]``
    (fixed shapes: one program)."""

    def put(a, b):
        m = mask.reshape((-1,) + (1,) * (a.ndim - 1))
        return jnp.where(m, b[src], a)

    return jax.tree_util.tree_map(put, st, pend), put(Pd, Pp)


class StreamProfile(NamedTuple):
    """Where a stream's wall time went (:meth:`IpmSolver.solve_stream`, ``last_stream``):
    per iteration of the batch, its seconds (the step, the status read, the stopped points'
    solutions, the refill) and the slots running in it (indices from 0); ``queue_empty``:
    the first iteration with no point left to start; ``tails``: (first iteration, batch)
    of each tail batch the stream went on in; ``refill_s``: of the total, the seconds
    spent making and putting in new points' initial states."""

    slots: int
    points: int
    seconds: tuple
    running: tuple
    queue_empty: int
    tails: tuple
    refill_s: float

    def phases(self) -> list[tuple[str, int, float, float]]:
        """(phase, iterations, seconds, mean running slots) of the phases that happened:
        ``full`` (points waiting to start: every slot busy), ``drain`` (none waiting,
        still in the batch of ``slots``), ``tail T`` (in the tail batch of T)."""
        n = len(self.seconds)
        t0 = self.tails[0][0] if self.tails else n
        q = min(self.queue_empty, t0)
        cuts = [("full", 0, q), ("drain", q, t0)]
        ends = [a for a, _ in self.tails[1:]] + [n] if self.tails else []
        cuts += [(f"tail {T}", a, b) for (a, T), b in zip(self.tails, ends, strict=True)]
        return [(name, b - a, float(sum(self.seconds[a:b])), float(np.mean(self.running[a:b])))
                for name, a, b in cuts if b > a]  # fmt: skip

    def summary(self) -> str:
        """One line: the phases' iterations, seconds, s an iteration and running slots."""
        parts = [f"{name} {k} it {sec:.1f} s ({sec / k:.2f} s/it, {run:.0f} running)"
                 for name, k, sec, run in self.phases()]  # fmt: skip
        return (f"stream of {self.points} points in {self.slots} slots: " + "; ".join(parts)
                + f"; refills {self.refill_s:.1f} s")  # fmt: skip


def _tail_ready(sizes, smalls, lvl: int, n_running: int) -> bool:
    """Whether the running points go on in the next tail batch, ``sizes[lvl]``: they fit
    and its programs (the future ``smalls[lvl]``) compiled."""
    return (lvl < len(sizes) and n_running <= sizes[lvl] and smalls[lvl].done()
            and smalls[lvl].exception() is None)  # fmt: skip


def _max_steps(o: IpmOptions) -> int:
    """A step bound that never binds: every point stops by ``max_iter`` + 1 iterations."""
    return o.max_iter + 2


def _to_the_end(o: IpmOptions):
    return jnp.asarray(_max_steps(o), jnp.int32)


def solve_one(nlp: StageNLP, P: Problem, z0, p, o: IpmOptions) -> IpmState:
    return run_steps(nlp, P, p, _strong(init(nlp, P, z0, p, o)), o, _to_the_end(o))


def resolve_devices(devices) -> list:
    """``None`` or ``"all"``: every local device of the default backend; an int N: the first
    N of them; a list: those devices."""
    local = jax.local_devices()
    if devices is None or devices == "all":
        return local
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices: {devices} asked for, {len(local)} available")
        return local[:devices]
    return list(devices)


class IpmSolver:
    """Batched solves of one NLP family; compiled once per (options, chunk size).

    ``split`` (None: where the NLP has ``blocks_pre``): the split driver (module docstring);
    False: the one-program driver.

    ``tail`` (split driver, one device): once at most that many points of a chunk are still
    running, they go on in a batch of that size (gathered, solved, scattered back), so the
    last slow points of a chunk no longer pay for the whole chunk's width at every
    iteration. The small batch's programs compile in a background thread during the
    chunk's compilation and solve (traced as soon as the chunk's programs are lowered,
    while XLA compiles those; or read from the persistent cache); until they are ready the
    chunk goes on at full width (if their compilation fails, to its end). The points are
    independent, so the compaction changes no iterate beyond the rounding of another batch
    width. A tuple of decreasing sizes: a tail of the tail (once at most the next size are
    running, they go on in a batch of that size, and so on: a chunk's last straggler runs
    its extra iterations in a batch of a few points). None: ``tail_sizes`` (on accelerators,
    chunks of 32 or more); 0 or (): off.

    ``devices`` (None: one device, the default one; ``"all"``, N or a list): with more than
    one, a chunk's batch axis is split over them (``jax.shard_map`` over a one-axis Mesh);
    every device runs its own share's while_loop to its own end, with no communication, and
    chunks are padded to a multiple of the device count. A point's answer does not depend on
    the batch it is solved in, so the result equals the one-device run's.

    ``compiler_options`` (split driver; the one-program driver's solve is a jit call, which
    takes none): XLA options for its programs' compilation (a dict of XLA debug options,
    e.g. ``{"xla_gpu_force_compilation_parallelism": 4}``; one this jaxlib does not know:
    compiled without any, with a RuntimeWarning, :func:`_compile`); the tail's add
    ``TAIL_COMPILER_OPTIONS``."""

    def __init__(self, nlp: StageNLP, p_example=None, options: IpmOptions = IpmOptions(),
                 devices=None, split: bool | None = None, tail: int | None = None,
                 compiler_options: dict | None = None):  # fmt: skip
        self.nlp, self.options = nlp, options
        if compiler_options is not None and not isinstance(compiler_options, dict):
            raise ValueError(f"IpmSolver: compiler_options must be a dict: {compiler_options!r}")
        self.compiler_options = dict(compiler_options or {})
        self.P, self.cl, self.cu = problem_data(nlp)
        self.devices = None if devices is None else resolve_devices(devices)
        can = nlp.blocks_fn is not None and bool(nlp.blocks_pre)
        if split and not can:
            raise ValueError("IpmSolver: split=True needs an NLP with blocks_fn and blocks_pre")
        self.split = can if split is None else bool(split)
        sizes = (tail,) if isinstance(tail, int) and not isinstance(tail, bool) else tail
        if tail is not None and not (
            isinstance(sizes, tuple)
            and all(isinstance(t, int) and not isinstance(t, bool) and t >= 0 for t in sizes)
            and all(a > b for a, b in zip(sizes, sizes[1:], strict=False))
        ):  # fmt: skip
            raise ValueError("IpmSolver: tail must be None, an int >= 0 or a tuple of "
                             f"decreasing ints >= 0, got {tail!r}")  # fmt: skip
        self.tail = None if tail is None else tuple(t for t in sizes if t > 0)
        self._fns = {}
        self.last_tails = []  # (iteration, points, batch) of the last solve's compactions
        # the tail batch's programs at the end of the last solve: None (no tail), "ready",
        # "compiling" (not ready in time: no compaction) or "failed: <error>"
        self.last_tail_programs = None
        self.last_stream = None  # StreamProfile of the last solve_stream (split driver)

    @property
    def last_tail(self):
        """(iteration, points) of the last solve's first compaction, or None."""
        return self.last_tails[0][:2] if self.last_tails else None

    @property
    def n_devices(self) -> int:
        return 1 if self.devices is None else len(self.devices)

    def _batched(self, one, shared: int = 0, batched: int = 2):
        """jit(vmap(one)) over its first ``batched`` arguments (the last ``shared``: the
        same for the whole batch), split over the devices if several."""
        axes = (0,) * batched + (None,) * shared
        fn = jax.vmap(one, in_axes=axes)
        if self.n_devices == 1:
            return jax.jit(fn)
        from jax.sharding import Mesh, NamedSharding
        from jax.sharding import PartitionSpec as Spec

        mesh = Mesh(np.array(self.devices), ("batch",))
        specs = tuple(Spec("batch") if a == 0 else Spec() for a in axes)
        fn = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=Spec("batch"),
                           check_vma=False)  # fmt: skip
        # explicit shardings: the split driver calls the programs compiled ahead of time
        return jax.jit(fn, in_shardings=tuple(NamedSharding(mesh, s) for s in specs),
                       out_shardings=NamedSharding(mesh, Spec("batch")))  # fmt: skip

    def _split_programs(self, o: IpmOptions, Z0, P, lowered=None, compiler_options=None,
                        gate=None):  # fmt: skip
        """The split driver's programs for these shapes, compiled ahead of time, and the
        seconds their compilation took (the first time): ``start(Z0, P)``, one program
        per part of ``StageNLP.blocks_pre`` (:func:`pre_blocks`; the gait NLP's: the node
        derivatives, most of the code, and the boundary's), called together as
        ``pre(states, P)``, and ``step(states, pre, P)`` (:func:`split_step`). Each is
        compiled in a thread of its own as soon as it is lowered: XLA compiles one program
        on one core, so they compile side by side (and beside the next one's tracing),
        where the one-program driver compiles all of the code on one core. ``lowered``
        (a callable, if given): called once every program is lowered, while they compile
        (the host's Python is idle then: the tail batch's tracing goes there).
        ``compiler_options``: XLA options for these compilations (:func:`_compile`; None:
        the solver's). ``gate`` (a ``threading.Event``, or None): every program lowered
        first, their XLA compilations started once it is set (the tail batch's: once the
        chunk's own programs are compiled, whose compilations they would otherwise share the
        host's cores with; the tail is needed ~20 iterations into a solve). A call that
        compiles sets the event ``self._fns[(o, "compiled", shapes)]`` when done."""
        key = (o, "split", Z0.shape, P.shape)
        if key in self._fns:
            return self._fns[key]
        compiled = self._compiled_event(o, Z0.shape, P.shape)
        try:
            return self._split_compile(o, Z0, P, key, lowered, compiler_options, gate)
        finally:
            compiled.set()  # also on a failure: nothing waits for a compile that ended

    def _compiled_event(self, o: IpmOptions, z_shape, p_shape):
        """The event set once the split programs for these shapes are compiled (or their
        compile failed): made on first ask, by their compile or by the tail before."""
        import threading

        return self._fns.setdefault((o, "compiled", z_shape, p_shape), threading.Event())

    def _split_compile(self, o, Z0, P, key, lowered, compiler_options, gate):
        """:meth:`_split_programs`' work (its arguments)."""
        from concurrent.futures import ThreadPoolExecutor

        nlp, Pd = self.nlp, self.P
        start = self._batched(lambda z0, p: _strong(init(nlp, Pd, z0, p, o)))
        pres = [self._batched(lambda st, p, i=i: pre_blocks(nlp, p, st, i))
                for i in range(len(nlp.blocks_pre))]  # fmt: skip
        stp = self._batched(lambda st, pr, p: split_step(nlp, Pd, p, st, pr, o), batched=3)
        t0 = time.perf_counter()
        done = {}

        def compile_(name, lo):  # in a thread: XLA's compile releases the GIL
            out = _compile(lo, self.compiler_options if compiler_options is None
                           else compiler_options)  # fmt: skip
            done[name] = time.perf_counter() - t0
            return out

        names = [f"pre{i}" for i in range(len(pres))]
        with ThreadPoolExecutor(len(pres) + 2) as ex:
            held = []  # (name, lowered) waiting for the gate

            def submit(name, lo):
                if gate is None:
                    return ex.submit(compile_, name, lo)
                held.append((name, lo))
                return None

            lo_start = start.lower(Z0, P)
            st = lo_start.out_info
            jobs = [submit("start", lo_start)]
            infos = []
            for name, f in zip(names, pres, strict=True):
                lo = f.lower(st, P)
                infos.append(lo.out_info)
                jobs.append(submit(name, lo))
            lo_step = stp.lower(st, tuple(infos), P)
            jobs.append(submit("step", lo_step))
            t_lower = time.perf_counter() - t0
            if lowered is not None:
                lowered()
            t_gate = time.perf_counter()
            if gate is not None:
                gate.wait()
                jobs = [ex.submit(compile_, name, lo) for name, lo in held]
            t_gate = time.perf_counter() - t_gate
            res = [j.result() for j in jobs]
        out = (res[0], _Pre(res[1:-1]), res[-1])
        times = {"lower_s": t_lower, "compile_s": time.perf_counter() - t0,
                 **({"gate_wait_s": t_gate} if gate is not None else {}),
                 **{f"{k}_done_s": v for k, v in done.items()}}  # fmt: skip
        self._fns[key] = (out, times)
        return out, times

    def _segment_fns(self, o: IpmOptions):
        """The two compiled programs of a solve: ``start(Z0, P)`` (the initial states) and
        ``run(states, P, k)``, at most k more iterations of each point (k traced: one
        program for a whole solve and for segments of any length)."""
        key = (o, "segment")
        if key not in self._fns:
            nlp, P = self.nlp, self.P
            run = lambda st, p, k: run_steps(nlp, P, p, st, o, k)  # noqa: E731
            start = lambda z0, p: _strong(init(nlp, P, z0, p, o))  # noqa: E731
            self._fns[key] = (self._batched(start), self._batched(run, shared=1))
        return self._fns[key]

    def solve_states(
        self, Z0, P, options: IpmOptions | None = None, progress=None, segment: int = 10
    ) -> IpmState:
        """The final states of a batch. With ``progress`` (a callable), the while_loop runs
        ``segment`` iterations at a time and ``progress(state)`` is called after each
        segment with the batch's state (host arrays); the iterates are the same, and so is
        the compiled program."""
        o = options or self.options
        Z0, P = jnp.asarray(Z0), jnp.asarray(P)
        if self.split:
            return self._solve_split(Z0, P, o, progress, segment)
        start, run = self._segment_fns(o)
        st = start(Z0, P)
        if progress is None:
            return run(st, P, _to_the_end(o))
        k = jnp.asarray(int(segment), jnp.int32)
        while True:
            st = run(st, P, k)
            host = jax.tree_util.tree_map(np.asarray, st)
            progress(host)
            if not (host.status == RUNNING).any():
                return st

    def _solve_split(self, Z0, P, o: IpmOptions, progress, segment: int) -> IpmState:
        """The split driver: the iteration loop on the host, one (pre, step) pair of calls
        an iteration, the batch's statuses read after each (a few bytes: the device stays
        busy with the next dispatch); stopped points are carried unchanged, as in the
        while_loop, so the iterates are those of the one-program driver."""
        sizes, tail = self._tail_starter(o, Z0, P)
        start, pre, stp = self._split_programs(o, Z0, P, lowered=tail)[0]
        self.last_tails = []
        smalls = tail() if sizes else []
        st = start(Z0, P)
        k, width = Z0.shape[0], Z0.shape[0]  # the running points' count bound; the batch's
        outer = []  # (state, scatter indices, put_back) of each batch a tail left

        def whole(st):  # the batch state, the tails' points (if any) put back
            for full, back, put_back in reversed(outer):
                st = put_back(full, st, back)
            return st

        for it in range(1, _max_steps(o) + 1):
            st = stp(st, pre(st, P), P)
            run = np.flatnonzero(np.asarray(st.status)[:k] == RUNNING)
            if progress is not None and (it % segment == 0 or not run.size):
                progress(jax.tree_util.tree_map(np.asarray, whole(st)))
            if not run.size:
                break
            lvl = len(outer)
            if _tail_ready(sizes, smalls, lvl, run.size):
                # the tail: the running points, padded with copies of the first, go on alone
                (_, pre, stp), _, (take, put_back) = smalls[lvl].result()
                idx, back = _tail_index(run, sizes[lvl], width)
                outer.append((st, back, put_back))
                self.last_tails.append((it, run.size, sizes[lvl]))
                st, P = take((st, P), idx)
                k, width = run.size, sizes[lvl]
        self.last_tail_programs = _future_state(smalls[0] if smalls else None)
        return whole(st)

    def program_memory(self) -> dict:
        """The split driver's compiled programs' buffers, from XLA's memory analysis (no
        run needed): ``{"<batch>/<program>": {"argument", "output", "alias", "temp",
        "code"} in bytes}`` for every batch compiled so far (the tail batch's once its
        background compilation is done; of two option sets at one batch, the later).
        On a device the live set of an
        iteration is about the states (``start``'s output) plus the derivative blocks
        (``pre*``'s outputs) plus the largest program's temporaries; the allocator's peak
        may add fragmentation and library workspaces."""
        out = {}
        for name, c in self.compiled_programs():
            try:
                m = c.memory_analysis()
            except Exception:  # noqa: BLE001 - not every backend has one
                m = None
            if m is None:
                continue
            out[name] = {
                "argument": int(m.argument_size_in_bytes),
                "output": int(m.output_size_in_bytes),
                "alias": int(m.alias_size_in_bytes),
                "temp": int(m.temp_size_in_bytes),
                "code": int(m.generated_code_size_in_bytes),
            }
        return out

    def compiled_programs(self):
        """``("<batch>/<program>", compiled)`` for every split-driver program compiled so
        far (the tail batch's once its background compilation is done; of two option sets
        at one batch, both, the later last)."""
        for key, v in list(self._fns.items()):  # the tail's are stored as "split" too
            if len(key) < 4 or key[1] != "split":
                continue
            (start, pre, step), _ = v
            yield f"{key[2][0]}/start", start
            yield from ((f"{key[2][0]}/pre{i}", f) for i, f in enumerate(pre))
            yield f"{key[2][0]}/step", step

    def tail_size(self, B: int) -> int:
        """The (first) tail batch for chunks of ``B`` (0: no compaction): see
        :meth:`tail_sizes`."""
        sizes = self.tail_sizes(B)
        return sizes[0] if sizes else 0

    def tail_sizes(self, B: int) -> tuple:
        """The tail batches for chunks of ``B``, largest first (empty: no compaction):
        ``tail``'s sizes smaller than B if set, else on an accelerator with one device and
        B >= 32 the power of two nearest B / 4 (in log2): 32 for Digit's grid of 121, the
        fastest of 16 / 32 / 64 on an H200 (2026-12-25, benchmarks/README.md), 128 for the
        library's 666 slots; then, where it is 8 or more, an eighth of that (16 for the
        666: the library's stragglers, 48-97 iterations against a median of 21, ran their
        extra iterations in the batch of 128)."""
        if not self.split or self.n_devices > 1:
            return ()
        if self.tail is not None:
            return tuple(t for t in self.tail if t < B)
        if jax.default_backend() == "cpu" or B < 32:
            return ()
        T = 1 << int(np.round(np.log2(B / 4)))
        return (T, T // 8) if T // 8 >= 8 else (T,)

    def _tail_starter(self, o: IpmOptions, Z0, P):
        """(the tail sizes, a callable that starts their programs and returns their
        futures, a list, or None when there is no tail) for a chunk of these shapes: each
        size's programs with the movers from the batch before it (the chunk's, then the
        previous tail's), its XLA compiles after that batch's where ``TAIL_AFTER_CHUNK``."""
        sizes = self.tail_sizes(Z0.shape[0])
        widths = (Z0.shape[0], *sizes)

        def start():
            return [self._tail_programs(o, Z0[:T], P[:T], W)
                    for T, W in zip(sizes, widths, strict=False)]  # fmt: skip

        return sizes, (start if sizes else None)

    def _tail_programs(self, o: IpmOptions, Z0, P, B: int):
        """A future of the tail batch's programs, compiled in a background thread of their
        own: ``((start, pre, step), times, (take, put_back))``, the split programs
        (``_split_programs``) and the two that move states between a batch of B and the
        tail (:func:`_take` of the states and targets, :func:`_put_back`), compiled ahead
        there (their seconds as ``movers_s`` in the times): jax's eager gathers, one small
        program compiled per state field and per count of running points, took ~2 s in
        the solve that first compacted its tail (Digit 11 x 11, H100)."""
        key = (o, "tail", Z0.shape, P.shape, B)  # B: the movers' shapes
        if key not in self._fns:
            import threading
            from concurrent.futures import Future

            fut = Future()
            opts = {**self.compiler_options, **TAIL_COMPILER_OPTIONS.get(jax.default_backend(), {})}

            # the batch before's own compile (the chunk's, or the tail before this one's),
            # if under way: this tail's XLA compiles wait for it
            gate = (self._fns.get((o, "compiled", (B, *Z0.shape[1:]), (B, *P.shape[1:])))
                    if TAIL_AFTER_CHUNK.get(jax.default_backend(), False) else None)  # fmt: skip
            # this batch's event, made now: the next tail's gate (set when its compile ends)
            self._compiled_event(o, Z0.shape, P.shape)

            def work():  # daemon: exit waits only for XLA compiles already under way
                try:
                    progs, times = self._split_programs(o, Z0, P, compiler_options=opts,
                                                        gate=gate)  # fmt: skip
                    t0 = time.perf_counter()
                    st = progs[2].out_info  # the tail's states, as its step returns them
                    idx = jnp.zeros(Z0.shape[0], jnp.int32)
                    big = jax.tree_util.tree_map(
                        lambda a: jax.ShapeDtypeStruct((B, *a.shape[1:]), a.dtype), (st, P)
                    )
                    take = _take.lower(big, idx).compile()
                    put_back = _put_back.lower(big[0], st, idx).compile()
                    times = {**times, "movers_s": time.perf_counter() - t0}
                    fut.set_result((progs, times, (take, put_back)))
                except BaseException as e:  # noqa: BLE001 (given to whoever waits)
                    fut.set_exception(e)

            threading.Thread(target=work, name="ipm-tail", daemon=True).start()
            self._fns[key] = fut
        return self._fns[key]

    def compile(self, Z0, P, options: IpmOptions | None = None, wait_tail: bool = False,
                on_lowered=None) -> dict:  # fmt: skip
        """Compile the solver for a chunk of this shape ahead of time; returns the seconds
        spent: ``lower_s`` (tracing and lowering), ``compile_s`` (lowering included). The
        tail batch's programs (``tail_size``) start compiling in the background;
        ``wait_tail``: wait for them too (their times under ``tail``). ``on_lowered`` (a
        callable): called once the chunk's programs are lowered, while XLA compiles them."""
        o = options or self.options
        Z0, P = jnp.asarray(Z0), jnp.asarray(P)
        if self.split:
            sizes, tail = self._tail_starter(o, Z0, P)

            def lowered():
                if tail:
                    tail()
                if on_lowered:
                    on_lowered()

            times = dict(self._split_programs(o, Z0, P, lowered=lowered)[1])
            if sizes:  # started once the chunk's programs were lowered; waited for if asked
                smalls = tail()
                if wait_tail:
                    times["tails"] = [{"batch": T, **f.result()[1]}
                                      for T, f in zip(sizes, smalls, strict=True)]  # fmt: skip
                    times["tail"] = times["tails"][0]
            return times
        start, run = self._segment_fns(o)
        t0 = time.perf_counter()
        lo_start = start.lower(Z0, P)
        lo_run = run.lower(lo_start.out_info, P, jnp.asarray(0, jnp.int32))
        t_lower = time.perf_counter() - t0
        if on_lowered:
            on_lowered()
        lo_start.compile()  # no compiler_options: the solve's jit must find these programs
        lo_run.compile()  # jit's cache is not AOT's: the solve reads the persistent cache
        return {"lower_s": t_lower, "compile_s": time.perf_counter() - t0}

    def chunk_size(self, chunk: int) -> int:
        """The batch :meth:`solve_batch` compiles for chunks of ``chunk`` points: rounded up
        to a multiple of the devices."""
        return -(-chunk // self.n_devices) * self.n_devices

    def compile_in_thread(self, Z0, P, options: IpmOptions | None = None):
        """:meth:`compile` in a thread of its own, so that the caller's work (a chunk's
        initial guesses) goes on meanwhile; the programs need Z0's and P's shapes only.
        Returns a callable that waits for it and returns its times (or raises what it
        raised); its ``lowered`` (a ``threading.Event``) is set once the programs are
        lowered (or the compilation failed). Python work beside the tracing shares the GIL
        with it and lengthens the cold path (Digit: 37 s of lowering alone, 55 s beside the
        generic guesses, 2-core CPU); after ``lowered.wait()`` it runs beside XLA's compile,
        which holds no GIL. ``before_guesses()``: that wait where XLA compiles for an
        accelerator (the host's cores are free for the guesses then); on the CPU backend
        none (XLA's compile threads take the same cores, and overlapping the guesses with
        the tracing keeps them busy)."""
        import threading

        out, lowered = [], threading.Event()

        def work():
            try:
                out.append(self.compile(Z0, P, options, on_lowered=lowered.set))
            except BaseException as e:  # noqa: BLE001 (raised by whoever waits)
                out.append(e)
            finally:
                lowered.set()

        thread = threading.Thread(target=work, name="ipm-compile", daemon=True)
        thread.start()

        def wait() -> dict:
            thread.join()
            if isinstance(out[0], BaseException):
                raise out[0]
            return out[0]

        wait.lowered = lowered
        wait.before_guesses = (lambda: None) if jax.default_backend() == "cpu" else lowered.wait
        return wait

    def solve_batch(self, Z0, P, options: IpmOptions | None = None, chunk: int | None = None,
                    progress=None, segment: int = 10):  # fmt: skip
        """Solve every (z0, p) pair; returns a list of :class:`Solution` (solve_time is the
        chunk's wall time divided by its size). ``progress``, ``segment``: see
        :meth:`solve_states`."""
        Z0, P = np.asarray(Z0, float), np.asarray(P, float)
        B = Z0.shape[0]
        chunk = self.chunk_size(chunk or B)
        out = []
        for i in range(0, B, chunk):
            z, p = Z0[i : i + chunk], P[i : i + chunk]
            nb = z.shape[0]
            if nb < chunk:  # pad to the compiled size; padded results are dropped
                z = np.concatenate([z, np.repeat(z[-1:], chunk - nb, 0)])
                p = np.concatenate([p, np.repeat(p[-1:], chunk - nb, 0)])
            t0 = time.perf_counter()
            st = jax.block_until_ready(self.solve_states(z, p, options, progress, segment))
            dt = (time.perf_counter() - t0) / nb
            out += self.solutions(st, dt)[:nb]
        return out

    def solve_stream(self, Z0, P, options: IpmOptions | None = None, batch: int | None = None,
                     on_done=None) -> list[Solution]:  # fmt: skip
        """Solve every (z0, p) pair in one batch of ``batch`` slots kept full: when a point
        stops, its slot takes the next point (its initial state from the batch's ``start``
        program, made ``batch`` points at a time ahead of need), so no slot waits for a
        chunk's slowest point (continuous batching); once no point is left to start, the
        tail compaction as in :meth:`solve_states`. A point's iterates are those of any
        other batch (each point's arithmetic is its own). The split driver's programs for
        ``batch`` points are the chunk's of :meth:`solve_batch` (the same compiled
        programs). ``on_done(i, solution)`` is called as point i stops. Returns the
        solutions in the points' order; a solution's solve_time is its slot's wall time
        from the point's start to its stop over the batch's slots (its share of the batch:
        they sum to about the stream's wall time). Where the split driver is off or there
        are several devices: :meth:`solve_batch` a batch at a time."""
        Z0, P = np.asarray(Z0, float), np.asarray(P, float)
        N, o = Z0.shape[0], options or self.options
        self.last_stream = None
        if N == 0:
            return []
        B = self.chunk_size(batch or N)
        if (
            not self.split
            or self.n_devices > 1
            or (o.inertia == "inertia" and jax.default_backend() == "cpu")  # see solve_states
        ):
            sols = []  # chunk after chunk, each reported as it ends
            for i in range(0, N, B):
                sols += self.solve_batch(Z0[i : i + B], P[i : i + B], o, chunk=B)
                for j in range(i, len(sols)):
                    if on_done is not None:
                        on_done(j, sols[j])
            return sols

        def batch_of(first):  # points first .. first + B - 1, past the end copies of the last
            i = np.minimum(np.arange(first, first + B), N - 1)
            return jnp.asarray(Z0[i]), jnp.asarray(P[i])

        Zb, Pd = batch_of(0)
        sizes, tail = self._tail_starter(o, Zb, Pd)
        start, pre, stp = self._split_programs(o, Zb, Pd, lowered=tail)[0]
        smalls = tail() if sizes else []
        self.last_tails = []

        def starts(first):  # the initial states and targets of a batch of points
            Zp, Pp = batch_of(first)
            return start(Zp, Pp), Pp

        slot = np.where(np.arange(B) < N, np.arange(B), N)  # each slot's point; N: none
        since = np.full(B, time.perf_counter())  # when each slot's point started
        st, nxt = start(Zb, Pd), min(B, N)  # nxt: the next point to start
        pend, Ppend, pend_first = None, None, 0  # a batch of initial states made ahead
        out: list[Solution | None] = [None] * N
        it, width = 0, B  # the batch's width: B, then each tail's
        secs, running, refill_s, q_empty = [], [], 0.0, None
        t_it = time.perf_counter()
        while True:
            it += 1
            running.append(int(np.sum(slot < N)))
            if q_empty is None and nxt >= N:
                q_empty = it - 1
            st = stp(st, pre(st, Pd), Pd)
            status = np.asarray(st.status)
            now = time.perf_counter()
            stopped = np.flatnonzero((slot < N) & (status != RUNNING))
            if stopped.size:
                got = self.solutions(_take(st, _bucket(stopped)))
                for j, b in enumerate(stopped):
                    got[j] = got[j]._replace(solve_time=(now - since[b]) / B)
                    out[slot[b]] = got[j]
                    if on_done is not None:
                        on_done(int(slot[b]), got[j])
                slot[stopped] = N
            free = np.flatnonzero(slot >= N)
            if width == B and nxt < N and free.size:  # the free slots take the next points
                t_r = time.perf_counter()
                src, mask = np.zeros(B, np.int32), np.zeros(B, bool)
                for b in free[: N - nxt]:
                    if pend is None or nxt >= pend_first + B:
                        if mask.any():  # the pending batch used up: put its points in first
                            st, Pd = _refill(st, Pd, pend, Ppend, src, mask)
                            mask[:] = False
                        (pend, Ppend), pend_first = starts(nxt), nxt
                    src[b], mask[b], slot[b], since[b] = nxt - pend_first, True, nxt, now
                    nxt += 1
                st, Pd = _refill(st, Pd, pend, Ppend, src, mask)
                refill_s += time.perf_counter() - t_r
            now = time.perf_counter()
            secs.append(now - t_it)
            t_it = now
            run = np.flatnonzero(slot < N)
            if not run.size and nxt >= N:
                break
            if it > _max_steps(o) * (N // B + 2):  # cannot happen: every point stops in time
                raise RuntimeError("IpmSolver.solve_stream: points still running")
            lvl = len(self.last_tails)
            if nxt >= N and _tail_ready(sizes, smalls, lvl, run.size):
                # the tail (see _solve_split): the running points go on in a batch of T
                T = sizes[lvl]
                (_, pre, stp), _, (take, _) = smalls[lvl].result()
                self.last_tails.append((it, run.size, T))
                st, Pd = take((st, Pd), _tail_index(run, T, width)[0])
                slot = np.concatenate([slot[run], np.full(T - run.size, N)])
                since = np.concatenate([since[run], np.full(T - run.size, since[run[0]])])
                width = T
        self.last_tail_programs = _future_state(smalls[0] if smalls else None)
        tails = tuple((i, T) for i, _, T in self.last_tails)
        self.last_stream = StreamProfile(B, N, tuple(secs), tuple(running), q_empty, tails,
                                         refill_s)  # fmt: skip
        return out

    def solve(self, z0, p, options: IpmOptions | None = None) -> Solution:
        return self.solve_batch(np.asarray(z0)[None], np.asarray(p)[None], options)[0]

    def solutions(self, st: IpmState, dt: float = float("nan")) -> list[Solution]:
        st = jax.tree_util.tree_map(np.asarray, st)
        zl, zu = np.asarray(self.P.zl), np.asarray(self.P.zu)
        out = []
        for b in range(st.z.shape[0]):
            sr = st.sr[b]
            c = np.where(sr > 0, st.c[b] / np.where(sr > 0, sr, 1.0), 0.0)
            cl = np.where(np.asarray(self.P.free), -np.inf, self.cl)
            cu = np.where(np.asarray(self.P.free), np.inf, self.cu)
            status = Status(int(st.status[b])) if st.status[b] >= 0 else Status.FAILED
            out.append(Solution(
                z=st.z[b], y=st.y[b] * sr / st.sf[b], status=status, message=_MESSAGES[status],
                iterations=int(st.it[b]), objective=float(st.f[b] / st.sf[b]),
                max_violation=max_violation(c, cl, cu, st.z[b], zl, zu), solve_time=dt,
            ))  # fmt: skip
        return out


_MESSAGES = {
    Status.CONVERGED: "optimal solution found",
    Status.ACCEPTABLE: "solved to acceptable level",
    Status.INFEASIBLE: "converged to a point of local infeasibility (line search failures)",
    Status.MAX_ITERATIONS: "maximum number of iterations exceeded",
    Status.NON_FINITE: "a NaN or Inf appeared in the problem functions",
    Status.FAILED: "search direction or line search failed",
}
