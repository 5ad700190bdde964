"""Shared fixtures: float64, a persistent compilation cache, session-scoped robots."""

import os
from pathlib import Path

# CPU tests are dominated by XLA compile time; LLVM's optimisation level 0 halves it
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
# on a loaded 2-core machine OpenBLAS threads slow XLA's CPU LAPACK calls ~100x (a 200 x 200
# LU: 245 ms vs 2 ms with one thread); set before numpy / jax load it
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import hzdjax  # noqa: E402

jax.config.update("jax_enable_x64", True)
hzdjax.enable_compilation_cache(os.environ.get("HZDJAX_CACHE"))  # ~/.cache/hzdjax/jax

REPO = Path(__file__).resolve().parents[1]
REFERENCE = REPO.parent / "shared" / "reference" / "digit" / "digit-v3-fast.xml"


# robots, gait problems and IPOPT solvers come from the sweep runner's per-process memo: the
# tests and the sweeps they run share one of each (their traced and compiled programs too)


@pytest.fixture(scope="session")
def digit():
    from hzdjax.sweep.runner import shared_robot

    return shared_robot("digit")


@pytest.fixture(scope="session")
def fivelink():
    from hzdjax.sweep.runner import shared_robot

    return shared_robot("fivelink")


@pytest.fixture(scope="session")
def shared_problem():
    """f(robot, n_intervals, **config) -> the GaitProblem of these settings, shared (above)."""
    from hzdjax.collocation import GaitConfig
    from hzdjax.sweep.runner import shared_problem

    return lambda robot, n, **c: shared_problem(robot.path, GaitConfig(n_intervals=n, **c))


@pytest.fixture(scope="session")
def shared_ipopt():
    """f(problem, targets) -> the problem's IPOPT solver, its callbacks compiled once."""
    from hzdjax.collocation import generic_guess
    from hzdjax.sweep.backends import ipopt_solver

    return lambda prob, p: ipopt_solver(prob, p, generic_guess(prob, p))


@pytest.fixture
def rng():
    return np.random.default_rng(0)
