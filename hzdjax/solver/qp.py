"""A dense convex QP solver in pure JAX: primal-dual interior point with Mehrotra's
predictor-corrector, jit- and vmap-able, float64 by default (the inputs' dtype).

Problem::

    minimize 1/2 x'Hx + g'x   s.t.   A x = b,   l <= C x <= u

H (n, n) symmetric positive semidefinite; a side of a row of C that is +-inf is absent
(one-sided rows, or free rows); A may have zero rows and C zero rows. Rows with l == u
belong in A (an inequality pair with an empty interior slows an interior point down).

Notation (per finite side of a row of C; infinite sides are masked out, with s = 1, z = 0):
  upper side:  C x + s_u = u,  s_u >= 0, multiplier z_u >= 0
  lower side:  C x - s_l = l,  s_l >= 0, multiplier z_l >= 0
  stationarity: H x + g + A'y + C'(z_u - z_l) = 0;  complementarity s_u z_u = s_l z_l = 0;
  the multiplier of a row of C reported is z = z_u - z_l (> 0 at the upper bound).

Stages: Ruiz equilibration (variables, rows and the cost scaled); then, by default, the
null-space method removes the equalities: A' = [Q1 Q2] [R; 0] (Householder QR), every x with
A x = b is x = x_p + Q2 v with x_p = Q1 R'^-1 b, and the iterations run on v (n - p unknowns,
inequalities only); y is recovered from R y = -Q1'(H x + g + C'z). This needs A of full row
rank: with redundant rows R is singular, y is undefined and the run ends non_finite or
max_iterations (measured on a duplicated row); ``equalities="kkt"`` keeps the rows in the
KKT system instead, which tolerates them (and is ~5x slower on the WBC's QP). Every residual,
tolerance test and returned value is in the original units.

Each Newton step eliminates the slacks and the inequality multipliers (W = z / s) and solves
the reduced KKT system (without the A rows after the null-space stage)::

    [ H + C'(W_u + W_l)C + rho I    A'       ] [dx]   [r1]
    [ A                             -delta I ] [dy] = [r2]

by one LU factorisation with partial pivoting (shared by the predictor, the corrector and
the refinement; see :func:`factor` for why not Cholesky), followed by iterative refinement
against the unregularised matrix (rho = delta = 0).

Termination (checked before each step, on the unscaled iterate):
  converged    eq <= tol (1 + max(|Ax|, |b|)), ineq <= tol (1 + max(|Cx|, |l|, |u|)),
               dual <= tol (1 + max(|Hx|, |g|, |A'y|, |C'z|)), compl <= tol (1 + |f(x)|)
               (infinity norms; finite bounds only);
  infeasible   a Farkas certificate in the normalised multipliers: |A'y + C'z| <= eps and
               b'y + u'z_u - l'z_l <= -eps (eps = infeasible_tol), i.e. no x satisfies the
               constraints;
  failed       unbounded below: a certificate of dual infeasibility in the direction d of a
               diverging x (H d = 0, A d = 0, C d in the rows' recession cone, g'd < 0);
  non_finite   a NaN or Inf in the data or an iterate (the last finite iterate is kept,
               reported acceptable instead when it meets ``acceptable_tol``);
  max_iterations / acceptable  the budget ran out: acceptable when the last iterate meets
               ``acceptable_tol``.
The residuals are always reported, whatever the status.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from hzdjax.errors import ConfigError
from hzdjax.solver.results import Status

RUNNING = -1
SCALE_MIN, SCALE_MAX = 1e-4, 1e4  # clip of the Ruiz factors (as OSQP)


@dataclasses.dataclass(frozen=True)
class QPOptions:
    """Settings (static: they shape the compiled program)."""

    max_iter: int = 50
    tol: float = 1e-8  # relative KKT tolerance (see the module notes)
    acceptable_tol: float = 1e-5  # status ACCEPTABLE when the budget ends below this
    infeasible_tol: float = 1e-8  # Farkas certificate tolerance
    reg_primal: float = 1e-10  # rho (scaled problem, entries O(1))
    reg_dual: float = 1e-10  # delta
    refine: int = 3  # iterative refinement steps per solve
    scaling_iters: int = 10  # Ruiz equilibration sweeps (0: no scaling)
    equalities: str = "nullspace"  # "nullspace" (eliminate A x = b) or "kkt" (keep the rows)
    step_fraction: float = 0.99  # fraction to the boundary

    def __post_init__(self):
        if self.equalities not in ("nullspace", "kkt"):
            raise ConfigError(
                None,
                "QPOptions.equalities",
                f"expected 'nullspace' or 'kkt', got {self.equalities!r}",
            )
        if self.max_iter < 0 or self.tol <= 0 or self.refine < 0 or self.scaling_iters < 0:
            raise ConfigError(
                None, "QPOptions", "max_iter, refine, scaling_iters must be >= 0 and tol > 0"
            )


class QPResiduals(NamedTuple):
    """Infinity norms in the problem's units (finite sides only)."""

    eq: jnp.ndarray  # |A x - b|
    ineq: jnp.ndarray  # max(l - C x, C x - u, 0)
    dual: jnp.ndarray  # |H x + g + A'y + C'z|
    compl: jnp.ndarray  # max |(u - C x) z_u|, |(C x - l) z_l|


class QPSolution(NamedTuple):
    x: jnp.ndarray  # (n,) primal solution
    y: jnp.ndarray  # (p,) multipliers of A x = b
    z: jnp.ndarray  # (m,) multipliers of l <= C x <= u: z_u - z_l
    objective: jnp.ndarray  # () 1/2 x'Hx + g'x
    iterations: jnp.ndarray  # () int, Newton steps taken
    status: jnp.ndarray  # () int, a Status value
    residuals: QPResiduals


class QPData(NamedTuple):
    """The problem the iterations see (scaled, perhaps reduced to the null space of A)."""

    H: jnp.ndarray
    g: jnp.ndarray
    A: jnp.ndarray
    b: jnp.ndarray
    C: jnp.ndarray
    l: jnp.ndarray  # -inf replaced by 0 where absent (masks say which sides exist)
    u: jnp.ndarray
    has_l: jnp.ndarray  # (m,) bool
    has_u: jnp.ndarray


class Scaling(NamedTuple):
    """x = D x_s; rows of A scaled by Ea, of C by Ec, the cost by c."""

    D: jnp.ndarray  # (n,)
    Ea: jnp.ndarray  # (p,)
    Ec: jnp.ndarray  # (m,)
    c: jnp.ndarray  # ()


class NullSpace(NamedTuple):
    """x_s = xp + Z v; y_s from R y = -Q1'(stationarity without A'y)."""

    xp: jnp.ndarray  # (n,)
    Z: jnp.ndarray  # (n, n - p)
    Q1: jnp.ndarray  # (n, p)
    R: jnp.ndarray  # (p, p) upper triangular


class QPState(NamedTuple):
    x: jnp.ndarray
    y: jnp.ndarray
    zl: jnp.ndarray
    zu: jnp.ndarray
    sl: jnp.ndarray
    su: jnp.ndarray
    it: jnp.ndarray
    status: jnp.ndarray
    res: QPResiduals


# ---- scaling -----------------------------------------------------------------------------
def _amax(X, axis):
    return jnp.abs(X).max(axis=axis, initial=0.0)


def _inv_sqrt(v):
    v = jnp.where(v > 0, v, 1.0)  # an empty row or column keeps its scale
    return jnp.clip(1.0 / jnp.sqrt(v), SCALE_MIN, SCALE_MAX)


def equilibrate(H, g, A, b, C, l, u, iters: int) -> tuple[QPData, Scaling]:
    """Ruiz equilibration of the KKT matrix [[H, A', C'], [A, 0, 0], [C, 0, 0]] (each
    sweep divides every row and column by the square root of its largest entry), then a
    cost scale c = 1 / max(mean column max of H, |g|) (OSQP's choice)."""
    n, p, m = H.shape[0], A.shape[0], C.shape[0]
    one = lambda k: jnp.ones(k, H.dtype)

    def sweep(_, sc):
        D, Ea, Ec = sc
        Hs, As, Cs = D[:, None] * H * D, Ea[:, None] * A * D, Ec[:, None] * C * D
        col = jnp.maximum(jnp.maximum(_amax(Hs, 0), _amax(As, 0)), _amax(Cs, 0))
        return D * _inv_sqrt(col), Ea * _inv_sqrt(_amax(As, 1)), Ec * _inv_sqrt(_amax(Cs, 1))

    D, Ea, Ec = jax.lax.fori_loop(0, iters, sweep, (one(n), one(p), one(m)))
    Hs, gs = D[:, None] * H * D, D * g
    cost = jnp.maximum(_amax(Hs, 0).mean() if n else 0.0, _amax(gs, 0))
    c = jnp.clip(1.0 / jnp.where(cost > 0, cost, 1.0), SCALE_MIN, SCALE_MAX)
    has_l, has_u = jnp.isfinite(l), jnp.isfinite(u)
    P = QPData(
        H=c * Hs, g=c * gs, A=Ea[:, None] * A * D, b=Ea * b, C=Ec[:, None] * C * D,
        l=jnp.where(has_l, Ec * l, 0.0), u=jnp.where(has_u, Ec * u, 0.0), has_l=has_l,
        has_u=has_u,
    )  # fmt: skip
    return P, Scaling(D, Ea, Ec, c)


def eliminate(P: QPData) -> tuple[QPData, NullSpace]:
    """The problem in v, x = xp + Z v (see the module notes), with no equality rows."""
    n, p = P.H.shape[0], P.A.shape[0]
    Q, R = jnp.linalg.qr(P.A.T, mode="complete")
    Q1, Z, R = Q[:, :p], Q[:, p:], R[:p]
    xp = Q1 @ jsl.solve_triangular(R.T, P.b, lower=True)
    Cxp = P.C @ xp
    Pv = QPData(
        H=Z.T @ P.H @ Z, g=Z.T @ (P.H @ xp + P.g), A=jnp.zeros((0, n - p), P.H.dtype),
        b=jnp.zeros(0, P.H.dtype), C=P.C @ Z, l=jnp.where(P.has_l, P.l - Cxp, 0.0),
        u=jnp.where(P.has_u, P.u - Cxp, 0.0), has_l=P.has_l, has_u=P.has_u,
    )  # fmt: skip
    return Pv, NullSpace(xp, Z, Q1, R)


# ---- the reduced KKT system -------------------------------------------------------------
class Factor(NamedTuple):
    K: jnp.ndarray  # (n, n) unregularised (1,1) block
    A: jnp.ndarray  # (p, n)
    lu: jnp.ndarray  # (n + p, n + p) LU of the regularised matrix
    piv: jnp.ndarray


def factor(K, A, o: QPOptions) -> Factor:
    """LU (partial pivoting) of the regularised reduced KKT matrix. Cholesky of K and of
    its Schur complement would need K + rho I to stay positive definite in floating point,
    which fails once the barrier weights span ~1e16 (the rounding of C'WC exceeds any
    rho small enough not to spoil the refinement); pivoted LU has no such requirement."""
    n, p = K.shape[0], A.shape[0]
    top = jnp.concatenate([K + o.reg_primal * jnp.eye(n, dtype=K.dtype), A.T], 1)
    bot = jnp.concatenate([A, -o.reg_dual * jnp.eye(p, dtype=K.dtype)], 1)
    lu, piv = jsl.lu_factor(jnp.concatenate([top, bot], 0))
    return Factor(K, A, lu, piv)


def kkt_solve(f: Factor, r1, r2, refine: int):
    """[K A'; A 0] [dx; dy] = [r1; r2] through the regularised factors, refined against
    the unregularised matrix."""
    n = r1.shape[0]
    r = jnp.concatenate([r1, r2])
    u = jsl.lu_solve((f.lu, f.piv), r)
    for _ in range(refine):
        dx, dy = u[:n], u[n:]
        e = jnp.concatenate([r1 - f.K @ dx - f.A.T @ dy, r2 - f.A @ dx])
        u = u + jsl.lu_solve((f.lu, f.piv), e)
    return u[:n], u[n:]


# ---- residuals and termination ------------------------------------------------------------
def _inf(v):
    return jnp.abs(v).max(initial=0.0)


def recover(Ps: QPData, sc: Scaling, ns: NullSpace | None, st: QPState):
    """(x, y, z_l, z_u) of the original problem from an iterate of the iterations' problem
    (Ps: the scaled problem before the null-space stage)."""
    x, y = st.x, st.y
    if ns is not None:
        x = ns.xp + ns.Z @ st.x
        r = Ps.H @ x + Ps.g + Ps.C.T @ (st.zu - st.zl)
        y = -jsl.solve_triangular(ns.R, ns.Q1.T @ r, lower=False)
    return sc.D * x, sc.Ea * y / sc.c, sc.Ec * st.zl / sc.c, sc.Ec * st.zu / sc.c


def residuals(H, g, A, b, C, l, u, x, y, zl, zu) -> tuple[QPResiduals, jnp.ndarray]:
    """The original problem's residuals at (x, y, z) and their relative tolerance scales."""
    has_l, has_u = jnp.isfinite(l), jnp.isfinite(u)
    Hx, Ax, Cx = H @ x, A @ x, C @ x
    z = zu - zl
    lo, hi = jnp.where(has_l, l, 0.0), jnp.where(has_u, u, 0.0)
    viol = jnp.maximum(jnp.where(has_l, lo - Cx, 0.0), jnp.where(has_u, Cx - hi, 0.0))
    viol = jnp.maximum(viol, 0.0)
    compl = jnp.maximum(_inf(jnp.where(has_u, (hi - Cx) * zu, 0.0)),
                        _inf(jnp.where(has_l, (Cx - lo) * zl, 0.0)))  # fmt: skip
    ATy, CTz = A.T @ y, C.T @ z
    res = QPResiduals(eq=_inf(Ax - b), ineq=_inf(viol),
                      dual=_inf(Hx + g + ATy + CTz), compl=compl)  # fmt: skip
    obj = 0.5 * x @ Hx + g @ x
    scale = jnp.stack([
        1.0 + jnp.maximum(_inf(Ax), _inf(b)),
        1.0 + jnp.maximum(jnp.maximum(_inf(Cx), _inf(lo)), _inf(hi)),
        1.0 + jnp.maximum(jnp.maximum(_inf(Hx), _inf(g)), jnp.maximum(_inf(ATy), _inf(CTz))),
        1.0 + jnp.abs(obj),
    ])  # fmt: skip
    return res, scale


def _infeasible(P: QPData, st: QPState, tol):
    """Farkas certificate of primal infeasibility in the scaled multipliers."""
    norm = jnp.maximum(jnp.maximum(_inf(st.y), _inf(st.zl)), _inf(st.zu))
    w = 1.0 / jnp.where(norm > 0, norm, 1.0)
    y, zl, zu = st.y * w, st.zl * w, st.zu * w
    r = _inf(P.A.T @ y + P.C.T @ (zu - zl))
    gap = (
        P.b @ y + jnp.where(P.has_u, P.u * zu, 0.0).sum() - jnp.where(P.has_l, P.l * zl, 0.0).sum()
    )
    return (norm > 0) & (r <= tol) & (gap <= -tol)


def _unbounded(P: QPData, st: QPState, tol):
    """Certificate of dual infeasibility in the direction of a diverging scaled x: H d = 0,
    A d = 0, C d inside the recession cone of the rows, g'd < 0 (d = x / |x|)."""
    norm = _inf(st.x)
    d = st.x / jnp.where(norm > 0, norm, 1.0)
    Cd = P.C @ d
    cone = jnp.maximum(_inf(jnp.where(P.has_u, jnp.maximum(Cd, 0.0), 0.0)),
                       _inf(jnp.where(P.has_l, jnp.maximum(-Cd, 0.0), 0.0)))  # fmt: skip
    small = jnp.maximum(jnp.maximum(_inf(P.H @ d), _inf(P.A @ d)), cone) <= tol
    return (norm > 0) & small & (P.g @ d <= -tol)


def _finite(st: QPState):
    return jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in (st.x, st.y, st.zl, st.zu,
                                                                    st.sl, st.su)]))  # fmt: skip


# ---- iterations --------------------------------------------------------------------------
class _Step(NamedTuple):
    dx: jnp.ndarray
    dy: jnp.ndarray
    dzl: jnp.ndarray
    dzu: jnp.ndarray
    dsl: jnp.ndarray
    dsu: jnp.ndarray


def _kkt_residuals(P: QPData, st: QPState):
    """(r_d, r_p, r_l, r_u) of the scaled problem (masked sides: 0)."""
    Cx = P.C @ st.x
    rd = P.H @ st.x + P.g + P.A.T @ st.y + P.C.T @ (st.zu - st.zl)
    rl = jnp.where(P.has_l, Cx - st.sl - P.l, 0.0)
    ru = jnp.where(P.has_u, Cx + st.su - P.u, 0.0)
    return rd, P.A @ st.x - P.b, rl, ru


def _direction(P: QPData, st: QPState, f: Factor, res, rcl, rcu, o: QPOptions) -> _Step:
    """Newton step for complementarity targets s z = -rc (rcl, rcu: the residuals)."""
    rd, rp, rl, ru = res
    ql = jnp.where(P.has_l, (st.zl * rl + rcl) / st.sl, 0.0)
    qu = jnp.where(P.has_u, (st.zu * ru - rcu) / st.su, 0.0)
    dx, dy = kkt_solve(f, -rd - P.C.T @ (qu + ql), -rp, o.refine)
    Cdx = P.C @ dx
    wl = jnp.where(P.has_l, st.zl / st.sl, 0.0)
    wu = jnp.where(P.has_u, st.zu / st.su, 0.0)
    return _Step(
        dx=dx, dy=dy, dzl=-wl * Cdx - ql, dzu=wu * Cdx + qu,
        dsl=jnp.where(P.has_l, rl + Cdx, 0.0), dsu=jnp.where(P.has_u, -ru - Cdx, 0.0),
    )  # fmt: skip


def _max_step(v, dv, has):
    """Largest a in [0, 1] with v + a dv >= 0 on the masked entries."""
    ratio = jnp.where(has & (dv < 0), -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, ratio.min(initial=jnp.inf))


def _step_length(P: QPData, st: QPState, d: _Step):
    a_p = jnp.minimum(_max_step(st.sl, d.dsl, P.has_l), _max_step(st.su, d.dsu, P.has_u))
    a_d = jnp.minimum(_max_step(st.zl, d.dzl, P.has_l), _max_step(st.zu, d.dzu, P.has_u))
    return jnp.minimum(a_p, a_d)


def _gap(P: QPData, sl, zl, su, zu):
    return jnp.where(P.has_l, sl * zl, 0.0).sum() + jnp.where(P.has_u, su * zu, 0.0).sum()


def _mehrotra(P: QPData, st: QPState, o: QPOptions) -> QPState:
    """One predictor-corrector step (a common primal and dual step length)."""
    wl = jnp.where(P.has_l, st.zl / st.sl, 0.0)
    wu = jnp.where(P.has_u, st.zu / st.su, 0.0)
    f = factor(P.H + (P.C.T * (wl + wu)) @ P.C, P.A, o)
    res = _kkt_residuals(P, st)
    n_side = jnp.maximum(P.has_l.sum() + P.has_u.sum(), 1)
    mu = _gap(P, st.sl, st.zl, st.su, st.zu) / n_side
    aff = _direction(P, st, f, res, st.sl * st.zl, st.su * st.zu, o)
    a = _step_length(P, st, aff)
    mu_aff = _gap(P, st.sl + a * aff.dsl, st.zl + a * aff.dzl, st.su + a * aff.dsu,
                  st.zu + a * aff.dzu) / n_side  # fmt: skip
    sigma = (mu_aff / jnp.where(mu > 0, mu, 1.0)) ** 3
    rcl = st.sl * st.zl + aff.dsl * aff.dzl - sigma * mu
    rcu = st.su * st.zu + aff.dsu * aff.dzu - sigma * mu
    d = _direction(P, st, f, res, rcl, rcu, o)
    a = o.step_fraction * _step_length(P, st, d)
    mask = lambda has, v: jnp.where(has, v, 1.0)  # masked slacks stay 1, multipliers 0
    return st._replace(
        x=st.x + a * d.dx, y=st.y + a * d.dy,
        zl=jnp.where(P.has_l, st.zl + a * d.dzl, 0.0),
        zu=jnp.where(P.has_u, st.zu + a * d.dzu, 0.0),
        sl=mask(P.has_l, st.sl + a * d.dsl), su=mask(P.has_u, st.su + a * d.dsu), it=st.it + 1,
    )  # fmt: skip


def _shift(v, has):
    """Move the finite-side entries of v into the interior (CVXOPT's initial shift)."""
    a = -jnp.where(has, v, jnp.inf).min(initial=jnp.inf)
    return jnp.where(has, jnp.where(a >= 0, v + 1.0 + a, v), 1.0)


def init(P: QPData, o: QPOptions) -> QPState:
    """CVXOPT's start: the KKT solution with W = I (a least-squares primal point and its
    dual), slacks and multipliers shifted into the interior."""
    w = P.has_l.astype(P.H.dtype) + P.has_u.astype(P.H.dtype)
    f = factor(P.H + (P.C.T * w) @ P.C, P.A, o)
    rhs = -P.g + P.C.T @ (jnp.where(P.has_u, P.u, 0.0) + jnp.where(P.has_l, P.l, 0.0))
    x, y = kkt_solve(f, rhs, P.b, o.refine)
    Cx = P.C @ x
    sl, su = Cx - P.l, P.u - Cx
    both = jnp.concatenate([sl, su])
    has = jnp.concatenate([P.has_l, P.has_u])
    s = _shift(both, has)
    z = jnp.where(has, _shift(-both, has), 0.0)
    m = sl.shape[0]
    return QPState(x=x, y=y, zl=z[:m], zu=z[m:], sl=s[:m], su=s[m:], it=jnp.asarray(0),
                   status=jnp.asarray(RUNNING), res=_nan_residuals(P.H.dtype))  # fmt: skip


def _nan_residuals(dtype) -> QPResiduals:
    return QPResiduals(*(jnp.full((), jnp.nan, dtype) for _ in range(4)))


class _Problem(NamedTuple):
    """Everything the driver holds: the original data, the scaled problem, the scaling,
    the null space (or None) and the problem the iterations run on."""

    orig: tuple
    scaled: QPData
    scaling: Scaling
    ns: NullSpace | None
    P: QPData


def _check(pb: _Problem, st: QPState, o: QPOptions):
    """(status after the tests at st, its original residuals, which pass acceptable_tol)."""
    x, y, zl, zu = recover(pb.scaled, pb.scaling, pb.ns, st)
    res, scale = residuals(*pb.orig, x, y, zl, zu)
    r = jnp.stack(list(res))
    ok = jnp.all(r <= o.tol * scale)
    finite = _finite(st) & jnp.all(jnp.isfinite(r))
    status = jnp.where(ok, int(Status.CONVERGED), RUNNING)
    infeasible = _infeasible(pb.P, st, o.infeasible_tol) & ~ok
    status = jnp.where(infeasible, int(Status.INFEASIBLE), status)
    status = jnp.where(_unbounded(pb.P, st, o.infeasible_tol) & ~ok, int(Status.FAILED), status)
    return jnp.where(finite, status, int(Status.NON_FINITE)), res, r <= o.acceptable_tol * scale


def prepare(H, g, A, b, C, l, u, o: QPOptions) -> _Problem:
    orig = (H, g, A, b, C, l, u)
    Ps, sc = equilibrate(*orig, o.scaling_iters)
    if o.equalities == "nullspace" and A.shape[0] > 0:
        P, ns = eliminate(Ps)
        return _Problem(orig, Ps, sc, ns, P)
    return _Problem(orig, Ps, sc, None, Ps)


def solve_qp(H, g, A, b, C, l, u, options: QPOptions | None = None) -> QPSolution:
    """Solve one QP (see the module notes); vmap it for a batch, jit it at the call site.

    H (n, n), g (n,), A (p, n), b (p,), C (m, n), l (m,), u (m,); p or m may be 0.
    """
    o = options or QPOptions()
    pb = prepare(H, g, A, b, C, l, u, o)

    def body(st: QPState) -> QPState:
        status, res, acceptable = _check(pb, st, o)
        new = jax.lax.cond(status == RUNNING, lambda s: _mehrotra(pb.P, s, o), lambda s: s, st)
        # a step that produced NaN or Inf is undone: the last finite iterate is returned
        # (acceptable if it meets acceptable_tol, else non_finite)
        bad = (status == RUNNING) & ~_finite(new)
        new = jax.tree.map(lambda a, b: jnp.where(bad, a, b), st, new)
        fallback = jnp.where(jnp.all(acceptable), int(Status.ACCEPTABLE), int(Status.NON_FINITE))
        return new._replace(status=jnp.where(bad, fallback, status), res=res)

    def cond(st: QPState):
        return (st.status == RUNNING) & (st.it < o.max_iter)

    st = jax.lax.while_loop(cond, body, init(pb.P, o))
    status, res, acceptable = _check(pb, st, o)
    status = jnp.where(st.status == RUNNING, status, st.status)
    budget = jnp.where(jnp.all(acceptable), int(Status.ACCEPTABLE), int(Status.MAX_ITERATIONS))
    status = jnp.where(status == RUNNING, budget, status)
    x, y, zl, zu = recover(pb.scaled, pb.scaling, pb.ns, st)
    return QPSolution(x=x, y=y, z=zu - zl, objective=0.5 * x @ H @ x + g @ x,
                      iterations=st.it, status=status, residuals=res)  # fmt: skip
