"""hzdjax.xla_cpu: the check for LAPACK calls that XLA's CPU runtime may run at once (two at
once hang jaxlib 0.10 on a 2-core machine) finds them, and ``after`` orders them without
changing a value. The programs of the guess and the solver are checked where their tests
compile them (test_gait.py, test_ipm.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzdjax.xla_cpu import after, concurrent_lapack

pytestmark = pytest.mark.skipif(jax.default_backend() != "cpu", reason="XLA's CPU programs")


def _hlo(f, *a):
    return jax.jit(f).lower(*a).compile().as_text()


def test_finds_independent_lapack_calls_and_after_orders_them(rng):
    A = jnp.asarray(rng.standard_normal((3, 6, 6)) + 6 * np.eye(6))
    b = jnp.asarray(rng.standard_normal((3, 6)))

    def apart(A, b):  # an LU (solve) and an SVD of the same input: independent
        return jnp.linalg.solve(A, b[..., None])[..., 0], jnp.linalg.svd(A)[1]

    def ordered(A, b):
        x = jnp.linalg.solve(A, b[..., None])[..., 0]
        return x, jnp.linalg.svd(after(A, x))[1]

    pairs = concurrent_lapack(_hlo(apart, A, b))
    assert pairs and all("/" in a and "/" in c for a, c in pairs)
    assert concurrent_lapack(_hlo(ordered, A, b)) == []
    for u, v in zip(jax.jit(apart)(A, b), jax.jit(ordered)(A, b), strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))  # the same values


def test_lapack_inside_loops_counts_for_the_loop(rng):
    """A while loop whose body makes a LAPACK call is itself such a call for the order of
    the computation around it."""
    A = jnp.asarray(rng.standard_normal((4, 4)) + 4 * np.eye(4))

    def loop_beside_svd(A):
        x = jax.lax.fori_loop(0, 3, lambda _, x: jnp.linalg.solve(A, x), jnp.ones(4))
        return x, jnp.linalg.svd(A)[1]

    def loop_then_svd(A):
        x = jax.lax.fori_loop(0, 3, lambda _, x: jnp.linalg.solve(A, x), jnp.ones(4))
        return x, jnp.linalg.svd(after(A, x))[1]

    assert any("while" in a or "while" in c for a, c in concurrent_lapack(_hlo(loop_beside_svd, A)))
    assert concurrent_lapack(_hlo(loop_then_svd, A)) == []


def test_after_keeps_non_finite_dependences_visible():
    """``after`` adds 0 * dep: with a NaN dependence the result is NaN (a non-finite factor
    gives a non-finite solve either way), with a finite one the value is unchanged."""
    x = jnp.asarray([1.0, -2.0])
    np.testing.assert_array_equal(np.asarray(after(x, jnp.asarray([3.0, np.nan]))), [1.0, -2.0])
    assert np.isnan(np.asarray(after(x, jnp.asarray([np.nan])))).all()
    assert after(x, jnp.asarray([7], jnp.int32)).dtype == x.dtype
