"""Solver backends of a sweep: one chunk of grid points in, one Solution per point out.

``ipopt``: one :class:`~hzdjax.solver.ipopt.IpoptSolver` per problem (its compiled flat
derivatives built once and reused by every chunk), points solved one after another.
``jax``: the batched interior-point solver (``hzdjax.solver.ipm``), the whole chunk in one
vmapped program. Solvers are cached per problem object for the life of the process, so
sweeps that share a problem (tests, a resumed run in the same process) compile once.
"""

from __future__ import annotations

import dataclasses
import traceback

import jax.numpy as jnp
import numpy as np

from hzdjax.errors import ConfigError, HzdError
from hzdjax.memo import per_object
from hzdjax.solver.results import Solution, Status

BACKENDS = ("jax", "ipopt")
_SOLVERS: dict = {}  # (id(problem), (backend, options)) -> ((problem,), solver)


@dataclasses.dataclass(frozen=True)
class SolveOptions:
    tol: float = 1e-8
    max_iter: int = 500
    source: str | None = None  # the config file, for error messages
    batch: int | None = None  # jax: pad every chunk to this size (one compiled program)
    devices: object = None  # jax: None (one device), "all", N: the chunk split over devices
    polish: bool = True  # jax: IpmOptions.polish
    inertia: str = "curvature"  # jax: IpmOptions.inertia
    elimination: str = "auto"  # jax: IpmOptions.elimination


def check_backend(backend: str, source=None) -> None:
    """Raise ConfigError (field ``solver.backend``) if ``backend`` cannot run here."""
    if backend == "jax":
        try:
            from hzdjax.solver import ipm  # noqa: F401
        except ImportError:
            raise ConfigError(
                source, "solver.backend", "the jax backend is not available in this build"
            ) from None
    elif backend == "ipopt":
        from hzdjax.solver.ipopt import require_cyipopt

        try:
            require_cyipopt()
        except HzdError as e:
            raise ConfigError(source, "solver.backend", e.problem) from None
    else:
        raise ConfigError(source, "solver.backend", f"unknown backend {backend!r} (jax or ipopt)")


def check_devices(devices, source=None) -> int:
    """The number of devices ``devices`` ("all" or N) means here; ConfigError (field
    ``devices``) if there are fewer."""
    import jax

    n = len(jax.local_devices())
    if devices == "all":
        return n
    if devices > n:
        kind = jax.local_devices()[0].platform
        raise ConfigError(source, "devices", f"{devices} asked for, {n} {kind} device(s) here")
    return int(devices)


def solve_chunk(problem, P, Z0, backend: str, options: SolveOptions) -> list[Solution]:
    """Solve the points of one chunk: ``P`` (B, 4) targets, ``Z0`` (B, n) initial guesses."""
    P, Z0 = np.asarray(P, float), np.asarray(Z0, float)
    check_backend(backend, options.source)
    if backend == "ipopt":
        return _solve_ipopt(problem, P, Z0, options)
    solver = _jax_solver(problem, P[0], options)
    if options.batch and options.batch > len(P):
        return list(solver.solve_batch(Z0, P, chunk=options.batch))
    return list(solver.solve_batch(Z0, P))


def solve_stream(problem, P, Z0, options: SolveOptions, on_done):
    """Solve the points ``P`` (N, 4) from ``Z0`` (N, n) with the jax backend in one batch of
    ``options.batch`` slots kept full (:meth:`IpmSolver.solve_stream`), calling
    ``on_done(i, solution)`` as point i stops. Returns where its time went
    (:class:`~hzdjax.solver.ipm.StreamProfile`; None where it ran chunk after chunk)."""
    P, Z0 = np.asarray(P, float), np.asarray(Z0, float)
    check_backend("jax", options.source)
    solver = _jax_solver(problem, P[0], options)
    solver.solve_stream(Z0, P, batch=options.batch or len(P), on_done=on_done)
    return solver.last_stream


def compile_ahead(problem, P, backend: str, options: SolveOptions):
    """Start compiling the jax backend's solver for chunks like ``P`` (B, 4) in a thread of
    its own, so that the chunk's initial guesses are computed while XLA compiles (the
    solver's programs need only the chunk's shapes). Returns a callable that waits for the
    compilation (and raises what it raised); for the ipopt backend, one that does nothing.
    Its ``before_guesses()`` waits, on an accelerator, until the programs are traced and
    lowered: the guesses then run beside XLA's compile instead of sharing the GIL with the
    tracing (:meth:`IpmSolver.compile_in_thread`)."""
    if backend != "jax":

        def nothing():
            return None

        nothing.before_guesses = nothing
        return nothing
    P = np.asarray(P, float)
    solver = _jax_solver(problem, P[0], options)
    B = solver.chunk_size(max(len(P), options.batch or 0))  # what solve_chunk will compile
    return solver.compile_in_thread(np.zeros((B, problem.nlp.n)), np.repeat(P[:1], B, 0))


def _cached(problem, key, build):
    return per_object(_SOLVERS, (problem,), key, build)


def _jax_solver(problem, p_example, o: SolveOptions):
    from hzdjax.solver.ipm import IpmOptions, IpmSolver

    return _cached(
        problem,
        ("jax", o.tol, o.max_iter, o.devices, o.polish, o.inertia, o.elimination),
        lambda: IpmSolver(
            problem.nlp,
            jnp.asarray(p_example),
            IpmOptions(
                tol=o.tol,
                max_iter=o.max_iter,
                polish=o.polish,
                inertia=o.inertia,
                elimination=o.elimination,
            ),
            devices=o.devices,
        ),
    )


def ipopt_solver(problem, p, z0):
    """The IPOPT solver of ``problem``, made and its callbacks compiled (at the targets ``p``
    and guess ``z0``, which fix the shapes only) once a process: the ipopt backend's, shared
    with whoever else asks for the same problem (:func:`hzdjax.sweep.runner.shared_problem`)."""
    from hzdjax.solver.ipopt import IpoptSolver

    def build():
        solver = IpoptSolver(problem.nlp, jnp.asarray(p))
        solver.warmup(z0, p)  # compile every callback: solve times exclude compilation
        return solver

    return _cached(problem, ("ipopt",), build)


def _solve_ipopt(problem, P, Z0, o: SolveOptions) -> list[Solution]:
    from hzdjax.solver.ipopt import IpoptOptions

    solver = ipopt_solver(problem, P[0], Z0[0])
    opts = IpoptOptions(tol=o.tol, max_iter=o.max_iter)
    out = []
    for p, z0 in zip(P, Z0, strict=True):
        try:
            out.append(solver.solve(z0, jnp.asarray(p), opts))
        except Exception as e:  # one point's failure must not end the sweep
            msg = f"{type(e).__name__}: {e}".splitlines()[0]
            traceback.print_exc()
            out.append(
                Solution(z0, np.zeros(problem.nlp.m), Status.FAILED, msg, 0, np.nan, np.inf, 0.0)
            )
    return out
