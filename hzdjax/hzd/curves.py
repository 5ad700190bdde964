"""Bezier polynomials (Bernstein form) of any degree and their derivatives.

B(s) = sum_{k=0}^{M} alpha_k C(M, k) s^k (1 - s)^(M - k),  s in [0, 1].
alpha has shape (..., M + 1): a leading batch of outputs, the last axis the coefficients.
Endpoint facts used throughout: B(0) = alpha_0, B(1) = alpha_M,
B'(0) = M (alpha_1 - alpha_0), B'(1) = M (alpha_M - alpha_{M-1}).
"""

from __future__ import annotations

from math import comb

import jax.numpy as jnp
import numpy as np


def basis(degree: int, s) -> jnp.ndarray:
    """(..., M + 1) Bernstein basis values b_k(s) at phase(s) ``s``."""
    s = jnp.asarray(s)
    k = np.arange(degree + 1)
    c = np.array([comb(degree, int(i)) for i in k], dtype=float)
    return c * s[..., None] ** k * (1.0 - s[..., None]) ** (degree - k)


def basis_derivative(degree: int, s, order: int = 1) -> jnp.ndarray:
    """(..., M + 1) d^order b_k / ds^order at ``s`` (by the difference rule of Bezier curves)."""
    if order == 0:
        return basis(degree, s)
    if order > degree:
        return jnp.zeros(jnp.shape(s) + (degree + 1,))
    # d/ds sum a_k b_k^M = M sum (a_{k+1} - a_k) b_k^{M-1}: apply the difference operator
    lower = basis_derivative(degree - 1, s, order - 1)  # (..., M)
    D = np.zeros((degree, degree + 1))
    D[np.arange(degree), np.arange(degree)] = -degree
    D[np.arange(degree), np.arange(1, degree + 1)] = degree
    return lower @ D


def bezier(alpha: jnp.ndarray, s, order: int = 0) -> jnp.ndarray:
    """Value (order 0) or derivative d^order B / ds^order of Bezier curves ``alpha`` at ``s``.

    alpha (..., M + 1); s scalar -> (...,); s (n,) -> (..., n).
    """
    degree = alpha.shape[-1] - 1
    b = basis_derivative(degree, s, order)
    return jnp.tensordot(alpha, b, axes=([-1], [-1]))


def fit(samples_s: np.ndarray, values: np.ndarray, degree: int) -> np.ndarray:
    """Least-squares Bezier coefficients (n_out, M + 1) of ``values`` (n_samples, n_out)."""
    A = np.asarray(basis(degree, np.asarray(samples_s)))
    coef, *_ = np.linalg.lstsq(A, np.asarray(values), rcond=None)
    return coef.T
