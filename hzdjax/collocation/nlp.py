"""The NLP as a first-class object: stage structure plus flat sparse derivatives.

Problem form (every stage function written once and lifted over stages with vmap)::

    min   sum_k f(x_k, l_k, theta, p, d_k)  +  F(x_0, g, p)
    s.t.  cl_s[k] <= c(x_k, l_k, theta, p, d_k) <= cu_s[k]      k = 0 .. K-1
          cl_b    <= b(x_0, g, p)              <= cu_b
          xl[k] <= x_k <= xu[k],   gl <= g <= gu

Notation:
  x_k (nx,)   variables of stage k;  g (ng,) global variables;  theta = g[:ntheta];
  l_k (nlink,) the link to the next stage: x_{k+1}[:nlink], and g[link_g] for the last stage;
  p   problem parameters (targets): everything a batch of problems may differ in;
  d_k (nd,) static per-stage data (phase values, flags).
  Equality rows have cl == cu; rows with infinite bounds on both sides are inactive.

The flat view (z = [x_0 .. x_{K-1}, g], constraints [c_0 .. c_{K-1}, b]) exposes the gradient,
the constraint Jacobian and the lower triangle of the Lagrangian Hessian as values on fixed
sparsity patterns (found structurally from the stage blocks), for sparse solvers (IPOPT).
The stage view (``stage_blocks``) gives the dense per-stage blocks for structured solvers
(with ``compact``, the stage Hessian as its nonzero parts where the NLP's ``blocks_fn`` gives
them: :class:`StageHessian`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class StageNLP:
    K: int
    nx: int
    ng: int
    nlink: int
    ntheta: int
    link_g: tuple[int, ...]
    stage_fn: Callable  # (x, l, theta, p, d) -> (f, c)
    bnd_fn: Callable  # (x0, g, p) -> (F, b)
    stage_data: np.ndarray  # (K, nd)
    cl_s: np.ndarray  # (K, ncs)
    cu_s: np.ndarray
    cl_b: np.ndarray  # (ncb,)
    cu_b: np.ndarray
    xl: np.ndarray  # (K, nx)
    xu: np.ndarray
    gl: np.ndarray  # (ng,)
    gu: np.ndarray
    # optional structure-aware derivatives, same result as the default (jax on stage_fn
    # and bnd_fn): blocks_fn(nlp, z, y, sigma, p, hessian, pre=None) -> StageBlocks; and
    # optionally the bulk of its work apart, blocks_pre: a tuple of callables
    # (nlp, z, y, sigma, p) -> part (the Hessian case), whose results blocks_fn then takes
    # as ``pre`` (the tuple) instead of computing them: solvers compile each as a program
    # of its own, in parallel (compile time)
    blocks_fn: Callable | None = None
    blocks_pre: tuple | None = None
    # the factor the solvers multiply the objective by internally (IPOPT's
    # obj_scaling_factor; reported objectives are unscaled): the problem's own statement of
    # its cost's size, so that the reduced Hessian is not lost under the solvers'
    # regularisation (see GaitProblem's OBJECTIVE_SCALE)
    objective_scale: float = 1.0

    @property
    def ncs(self) -> int:
        return self.cl_s.shape[1]

    @property
    def ncb(self) -> int:
        return self.cl_b.shape[0]

    @property
    def n(self) -> int:
        return self.K * self.nx + self.ng

    @property
    def m(self) -> int:
        return self.K * self.ncs + self.ncb

    # ---- flat <-> stage -----------------------------------------------------------------
    def split(self, z: jnp.ndarray):
        """Flat z -> (X (K, nx), g (ng,))."""
        return z[: self.K * self.nx].reshape(self.K, self.nx), z[self.K * self.nx :]

    def join(self, X: jnp.ndarray, g: jnp.ndarray) -> jnp.ndarray:
        return jnp.concatenate([X.reshape(-1), g])

    def links(self, X: jnp.ndarray, g: jnp.ndarray) -> jnp.ndarray:
        """(K, nlink) the next-stage link of every stage."""
        last = g[jnp.asarray(self.link_g, int)][None]
        return jnp.concatenate([X[1:, : self.nlink], last], 0)

    def bounds(self):
        """Flat variable bounds (zl, zu) and constraint bounds (cl, cu), numpy."""
        zl = np.concatenate([self.xl.reshape(-1), self.gl])
        zu = np.concatenate([self.xu.reshape(-1), self.gu])
        cl = np.concatenate([self.cl_s.reshape(-1), self.cl_b])
        cu = np.concatenate([self.cu_s.reshape(-1), self.cu_b])
        return zl, zu, cl, cu

    # ---- evaluation -----------------------------------------------------------------
    def _stage_all(self, X, g, p):
        theta = g[: self.ntheta]
        L = self.links(X, g)
        d = jnp.asarray(self.stage_data)
        return jax.vmap(self.stage_fn, in_axes=(0, 0, None, None, 0))(X, L, theta, p, d)

    def objective(self, z, p) -> jnp.ndarray:
        X, g = self.split(z)
        f, _ = self._stage_all(X, g, p)
        F, _ = self.bnd_fn(X[0], g, p)
        return jnp.sum(f) + F

    def constraints(self, z, p) -> jnp.ndarray:
        X, g = self.split(z)
        _, C = self._stage_all(X, g, p)
        _, b = self.bnd_fn(X[0], g, p)
        return jnp.concatenate([C.reshape(-1), b])

    def stage_constraints(self, z, p):
        """(C (K, ncs), b (ncb,))."""
        X, g = self.split(z)
        _, C = self._stage_all(X, g, p)
        return C, self.bnd_fn(X[0], g, p)[1]

    def evaluate(self, z, p):
        """(objective, flat constraints) in one pass over the stages."""
        X, g = self.split(z)
        f, C = self._stage_all(X, g, p)
        F, b = self.bnd_fn(X[0], g, p)
        return jnp.sum(f) + F, jnp.concatenate([C.reshape(-1), b])

    def gradient(self, z, p) -> jnp.ndarray:
        return jax.grad(self.objective)(z, p)

    def lagrangian(self, z, y, sigma, p) -> jnp.ndarray:
        return sigma * self.objective(z, p) + jnp.dot(y, self.constraints(z, p))

    # ---- stage blocks -----------------------------------------------------------------
    def stage_blocks(self, z, y, sigma, p, hessian: bool = True, pre=None,
                     compact: bool = False) -> StageBlocks:  # fmt: skip
        """Dense per-stage derivative blocks at (z, multipliers y, objective weight sigma).

        Stage k, over its arguments w_k = [x_k, l_k, theta] (nw = nx + nlink + ntheta):
        the constraint Jacobian Jc (K, ncs, nw), cost gradient gf (K, nw), and the Hessian
        of sigma f + y_k . c, H (K, nw, nw). Boundary, over [x_0, g]: Jb, gF, Hb.
        ``pre``: ``blocks_pre`` at the same arguments (Hessian case), computed apart.
        ``compact``: H may come as its parts (a :class:`StageHessian`, where ``blocks_fn``
        gives one; the solver's case), else it is the dense array.
        """
        if self.blocks_fn is not None:
            kw = {"pre": pre} if pre is not None else {}
            blk = self.blocks_fn(self, z, y, sigma, p, hessian, compact=compact, **kw)
            return blk if compact else blk._replace(H=dense_hessian(blk.H))
        if pre is not None:
            raise ValueError("stage_blocks: pre given, but the NLP has no blocks_fn")
        X, g = self.split(z)
        Ys, yb = y[: self.K * self.ncs].reshape(self.K, self.ncs), y[self.K * self.ncs :]
        L = self.links(X, g)
        theta = g[: self.ntheta]
        W = jnp.concatenate([X, L, jnp.broadcast_to(theta, (self.K, self.ntheta))], 1)
        d = jnp.asarray(self.stage_data)
        nx, nl = self.nx, self.nlink

        def fc(w, pp, dd):
            return self.stage_fn(w[:nx], w[nx : nx + nl], w[nx + nl :], pp, dd)

        def lag(w, yk, pp, dd):
            f, c = fc(w, pp, dd)
            return sigma * f + jnp.dot(yk, c)

        def one(w, yk, dd):
            Jc = jax.jacfwd(lambda w: fc(w, p, dd)[1])(w)
            gf = jax.grad(lambda w: fc(w, p, dd)[0])(w)
            H = jax.hessian(lag)(w, yk, p, dd) if hessian else jnp.zeros((0, 0), w.dtype)
            return Jc, gf, H

        Jc, gf, H = jax.vmap(one)(W, Ys, d)
        wb = jnp.concatenate([X[0], g])

        def fb(w):
            return self.bnd_fn(w[:nx], w[nx:], p)

        Jb = jax.jacfwd(lambda w: fb(w)[1])(wb)
        gF = jax.grad(lambda w: fb(w)[0])(wb)
        if hessian:
            Hb = jax.hessian(lambda w: sigma * fb(w)[0] + jnp.dot(yb, fb(w)[1]))(wb)
        else:
            Hb = jnp.zeros((0, 0), wb.dtype)
        return StageBlocks(Jc, gf, H, Jb, gF, Hb)

    # ---- flat sparse structure ------------------------------------------------------
    @property
    def blocks_jit(self):
        """``stage_blocks`` compiled once per NLP object (shared by every user)."""
        f = self.__dict__.get("_blocks_jit")
        if f is None:
            f = jax.jit(self.stage_blocks, static_argnames="hessian")
            object.__setattr__(self, "_blocks_jit", f)
        return f

    def sparsity(self, p, seed: int = 0) -> Sparsity:
        """Fixed sparsity patterns of the constraint Jacobian and the Hessian's lower
        triangle, from the structural nonzeros of the stage blocks (union over random
        points, so no entry is lost to an accidental zero)."""
        rng = np.random.default_rng(seed)
        masks = None
        for _ in range(3):
            z = rng.uniform(-1, 1, self.n) * 0.5 + 0.1
            y = rng.normal(size=self.m)
            pp = jax.tree_util.tree_map(lambda a: a * (1 + 0.1 * rng.normal()), p)
            blk = self.blocks_jit(z, y, 1.0, pp, hessian=True)
            mk = [np.asarray(b) != 0 for b in (blk.Jc, blk.H, blk.Jb, blk.Hb)]
            masks = mk if masks is None else [a | b for a, b in zip(masks, mk, strict=True)]
        Jc_m, H_m, Jb_m, Hb_m = masks
        Jc_m = Jc_m.any(axis=0, keepdims=True).repeat(self.K, 0)  # same pattern every stage
        H_m = H_m.any(axis=0, keepdims=True).repeat(self.K, 0)
        return _build_sparsity(self, Jc_m, H_m, Jb_m, Hb_m)


@jax.tree_util.register_pytree_node_class
class StageHessian:
    """The stages' Hessians H (K, nw, nw) kept as their nonzero parts, for NLPs whose
    stage Hessian is mostly zeros (the gait's: two node blocks and the step time's row in a
    361 x 361 matrix): dense blocks on the diagonal, ``blocks[b]`` (K, size, size) on rows
    and columns ``start[b] .. start[b] + size`` of each stage's argument (they may overlap:
    the parts add), and one whole row and column, ``line`` (K, nw) at index ``t`` (its
    diagonal entry counted once; the blocks must not cover t). A pytree: scaling,
    ``jnp.where`` and vmap act on the parts. ``dense()`` is the (K, nw, nw) array; the
    solver reads one stage at a time (:meth:`stage`) and multiplies by parts
    (:meth:`matvec`), so the whole matrix is never formed (10.4 MB a Digit gait)."""

    def __init__(self, blocks, start, line, t: int, nw: int):
        self.blocks, self.line = tuple(blocks), line
        self.start, self.t, self.nw = tuple(int(s) for s in start), int(t), int(nw)
        if len(self.start) != len(self.blocks):
            raise ValueError("StageHessian: one start per block")

    def tree_flatten(self):
        return (self.blocks, self.line), (self.start, self.t, self.nw)

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(children[0], aux[0], children[1], *aux[1:])

    @property
    def shape(self):
        return (*self.line.shape[:-1], self.nw, self.nw)

    @property
    def dtype(self):
        return self.line.dtype

    def _assemble(self, blocks, line):
        """Dense from one stage's parts, or (leading axes) several stages' at once."""
        lead = line.shape[:-1]
        H = jnp.zeros((*lead, self.nw, self.nw), line.dtype)
        for B, s in zip(blocks, self.start, strict=True):
            n = B.shape[-1]
            H = H.at[..., s : s + n, s : s + n].add(B)
        t = self.t
        H = H.at[..., t, :].add(line).at[..., :, t].add(line)
        return H.at[..., t, t].add(-line[..., t])

    def dense(self) -> jnp.ndarray:
        """(K, nw, nw)."""
        return self._assemble(self.blocks, self.line)

    def stage_parts(self, k, read=None):
        """Stage k's parts (blocks, line), for :meth:`sub`; ``read(a, k)`` reads stage k
        of a part (default a[k])."""
        read = read or (lambda a, k: a[k])
        return [read(B, k) for B in self.blocks], read(self.line, k)

    def stage(self, k, read=None) -> jnp.ndarray:
        """Stage k's (nw, nw); ``read`` as in :meth:`stage_parts`."""
        return self._assemble(*self.stage_parts(k, read))

    def sub(self, parts, rows: slice, cols: slice) -> jnp.ndarray:
        """H[rows, cols] of one stage from its parts (:meth:`stage_parts`), built from the
        parts that meet it only (the KKT code reads a stage's blocks this way: a coupling
        block of the gait's is a piece of T's row, not a 361 x 361 assembly)."""
        blocks, line = parts
        r0, r1, _ = rows.indices(self.nw)
        c0, c1, _ = cols.indices(self.nw)
        out = jnp.zeros((r1 - r0, c1 - c0), line.dtype)
        for B, s in zip(blocks, self.start, strict=True):
            n = B.shape[-1]
            a0, a1, b0, b1 = max(r0, s), min(r1, s + n), max(c0, s), min(c1, s + n)
            if a0 < a1 and b0 < b1:
                out = out.at[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0].add(
                    B[a0 - s : a1 - s, b0 - s : b1 - s])  # fmt: skip
        t = self.t
        if c0 <= t < c1:
            out = out.at[:, t - c0].add(line[r0:r1])
        if r0 <= t < r1:
            out = out.at[t - r0, :].add(line[c0:c1])
            if c0 <= t < c1:
                out = out.at[t - r0, t - c0].add(-line[t])
        return out

    def sum_stages(self) -> jnp.ndarray:
        """(nw, nw): the sum over the stages."""
        return self._assemble([B.sum(0) for B in self.blocks], self.line.sum(0))

    def matvec(self, V: jnp.ndarray) -> jnp.ndarray:
        """(K, nw): every stage's H_k times V[k] (V (K, nw))."""
        out = jnp.zeros_like(V)
        for B, s in zip(self.blocks, self.start, strict=True):
            n = B.shape[-1]
            out = out.at[:, s : s + n].add(jnp.einsum("kij,kj->ki", B, V[:, s : s + n]))
        t, L = self.t, self.line
        out = out + L * V[:, t : t + 1]
        return out.at[:, t].add(jnp.sum(L * V, 1) - L[:, t] * V[:, t])


def dense_hessian(H) -> jnp.ndarray:
    """A StageBlocks.H as the (K, nw, nw) array (itself if it is one)."""
    return H.dense() if isinstance(H, StageHessian) else H


class StageBlocks(NamedTuple):
    Jc: jnp.ndarray  # (K, ncs, nw)
    gf: jnp.ndarray  # (K, nw)
    H: jnp.ndarray  # (K, nw, nw), or its parts (StageHessian: stage_blocks(compact=True))
    Jb: jnp.ndarray  # (ncb, nx + ng)
    gF: jnp.ndarray  # (nx + ng,)
    Hb: jnp.ndarray  # (nx + ng, nx + ng)
    hs: jnp.ndarray | None = None  # () a factor on H and Hb, applied where they are read
    # (the solver's Hessian-free polish steps: hs = 0 without a zeroed copy of H)


@dataclasses.dataclass(frozen=True)
class Sparsity:
    """Flat patterns and the gathers that produce their values from stage blocks."""

    jac_rows: np.ndarray
    jac_cols: np.ndarray
    jac_src_stage: np.ndarray  # indices into Jc.ravel()
    jac_src_bnd: np.ndarray  # indices into Jb.ravel()
    hess_rows: np.ndarray  # unique lower-triangle entries
    hess_cols: np.ndarray
    hess_src_stage: np.ndarray  # indices into H.ravel() ...
    hess_dst_stage: np.ndarray  # ... summed into these entries
    hess_src_bnd: np.ndarray
    hess_dst_bnd: np.ndarray

    @property
    def nnz_jac(self) -> int:
        return len(self.jac_rows)

    @property
    def nnz_hess(self) -> int:
        return len(self.hess_rows)


def _stage_columns(nlp: StageNLP, k: int) -> np.ndarray:
    """Flat variable index of each entry of stage k's argument w_k = [x_k, l_k, theta]."""
    x = k * nlp.nx + np.arange(nlp.nx)
    base_g = nlp.K * nlp.nx
    if k < nlp.K - 1:
        link = (k + 1) * nlp.nx + np.arange(nlp.nlink)
    else:
        link = base_g + np.asarray(nlp.link_g, int)
    theta = base_g + np.arange(nlp.ntheta)
    return np.concatenate([x, link, theta])


def _build_sparsity(nlp: StageNLP, Jc_m, H_m, Jb_m, Hb_m) -> Sparsity:
    K, ncs, nw = Jc_m.shape
    cols_all = np.stack([_stage_columns(nlp, k) for k in range(K)])  # (K, nw)
    kk, rr, ww = np.nonzero(Jc_m)
    jac_rows = [kk * ncs + rr]
    jac_cols = [cols_all[kk, ww]]
    src_stage = np.ravel_multi_index((kk, rr, ww), Jc_m.shape)
    wb_cols = np.concatenate([np.arange(nlp.nx), nlp.K * nlp.nx + np.arange(nlp.ng)])
    br, bw = np.nonzero(Jb_m)
    jac_rows.append(K * ncs + br)
    jac_cols.append(wb_cols[bw])
    src_bnd = np.ravel_multi_index((br, bw), Jb_m.shape)
    # Hessian: map every block entry to its (row >= col) flat position, then dedupe
    kh, ih, jh = np.nonzero(H_m)
    r1, c1 = cols_all[kh, ih], cols_all[kh, jh]
    keep1 = r1 >= c1
    i2, j2 = np.nonzero(Hb_m)
    r2, c2 = wb_cols[i2], wb_cols[j2]
    keep2 = r2 >= c2
    rows = np.concatenate([r1[keep1], r2[keep2]])
    cols = np.concatenate([c1[keep1], c2[keep2]])
    key = rows.astype(np.int64) * nlp.n + cols
    uniq, inv = np.unique(key, return_inverse=True)
    n1 = int(keep1.sum())
    return Sparsity(
        jac_rows=np.concatenate(jac_rows),
        jac_cols=np.concatenate(jac_cols),
        jac_src_stage=src_stage,
        jac_src_bnd=src_bnd,
        hess_rows=uniq // nlp.n,
        hess_cols=uniq % nlp.n,
        hess_src_stage=np.ravel_multi_index((kh, ih, jh), H_m.shape)[keep1],
        hess_dst_stage=inv[:n1],
        hess_src_bnd=np.ravel_multi_index((i2, j2), Hb_m.shape)[keep2],
        hess_dst_bnd=inv[n1:],
    )


class FlatFunctions(NamedTuple):
    """Jitted flat evaluations for sparse solvers: all take (z, p) [+ y, sigma]."""

    objective: Callable
    gradient: Callable
    constraints: Callable
    jacobian: Callable  # values on Sparsity.jac_rows / jac_cols
    hessian: Callable  # (z, y, sigma, p) -> values on Sparsity.hess_rows / hess_cols


def flat_functions(nlp: StageNLP, sp: Sparsity) -> FlatFunctions:
    """Flat evaluations; derivative values are gathered (numpy) from the compiled blocks."""
    ny = nlp.m
    n_h = sp.nnz_hess

    def jac(z, p):
        blk = nlp.blocks_jit(z, jnp.zeros(ny), 0.0, p, hessian=False)
        Jc, Jb = np.asarray(blk.Jc).reshape(-1), np.asarray(blk.Jb).reshape(-1)
        return np.concatenate([Jc[sp.jac_src_stage], Jb[sp.jac_src_bnd]])

    def hess(z, y, sigma, p):
        blk = nlp.blocks_jit(z, y, sigma, p, hessian=True)
        H, Hb = np.asarray(blk.H).reshape(-1), np.asarray(blk.Hb).reshape(-1)
        out = np.bincount(sp.hess_dst_stage, H[sp.hess_src_stage], minlength=n_h)
        return out + np.bincount(sp.hess_dst_bnd, Hb[sp.hess_src_bnd], minlength=n_h)

    return FlatFunctions(
        jax.jit(nlp.objective), jax.jit(nlp.gradient), jax.jit(nlp.constraints), jac, hess
    )
