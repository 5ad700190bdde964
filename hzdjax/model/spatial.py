"""Rotations and spatial (6D) algebra in MuJoCo's conventions.

Notation:
  quaternions are (w, x, y, z), unit norm; ``R(q)`` rotates body-frame vectors to world.
  spatial motion vectors are [angular (3); linear (3)], the linear part being the velocity of
  the body-fixed point that coincides with the world origin (Featherstone / MuJoCo cdof).
  spatial force vectors are [torque about the origin (3); force (3)].
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

from hzdjax.errors import HzdError

_SWITCH = {"1": True, "true": True, "on": True, "yes": True,
           "0": False, "false": False, "off": False, "no": False}  # fmt: skip


def deterministic() -> bool:
    """Whether gathers with repeated indices differentiate deterministically (:func:`take`):
    yes unless the environment variable ``HZDJAX_DETERMINISTIC`` is ``0`` (or false, off,
    no); read when a function is traced, so set it before the first solve. On by default
    since 2026-12-24: on an H100 the 11 x 11 Digit grid solved three times by the same
    programs gave bitwise equal solutions (not one of 121 without it), 0.382-0.392 s an
    iteration against 0.386-0.396 (``benchmarks/gpu/repeat.sh``). Another value: a
    :class:`~hzdjax.errors.HzdError` naming the variable."""
    raw = os.environ.get("HZDJAX_DETERMINISTIC", "")
    v = raw.strip().lower()
    if not v:
        return True
    if v not in _SWITCH:
        raise HzdError("environment", "HZDJAX_DETERMINISTIC",
                       f"{raw!r}: expected 1 (on, the default) or 0 (off)")  # fmt: skip
    return _SWITCH[v]


def take(x: jnp.ndarray, idx) -> jnp.ndarray:
    """``x[idx]`` along axis 0 for a static (numpy) integer index array of any shape.

    In reverse mode a gather differentiates into a scatter-add into x's shape, which XLA's
    GPU backend does with atomic adds: where an index repeats, the order of its sum, and so
    its rounding, varies from run to run (the GPU's solves were not bitwise repeatable,
    H200, 2026-12-24). With :func:`deterministic`, unique indices are declared unique (a
    scatter without atomics) and repeated ones differentiate through a one-hot matrix
    product, whose transpose is a product too: the same values to rounding, the same bits
    every run. Otherwise plain ``x[idx]``."""
    if not deterministic() or isinstance(idx, jax.Array):  # traced indices: as they are
        return x[idx]
    x, idx = jnp.asarray(x), np.asarray(idx)
    n = x.shape[0]
    flat = np.where(idx < 0, idx + n, idx).reshape(-1)
    if np.unique(flat).size == flat.size:
        return x.at[idx].get(unique_indices=True)
    onehot = np.zeros((flat.size, n))
    onehot[np.arange(flat.size), flat] = 1.0

    @jax.custom_jvp
    def gather(x):
        return x[idx]

    @gather.defjvp
    def gather_jvp(primals, tangents):
        (x,), (t,) = primals, tangents
        dt = jnp.tensordot(jnp.asarray(onehot, t.dtype), t, axes=(1, 0))
        return x[idx], dt.reshape(idx.shape + t.shape[1:])

    return gather(x)


def put(x: jnp.ndarray, idx, v: jnp.ndarray) -> jnp.ndarray:
    """``x.at[idx].set(v)`` for static (numpy) indices along axis 0 that do not repeat; with
    :func:`deterministic` declared unique, so that its derivatives are plain scatters and
    gathers (jax differentiates a scatter whose indices may repeat through scatter-adds)."""
    if not deterministic():
        return x.at[idx].set(v)
    x, idx = jnp.asarray(x), np.asarray(idx)
    if np.unique(idx).size != idx.size:
        raise ValueError(f"put: indices repeat: {idx.tolist()}")
    return x.at[idx].set(v, unique_indices=True)


def full_precision(f):
    """Trace ``f`` with full-precision matrix products: on GPUs JAX's default lets float32
    products use TF32 (10-bit mantissa), which costs the dynamics three digits."""

    @functools.wraps(f)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return f(*args, **kwargs)

    return wrapped


def mat3mul(A: jnp.ndarray, B: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) @ (..., 3, 3) as elementwise products and sums: no dot instruction (exact
    on every backend, and clear of an XLA CPU algebraic-simplifier crash that batched 3x3
    dots under nested vmaps and Hessians trigger in jax 0.10)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def mat3vec(A: jnp.ndarray, v: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) @ (..., 3) as elementwise products and sums (see :func:`mat3mul`)."""
    return jnp.sum(A * v[..., None, :], axis=-1)


def quat_mul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Hamilton product a * b of (..., 4) quaternions."""
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_normalize(q: jnp.ndarray) -> jnp.ndarray:
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_conj(q: jnp.ndarray) -> jnp.ndarray:
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """(..., 4) unit quaternion -> (..., 3, 3) rotation matrix."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def axis_angle_quat(axis: jnp.ndarray, angle: jnp.ndarray) -> jnp.ndarray:
    """Quaternion of a rotation by ``angle`` about the unit ``axis``."""
    half = 0.5 * angle
    return jnp.concatenate([jnp.cos(half)[..., None], axis * jnp.sin(half)[..., None]], -1)


def quat_rotate(q: jnp.ndarray, v: jnp.ndarray) -> jnp.ndarray:
    return quat_to_mat(q) @ v


def quat_to_rotvec(q: jnp.ndarray) -> jnp.ndarray:
    """Rotation vector (axis * angle) of a unit quaternion, as MuJoCo's mju_quat2Vel(dt=1)."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = jnp.linalg.norm(v, axis=-1)
    angle = 2.0 * jnp.arctan2(s, q[..., 0])
    safe = jnp.where(s > 1e-14, s, 1.0)
    scale = jnp.where(s > 1e-14, angle / safe, 2.0)
    return v * scale[..., None]


def skew(v: jnp.ndarray) -> jnp.ndarray:
    """[v]x such that skew(v) @ u = v x u."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def cross_motion(v: jnp.ndarray, m: jnp.ndarray) -> jnp.ndarray:
    """v x m for spatial motion vectors (..., 6): [w x mw; w x mv + v x mw]."""
    w, lin = v[..., :3], v[..., 3:]
    mw, mv = m[..., :3], m[..., 3:]
    return jnp.concatenate([jnp.cross(w, mw), jnp.cross(w, mv) + jnp.cross(lin, mw)], -1)


def cross_force(v: jnp.ndarray, f: jnp.ndarray) -> jnp.ndarray:
    """v x* f for a motion v and a force f (..., 6): [w x ft + v x ff; w x ff]."""
    w, lin = v[..., :3], v[..., 3:]
    ft, ff = f[..., :3], f[..., 3:]
    return jnp.concatenate([jnp.cross(w, ft) + jnp.cross(lin, ff), jnp.cross(w, ff)], -1)


def spatial_inertia(mass: jnp.ndarray, com: jnp.ndarray, I_com: jnp.ndarray) -> jnp.ndarray:
    """(..., 6, 6) inertia about the world origin of bodies with world COM ``com`` and world-
    frame rotational inertia ``I_com`` about the COM.

    I_O = [[I_c + m [c]x [c]x^T, m [c]x], [m [c]x^T, m 1]]
    """
    C = skew(com)
    m = mass[..., None, None]
    top = jnp.concatenate([I_com - m * C @ C, m * C], -1)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=com.dtype), C.shape)
    bot = jnp.concatenate([-m * C, m * eye], -1)
    return jnp.concatenate([top, bot], -2)


def mat_to_quat(R: jnp.ndarray) -> jnp.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method, branch-free)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cands = jnp.stack(
        [
            jnp.array([1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
            jnp.array([R[2, 1] - R[1, 2], 1 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0],
                       R[0, 2] + R[2, 0]]),
            jnp.array([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - R[0, 0] + R[1, 1] - R[2, 2],
                       R[1, 2] + R[2, 1]]),
            jnp.array([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1],
                       1 - R[0, 0] - R[1, 1] + R[2, 2]]),
        ]
    )  # fmt: skip
    i = jnp.argmax(jnp.array([tr, R[0, 0], R[1, 1], R[2, 2]]))
    q = cands[i]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)
