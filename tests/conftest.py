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


@pytest.fixture(scope="session")
def digit():
    return hzdjax.load_robot("digit")


@pytest.fixture(scope="session")
def fivelink():
    return hzdjax.load_robot("fivelink")


@pytest.fixture
def rng():
    return np.random.default_rng(0)
