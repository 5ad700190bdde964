"""IPOPT backend (through cyipopt) on a :class:`~hzdjax.collocation.nlp.StageNLP`'s flat
sparse derivatives: exact gradient, constraint Jacobian and Lagrangian Hessian from JAX.

The reference for every other solver. cyipopt builds against the system IPOPT::

    apt-get install coinor-libipopt-dev liblapack-dev libblas-dev pkg-config
    pip install cyipopt          # or: pip install 'hzdjax[ipopt]'
"""

from __future__ import annotations

import dataclasses
import time

import jax.numpy as jnp
import numpy as np

from hzdjax.collocation.nlp import StageNLP, flat_functions
from hzdjax.errors import HzdError
from hzdjax.solver.results import Solution, Status, max_violation

IPOPT_INF = 2e19
_STATUS = {0: Status.CONVERGED, 1: Status.ACCEPTABLE, 2: Status.INFEASIBLE,
           -1: Status.MAX_ITERATIONS, -13: Status.NON_FINITE}  # fmt: skip


# IPOPT started at a known solution (a warm start): barrier and bound push small, so that it
# polishes the point it is given rather than walking off it (pass as IpoptOptions.extra)
WARM_START = (("mu_init", 1e-9), ("bound_push", 1e-10), ("bound_frac", 1e-10))
# and with the solution's multipliers (IpoptSolver.solve's y0): IPOPT's warm start of the
# primal-dual point, its pushes off the bounds small too. From the primal point alone IPOPT
# starts the bound multipliers at 1: at the 3 x 3 Digit test's 0.15 m / 1.0 m/s optimum its
# dual infeasibility began at 21 and stalled at 3e-8 (acceptable after 18 iterations, the
# Hessian regularised at each); with the multipliers it converged in 2 (2026-12-21)
_PD_WARM_START = (("warm_start_init_point", "yes"), ("warm_start_bound_push", 1e-12),
                  ("warm_start_bound_frac", 1e-12), ("warm_start_slack_bound_push", 1e-12),
                  ("warm_start_slack_bound_frac", 1e-12),
                  ("warm_start_mult_bound_push", 1e-12))  # fmt: skip


@dataclasses.dataclass(frozen=True)
class IpoptOptions:
    tol: float = 1e-8
    constr_viol_tol: float = 1e-8
    max_iter: int = 1000
    acceptable_tol: float = 1e-6
    print_level: int = 0
    linear_solver: str = "mumps"
    hessian: str = "exact"  # or "limited-memory"
    obj_scale: float | None = None  # obj_scaling_factor (None: nlp.objective_scale)
    # IPOPT's perturb_always_cd: the equality rows regularised (delta_c) at every iteration,
    # as ours always does (IpmOptions.delta_c), not only once IPOPT finds the KKT matrix
    # singular. The gait NLPs' equality Jacobians are nearly rank-deficient at some optima
    # (the slow 3 x 3 Digit test's 0.15 m at 1.0 m/s: smallest singular values 3.3e-6 against
    # 502): there IPOPT's default hit its 1,000-iteration limit (1,117 s), with it IPOPT
    # converged in 39 iterations (109 s), on the other 8 points in 20-26 (20-36 s; at 0.15 m
    # and 0.3 / 0.65 m/s 25 / 21 instead of 83 / 134) (2026-12-21; benchmarks/README.md)
    perturb_always_cd: bool = True
    extra: tuple = ()  # (name, value) pairs passed through


def require_cyipopt():
    try:
        import cyipopt
    except ImportError:
        raise HzdError(
            "backend", "ipopt",
            "cyipopt is not installed: apt-get install coinor-libipopt-dev liblapack-dev "
            "libblas-dev pkg-config && pip install cyipopt",
        ) from None  # fmt: skip
    return cyipopt


class _Callbacks:
    def __init__(self, nlp, flat, sp, p):
        self.flat, self.sp, self.p = flat, sp, p
        self.iters = 0

    def objective(self, z):
        return float(self.flat.objective(jnp.asarray(z), self.p))

    def gradient(self, z):
        return np.asarray(self.flat.gradient(jnp.asarray(z), self.p))

    def constraints(self, z):
        return np.asarray(self.flat.constraints(jnp.asarray(z), self.p))

    def jacobianstructure(self):
        return self.sp.jac_rows, self.sp.jac_cols

    def jacobian(self, z):
        return np.asarray(self.flat.jacobian(jnp.asarray(z), self.p))

    def hessianstructure(self):
        return self.sp.hess_rows, self.sp.hess_cols

    def hessian(self, z, y, sigma):
        return np.asarray(self.flat.hessian(jnp.asarray(z), jnp.asarray(y), sigma, self.p))

    def intermediate(self, alg_mod, iter_count, *args):
        self.iters = iter_count
        return True


class IpoptSolver:
    """Compiles the flat derivatives once per NLP; ``solve`` runs IPOPT from z0."""

    def __init__(self, nlp: StageNLP, p_example, options: IpoptOptions = IpoptOptions()):
        require_cyipopt()
        self.nlp, self.options = nlp, options
        self.sparsity = nlp.sparsity(jnp.asarray(p_example))
        self.flat = flat_functions(nlp, self.sparsity)

    def warmup(self, z, p):
        """Compile every callback (so solve times exclude compilation)."""
        z, p = jnp.asarray(z), jnp.asarray(p)
        y = jnp.zeros(self.nlp.m)
        for f in (self.flat.objective, self.flat.gradient, self.flat.constraints,
                  self.flat.jacobian):  # fmt: skip
            f(z, p)
        self.flat.hessian(z, y, 1.0, p)

    def solve(self, z0, p, options: IpoptOptions | None = None, y0=None) -> Solution:
        """IPOPT from z0. With ``y0`` (the constraint multipliers of a known solution z0,
        e.g. another solver's): a primal-dual warm start with WARM_START's small barrier
        (added to the options), the bound multipliers from the Lagrangian's gradient at
        z0, each at least mu_init over its distance to the bound: does the reference find
        that point optimal, and where does it polish it to?"""
        cyipopt = require_cyipopt()
        o = options or self.options
        p = jnp.asarray(p)
        zl, zu, cl, cu = self.nlp.bounds()
        cb = _Callbacks(self.nlp, self.flat, self.sparsity, p)
        warm = {}
        if y0 is not None:
            o = dataclasses.replace(o, extra=(*WARM_START, *_PD_WARM_START, *o.extra))
            mu = dict(o.extra)["mu_init"]
            warm = dict(
                lagrange=np.asarray(y0, float),
                **self._bound_multipliers(np.asarray(z0, float), y0, p, mu, zl, zu),
            )
        prob = cyipopt.Problem(
            n=self.nlp.n, m=self.nlp.m, problem_obj=cb,
            lb=np.clip(zl, -IPOPT_INF, IPOPT_INF), ub=np.clip(zu, -IPOPT_INF, IPOPT_INF),
            cl=np.clip(cl, -IPOPT_INF, IPOPT_INF), cu=np.clip(cu, -IPOPT_INF, IPOPT_INF),
        )  # fmt: skip
        for k, v in (("tol", o.tol), ("constr_viol_tol", o.constr_viol_tol),
                     ("max_iter", o.max_iter), ("acceptable_tol", o.acceptable_tol),
                     ("print_level", o.print_level), ("linear_solver", o.linear_solver),
                     ("hessian_approximation", o.hessian), ("sb", "yes"),
                     ("perturb_always_cd", "yes" if o.perturb_always_cd else "no"),
                     ("obj_scaling_factor", float(self.nlp.objective_scale
                                                  if o.obj_scale is None else o.obj_scale)),
                     *o.extra):  # fmt: skip
            prob.add_option(k, v)
        t0 = time.perf_counter()
        z, info = prob.solve(np.asarray(z0, dtype=float), **warm)
        dt = time.perf_counter() - t0
        status = _STATUS.get(int(info["status"]), Status.FAILED)
        if not np.all(np.isfinite(z)):
            status = Status.NON_FINITE
        viol = max_violation(info["g"], cl, cu, z, zl, zu)
        msg = info["status_msg"]
        msg = msg.decode() if isinstance(msg, bytes) else str(msg)
        return Solution(z, np.asarray(info["mult_g"]), status, msg, cb.iters,
                        float(info["obj_val"]), viol, dt)  # fmt: skip

    def _bound_multipliers(self, z, y, p, mu, zl, zu) -> dict:
        """IPOPT's zl, zu at (z, y): grad f + J' y = zl - zu split by sign, at least mu over
        the distance to each finite bound (zero where the bound is infinite)."""
        sp, zj = self.sparsity, jnp.asarray(z)
        vals = self.flat.jacobian(zj, p) * np.asarray(y, float)[sp.jac_rows]
        r = np.asarray(self.flat.gradient(zj, p)) + np.bincount(
            sp.jac_cols, vals, minlength=self.nlp.n
        )
        out = {}
        zl, zu = np.asarray(zl, float), np.asarray(zu, float)
        for key, bnd, part, dist in (("zl", zl, r, z - zl), ("zu", zu, -r, zu - z)):
            fin = np.isfinite(bnd) & (np.abs(bnd) < IPOPT_INF)
            floor = mu / np.maximum(np.where(fin, dist, 1.0), 1e-20)
            out[key] = np.where(fin, np.maximum(np.maximum(part, 0.0), floor), 0.0)
        return out
