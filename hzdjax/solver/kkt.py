"""The interior-point KKT system on a StageNLP's stage structure: assembly, block
factorisation, solves, and the matrix-vector products the solver needs. No dense matrix of
the whole problem is ever formed; time and memory grow linearly with the number of stages.

Notation:
  stage k's argument w_k = [x_k (nx), l_k (nlink), theta (ntheta)] (see StageNLP);
  boundary argument wb = [x_0 (nx), g (ng)];
  the KKT matrix, unknowns u = [dz, dy]::

      [ W + Sigma + dw I    J^T ] [dz]   [r_z]
      [ J                   -D  ] [dy] = [r_y]

  ordered in blocks B_k = [x_k, y_k] (size nb = nx + ncs, k = 0 .. K-1) and a final block
  G = [g, y_b] (size nG = ng + ncb). B_k couples to B_{k+1} only through the link columns
  x_{k+1}[:nlink] (C_k, (nb, nlink)) and to G through theta, the final link and the boundary
  (E_k, (nb, nG)): block tridiagonal plus an arrowhead. Elimination runs k = 0 .. K-1
  (Schur complements S_k = A_kk - fill, LU with partial pivoting per block), then G; or
  (``factor(..., elimination="two_ended")``, the GPU's default through IpmOptions) from both
  ends of the chain at once, two stages a batched LU (:func:`_order`). Each
  stage's blocks are assembled inside the elimination from its derivative blocks, so the
  assembled KKT matrix is never stored: only its factor. The factor keeps the pivots' LU and,
  of the couplings, only the fill the elimination adds to E_k's link rows (nlink x nG a
  stage); the solves rebuild C_k and E_k from the derivative blocks, which the solver holds
  anyway (refinement, curvature test): a stored E_k would be K x nb x nG (11 MB a Digit gait).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental.layout import Layout, with_layout_constraint

from hzdjax.collocation.nlp import StageBlocks, StageHessian, StageNLP
from hzdjax.solver import lu as blocked_lu
from hzdjax.xla_cpu import after

LU_METHODS = ("lapack", "blocked")  # the stage pivots' LU and coupling solve (factor's lu)
# the stage chain's elimination order (factor's elimination): from the first stage, or from
# both ends at once (a shorter chain of dependent LUs; see _order)
ELIMINATIONS = ("forward", "two_ended")


class Factor(NamedTuple):
    lu: jnp.ndarray  # (K, nb, nb) LU of the Schur pivots S_k
    perm: jnp.ndarray  # (K, nb) their row permutations (_lu)
    fill: jnp.ndarray  # (K, nlink, nG) the fill of earlier eliminations in E_k's link rows
    G_lu: jnp.ndarray  # (nG, nG) LU of the final Schur complement
    G_perm: jnp.ndarray
    neg: jnp.ndarray  # () the KKT matrix's negative eigenvalues (-1: not counted)


class TwoEndedFactor(NamedTuple):
    """The factor of the two-ended elimination (``factor(..., elimination="two_ended")``)."""

    # per stage in elimination order (_order): the pair steps' (pair step i at 2i: stage i,
    # at 2i + 1: stage K - 1 - i), then the middle stages' (written after the pair loop:
    # apart, else XLA copies the whole stack to write them into it)
    lu: jnp.ndarray  # (2P, nb, nb) LU of the Schur pivots S_k
    perm: jnp.ndarray  # (2P, nb) their row permutations (_lu)
    fill: jnp.ndarray  # (2P, nlink, nG) the fill of E_k: from its left neighbour (added to
    # its link rows) or, in the backward chain, its right one (times C_k) (see factor)
    lu_m: jnp.ndarray  # (K - 2P, nb, nb) the middle stages'
    perm_m: jnp.ndarray
    fill_m: jnp.ndarray  # (K - 2P, nlink, nG) from the left neighbour
    fill_r: jnp.ndarray  # (nlink, nG) the backward chain's fill of the last middle stage
    G_lu: jnp.ndarray  # (nG, nG) LU of the final Schur complement
    G_perm: jnp.ndarray
    neg: jnp.ndarray  # () the KKT matrix's negative eigenvalues (-1: not counted)


# ---- flat <-> stage views -------------------------------------------------------------
def stage_args(nlp: StageNLP, z: jnp.ndarray):
    """Flat z -> (Wst (K, nw) stage arguments, wb (nx + ng,) boundary argument)."""
    X, g = nlp.split(z)
    L = nlp.links(X, g)
    theta = jnp.broadcast_to(g[: nlp.ntheta], (nlp.K, nlp.ntheta))
    return jnp.concatenate([X, L, theta], 1), jnp.concatenate([X[0], g])


def scatter(nlp: StageNLP, V: jnp.ndarray, vb: jnp.ndarray) -> jnp.ndarray:
    """Adjoint of :func:`stage_args`: sum stage-argument vectors V (K, nw) and a boundary
    vector vb (nx + ng,) into a flat (n,) vector."""
    nx, nl, K = nlp.nx, nlp.nlink, nlp.K
    X = V[:, :nx]
    X = X.at[1:, :nl].add(V[:-1, nx : nx + nl])
    X = X.at[0].add(vb[:nx])
    g = vb[nx:]
    g = g.at[jnp.asarray(nlp.link_g, int)].add(V[K - 1, nx : nx + nl])
    g = g.at[: nlp.ntheta].add(V[:, nx + nl :].sum(0))
    return jnp.concatenate([X.reshape(-1), g])


def jac_vec(nlp: StageNLP, blk: StageBlocks, dz: jnp.ndarray) -> jnp.ndarray:
    Wd, wbd = stage_args(nlp, dz)
    return jnp.concatenate([jnp.einsum("kcw,kw->kc", blk.Jc, Wd).reshape(-1), blk.Jb @ wbd])


def jacT_vec(nlp: StageNLP, blk: StageBlocks, y: jnp.ndarray) -> jnp.ndarray:
    Ys, yb = y[: nlp.K * nlp.ncs].reshape(nlp.K, nlp.ncs), y[nlp.K * nlp.ncs :]
    return scatter(nlp, jnp.einsum("kcw,kc->kw", blk.Jc, Ys), blk.Jb.T @ yb)


def hess_vec(nlp: StageNLP, blk: StageBlocks, dz: jnp.ndarray) -> jnp.ndarray:
    Wd, wbd = stage_args(nlp, dz)
    H = blk.H
    HW = H.matvec(Wd) if isinstance(H, StageHessian) else jnp.einsum("kvw,kw->kv", H, Wd)
    return _hs(blk, scatter(nlp, HW, blk.Hb @ wbd))


def _hs(blk: StageBlocks, x):
    """x (read from H or Hb) times the blocks' Hessian factor ``hs`` (None: 1)."""
    return x if blk.hs is None else blk.hs * x


def gradient(nlp: StageNLP, blk: StageBlocks) -> jnp.ndarray:
    return scatter(nlp, blk.gf, blk.gF)


# ---- assembly and factorisation ------------------------------------------------------
def _final_block(nlp: StageNLP, blk: StageBlocks, dgd, dbd) -> jnp.ndarray:
    """The final block G = [g, y_b] before any elimination."""
    K, nx, nl, nt, ng = nlp.K, nlp.nx, nlp.nlink, nlp.ntheta, nlp.ng
    Hb, Jb = _pinned(blk.Hb), blk.Jb
    il, it = slice(nx, nx + nl), slice(nx + nl, nx + nl + nt)
    link, th = jnp.asarray(nlp.link_g, int), jnp.arange(nt)
    H, Hl = blk.H, _StageH(blk, K - 1, scaled=False)  # hs: on G's Hessian part, below
    Hsum = H.sum_stages() if isinstance(H, StageHessian) else H.sum(0)
    G = jnp.zeros((ng + nlp.ncb, ng + nlp.ncb), Hb.dtype)
    G = G.at[th[:, None], th[None, :]].add(Hsum[it, it])
    G = G.at[link[:, None], link[None, :]].add(Hl[il, il])
    G = G.at[link[:, None], th[None, :]].add(Hl[il, it])
    G = G.at[th[:, None], link[None, :]].add(Hl[it, il])
    G = _hs(blk, G.at[:ng, :ng].add(Hb[nx:, nx:]))  # the Hessian's part, all in G[:ng, :ng]
    G = G.at[ng:, :ng].set(Jb[:, nx:])
    G = G.at[:ng, ng:].set(Jb[:, nx:].T)
    return G + jnp.diag(jnp.concatenate([dgd, -dbd]))


def _index_op(a, k, axis):
    return jax.lax.dynamic_index_in_dim(a, k, axis, keepdims=False)


def _update_op(a, x, k, axis):
    return jax.lax.dynamic_update_index_in_dim(a, x, k, axis)


def _pair_index_op(a, k, axis):
    return jax.lax.dynamic_slice_in_dim(a, 2 * k, 2, axis)


def _pair_update_op(a, x, k, axis):
    return jax.lax.dynamic_update_slice_in_dim(a, x, 2 * k, axis)


@functools.cache
def _along(op, axis: int):
    """``op(*arrays, k, axis)`` (a dynamic index or update at a traced scalar k) batched as
    itself one axis further in when k is the same for the whole batch.

    jax batches ``dynamic_index_in_dim`` / ``dynamic_update_index_in_dim`` over batched
    arrays as a gather / scatter indexed on a non-leading axis, and XLA's GPU compiler
    canonicalises such a gather by first transposing the whole operand (H and Jc: 17 MB a
    Digit gait, at the solver's peak, measured on an H200 with jaxlib 0.11.2). With an index
    per point (k batched) it stays the gather / scatter."""

    def f(*args):
        return op(*args, axis)

    fn = jax.custom_batching.custom_vmap(f)

    @fn.def_vmap
    def _(axis_size, in_batched, *args):
        if not any(in_batched):
            return fn(*args), False
        k = args[-1]
        arrays = [a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a)))
                  for a, b in zip(args[:-1], in_batched[:-1], strict=True)]  # fmt: skip
        if in_batched[-1]:
            return jax.vmap(f)(*arrays, k), True
        return _along(op, axis + 1)(*arrays, k), True  # custom_vmap's batch axis is first

    return fn


def _index_along(axis: int):
    """``a[k]`` along ``axis``, read in place under vmap (:func:`_along`)."""
    return _along(_index_op, axis)


def _update_along(axis: int):
    """``a`` with ``a[k]`` along ``axis`` replaced by ``x``, written in place under vmap
    (:func:`_along`)."""
    return _along(_update_op, axis)


class _StageH:
    """Stage k's Hessian block, read by sub-blocks (``Hk[rows, cols]``, slices), times the
    blocks' factor ``hs`` if ``scaled``: from the dense stack, stage k read in place
    (:func:`_index_along`) and sliced; from a :class:`StageHessian`, only the parts that
    meet the sub-block (no assembly of the whole stage block)."""

    def __init__(self, blk: StageBlocks, k, scaled: bool = True):
        self.blk, self.scaled, H = blk, scaled, blk.H
        read = lambda a, k: _pinned(_index_along(0)(a, k))  # noqa: E731
        self.parts = H.stage_parts(k, read) if isinstance(H, StageHessian) else read(H, k)

    def __getitem__(self, idx):
        rows, cols = idx
        H = self.blk.H
        x = H.sub(self.parts, rows, cols) if isinstance(H, StageHessian) else self.parts[idx]
        return _hs(self.blk, x) if self.scaled else x


def _stage(blk: StageBlocks, k):
    """Stage k's derivative blocks (H_k, Jc_k), indexed in place (:func:`_index_along`): as
    scanned inputs, a vmapped batch's H and Jc (batch-major) would first be copied whole
    into stage-major order. Both are read in their own (row-major) layout (:func:`_pinned`);
    H_k as a :class:`_StageH`, read by sub-blocks."""
    return _StageH(blk, k), _pinned(_index_along(0)(blk.Jc, k))


def _lu(S):
    """LU with partial pivoting of S (batched over its leading axes): (LU, perm), the row
    permutation made once here (jax.scipy's ``lu_solve`` makes it from the pivots at every
    call: ~40 kernels an iteration on a GPU, 6.2 of 285 ms, H200 2026-12-25)."""
    LU, _, perm = jax.lax.linalg.lu(S)
    return LU, perm


def _lu_solve_one(LU, perm, x):
    x = x[perm, :]
    x = jax.lax.linalg.triangular_solve(LU, x, left_side=True, lower=True, unit_diagonal=True)
    return jax.lax.linalg.triangular_solve(LU, x, left_side=True, lower=False)


@jax.jit  # as jax.scipy's: its trace is made once per shape, not at every call site
def _lu_solve(LU, perm, b):
    """S^-1 b from :func:`_lu`'s factor: jax.scipy's ``lu_solve`` with the permutation
    given (the same operations); b a vector or columns, with LU's leading axes."""
    vec = LU.ndim == b.ndim + 1
    f = _lu_solve_one
    for _ in range(LU.ndim - 2):
        f = jax.vmap(f)
    x = f(LU, perm, b[..., None] if vec else b)
    return x[..., 0] if vec else x


def _pinned(x):
    """x in row-major layout: the pivots' LU (LAPACK / cuSOLVER getrf) takes its operand in
    column-major layout, and XLA's GPU layout assignment carried that back through the
    stage's slice to the whole of H and Jc, transposing both in every factorisation (17 MB
    a Digit gait at the solver's peak, H200, jaxlib 0.11.2): pinned, only the stage's small
    pivot is transposed."""
    return with_layout_constraint(x, Layout(tuple(range(x.ndim))))


def _Hb(blk: StageBlocks):
    """The boundary block of H as the factorisation reads it (:func:`_hs`, :func:`_pinned`)."""
    return _hs(blk, _pinned(blk.Hb))


def _couplings(nlp: StageNLP, blk: StageBlocks, Hk, Jk, prev_lt, k):
    """Stage k's couplings before any elimination: C_k (nb, nlink) to the next stage's link
    columns and E_k (nb, nG) to the final block, from its derivative blocks and the previous
    stage's link-theta block of H (zero for k = 0)."""
    K, nx, nl, nt, ng = nlp.K, nlp.nx, nlp.nlink, nlp.ntheta, nlp.ng
    ncs, nG = nlp.ncs, nlp.ng + nlp.ncb
    ix, il, it = slice(0, nx), slice(nx, nx + nl), slice(nx + nl, nx + nl + nt)
    first, last = (k == 0).astype(Jk.dtype), (k == K - 1).astype(Jk.dtype)
    link, th = jnp.asarray(nlp.link_g, int), jnp.arange(nt)
    to_link = jnp.concatenate([Hk[ix, il], Jk[:, il]], 0)  # the stage's link columns
    C = (1.0 - last) * to_link  # the next stage's, or (last stage) the final block's
    Et = jnp.concatenate([Hk[ix, it].at[:nl].add(prev_lt), Jk[:, it]], 0)  # theta columns
    E = jnp.zeros((nx + ncs, nG), Jk.dtype).at[:, th].set(Et)
    E = E.at[:, link].add(last * to_link)
    E = E.at[:nx, :ng].add(first * _Hb(blk)[:nx, nx:])
    E = E.at[:nx, ng:].add(first * blk.Jb[:, :nx].T)
    return C, E


def _prev_link(nlp: StageNLP, blk: StageBlocks, k):
    """The previous stage's link-link and link-theta blocks of H (zero for k = 0)."""
    nx, nl, nt = nlp.nx, nlp.nlink, nlp.ntheta
    Hp = _StageH(blk, jnp.maximum(k - 1, 0))
    il, it = slice(nx, nx + nl), slice(nx + nl, nx + nl + nt)
    return jnp.where(k > 0, Hp[il, il], 0.0), jnp.where(k > 0, Hp[il, it], 0.0)


def _stage_kkt(nlp: StageNLP, blk: StageBlocks, Hk, Jk, dxd, dyd, k):
    """Stage k's KKT blocks (A_k, C_k, E_k) from its derivative blocks (Hk, Jk), its
    diagonals, and the previous stage's link blocks of H."""
    nx, nl = nlp.nx, nlp.nlink
    prev_ll, prev_lt = _prev_link(nlp, blk, k)
    first = (k == 0).astype(Jk.dtype)
    Hxx = Hk[:nx, :nx] + jnp.diag(dxd) + first * _Hb(blk)[:nx, :nx]
    Hxx = Hxx.at[:nl, :nl].add(prev_ll)
    Jx = Jk[:, :nx]
    A = jnp.block([[Hxx, Jx.T], [Jx, -jnp.diag(dyd)]])
    return (A, *_couplings(nlp, blk, Hk, Jk, prev_lt, k))


def _solve_couplings(nlp: StageNLP, blk: StageBlocks, fill, k, back=False, fill_r=None):
    """Stage k's C_k and E_k as the factorisation eliminated with them: E_k with the fill
    of its left neighbour in its link rows, or (``back``, a stage of the backward chain)
    C_k times the fill of its right neighbour; ``fill_r``: both (the last middle stage)."""
    k = jnp.asarray(k)
    Hk, Jk = _stage(blk, k)
    C, E = _couplings(nlp, blk, Hk, Jk, _prev_link(nlp, blk, k)[1], k)
    if back:
        return C, E + C @ fill
    E = E.at[: nlp.nlink].add(fill)
    return C, E if fill_r is None else E + C @ fill_r


def _order(K: int):
    """The elimination order: P = (K - 1) // 2 pair steps, step i eliminating stage i (the
    forward chain, from the first stage) and stage K - 1 - i (the backward chain, from the
    last) in one batched LU; then the middle stages P .. K - 1 - P (one or two) forward, the
    last of them taking both chains' fill. Every pivot is a Schur complement of the same
    symmetric matrix, the stages only eliminated in another order: the dependent chain of
    LUs is P + K - 2P long (Digit, K = 10: 6) instead of K."""
    P = (K - 1) // 2
    return P, list(range(P, K - P))


def factor(
    nlp: StageNLP,
    blk: StageBlocks,
    dz_diag,
    dy_diag,
    inertia: bool = False,
    lu: str = "lapack",
    elimination: str = "forward",
) -> Factor | TwoEndedFactor:
    """Assemble and factorise the KKT system stage by stage (each stage's blocks are built
    inside the elimination, so the assembled matrix never exists whole: only the factor).
    dz_diag (n,) = Sigma + dw is added to the primal diagonal, -dy_diag (m,) (= -D) to the
    dual diagonal. ``inertia``: also count the matrix's negative eigenvalues (``Factor.neg``)
    as those of the symmetric Schur pivots S_k and of the final block (Haynsworth's inertia
    additivity), by their eigenvalues: what IPOPT's inertia correction reads off MUMPS's
    LDL^T; the KKT matrix has the right inertia when ``neg`` is m (each block's count on a
    congruent, equilibrated copy: :func:`_negatives`). ``lu``: the pivots' LU and coupling
    solve, "lapack" (``jax.lax.linalg``'s) or "blocked" (:mod:`hzdjax.solver.lu`'s, for a
    GPU): the same factor and solutions to rounding. ``elimination``: "forward" (stage 0 to
    K - 1, then the final block) or "two_ended" (from both ends of the chain at once,
    :func:`_order`; "lapack" only); the same solutions to rounding. :func:`solve` reads
    either factor."""
    if lu not in LU_METHODS:
        raise ValueError(f"kkt.factor: lu one of {LU_METHODS}, got {lu!r}")
    if elimination not in ELIMINATIONS:
        raise ValueError(f"kkt.factor: elimination one of {ELIMINATIONS}, got {elimination!r}")
    if elimination == "two_ended":
        if lu != "lapack":
            raise ValueError(f"kkt.factor: elimination 'two_ended' takes lu 'lapack', got {lu!r}")
        return _factor_two_ended(nlp, blk, dz_diag, dy_diag, inertia)
    return _factor_forward(nlp, blk, dz_diag, dy_diag, inertia, lu == "blocked")


def _diagonals(nlp: StageNLP, blk: StageBlocks, dz_diag, dy_diag):
    """The stages' (K, nx) primal and (K, ncs) dual diagonals, and the final block G0 with
    its own (:func:`factor`)."""
    K, nx, ncs = nlp.K, nlp.nx, nlp.ncs
    dxd, dgd = dz_diag[: K * nx].reshape(K, nx), dz_diag[K * nx :]
    dyd, dbd = dy_diag[: K * ncs].reshape(K, ncs), dy_diag[K * ncs :]
    return dxd, dyd, _final_block(nlp, blk, dgd, dbd)


def _factor_forward(nlp: StageNLP, blk: StageBlocks, dz_diag, dy_diag, inertia, blocked):
    """:func:`factor` from the first stage to the last (``blocked``: the blocked LU)."""
    K, nx, nl, ncs = nlp.K, nlp.nx, nlp.nlink, nlp.ncs
    dxd, dyd, G0 = _diagonals(nlp, blk, dz_diag, dy_diag)
    nG = G0.shape[0]

    put = _update_along(0)

    def body(carry, inp):
        fill_A, fill_E, G, stacks = carry
        dx, dy, k = inp
        Hk, Jk = _stage(blk, k)
        A, C, E = _stage_kkt(nlp, blk, Hk, Jk, dx, dy, k)
        S = A.at[:nl, :nl].add(fill_A)
        E = E.at[:nl].add(fill_E)
        CE = jnp.concatenate([C, E], 1)
        if blocked:  # the LU and the coupling solve (nlink + nG columns)
            LU, piv = blocked_lu.lu_factor(S)
            X = blocked_lu.lu_solve(LU, piv, CE)
            perm = jax.lax.linalg.lu_pivots_to_permutation(piv, piv.shape[-1])
        else:
            LU, perm = _lu(S)
            X = _lu_solve(LU, perm, CE)
        XC, XE = X[:, :nl], X[:, nl:]
        stacks = tuple(put(a, x, k) for a, x in zip(stacks, (LU, perm, fill_E), strict=True))
        # the next pivot's link block and coupling; the final block
        carry = (-C.T @ XC, -C.T @ XE, G - E.T @ XE, stacks)
        return carry, _negatives(S, X) if inertia else jnp.asarray(0)

    # the factor's stacks are written in place in the loop's carry (batch-major under vmap,
    # as the solves read them: as the scan's outputs they would be stage-major, and copied
    # whole into batch-major order and back, 2 x 13.6 MB a Digit gait)
    dt, nb = G0.dtype, nx + ncs
    stacks = (jnp.zeros((K, nb, nb), dt), jnp.zeros((K, nb), jnp.int32),
              jnp.zeros((K, nl, nG), dt))  # fmt: skip
    init = (jnp.zeros((nl, nl), dt), jnp.zeros((nl, nG), dt), G0, stacks)
    xs = (dxd, dyd, jnp.arange(K))
    (_, _, G, (lu, perm, fill)), neg = jax.lax.scan(body, init, xs)
    G_lu, G_perm = _lu(G)
    neg = neg.sum() + _negatives(G, G_lu) if inertia else jnp.asarray(-1)
    return Factor(lu, perm, fill, G_lu, G_perm, neg)


def _factor_two_ended(nlp: StageNLP, blk: StageBlocks, dz_diag, dy_diag, inertia):
    """:func:`factor` from both ends of the stage chain at once (:func:`_order`).

    A forward stage k passes on to stage k + 1 the fill -C_k^T S_k^-1 [C_k, E_k] (its link
    rows); a backward stage j passes on to stage j - 1 the fill -C_{j-1} (S_j^-1)_l [I_l, E_j]
    (rows l: the link columns through which B_{j-1} couples to B_j), of rank nlink: only the
    nlink x nlink and nlink x nG factors are carried and stored, and applied through C_{j-1}."""
    K, nx, nl, ncs = nlp.K, nlp.nx, nlp.nlink, nlp.ncs
    dxd, dyd, G0 = _diagonals(nlp, blk, dz_diag, dy_diag)
    nG = G0.shape[0]
    dt, nb = G0.dtype, nx + ncs
    P, middle = _order(K)
    eye_l = jnp.eye(nb, nl, dtype=dt)  # [I_l; 0]: the link rows
    put2 = _along(_pair_update_op, 0)

    def pivot(k, fl, fr):
        """Stage k's Schur pivot S, coupling C and E with the fills fl = (A, E) of its left
        neighbour (link rows) and fr of its right one (through C); None: no fill."""
        k = jnp.asarray(k)
        Hk, Jk = _stage(blk, k)
        A, C, E = _stage_kkt(nlp, blk, Hk, Jk, dxd[k], dyd[k], k)
        if fl is not None:
            A, E = A.at[:nl, :nl].add(fl[0]), E.at[:nl].add(fl[1])
        if fr is not None:
            A, E = A + C @ fr[0] @ C.T, E + C @ fr[1]
        return A, C, E

    def count(S, dep):
        return _negatives(S, dep) if inertia else jnp.asarray(0)

    def pair(carry, i):
        fl, fr, G, stacks = carry
        kf, kb = i, K - 1 - i
        Sf, Cf, Ef = pivot(kf, fl, None)
        Sb, _, Eb = pivot(kb, None, fr)
        lu, perm = _lu(jnp.stack([Sf, Sb]))  # one batched LU for both chains
        R = jnp.stack([Cf, eye_l])  # the coupling to the next stage in each chain's order
        E = jnp.stack([Ef, Eb])
        # S^-1 [R, E], then a barrier on the products (with it and the middle stages' barrier
        # of then removed, the CPU's analysis of the step program gave 58.8 against 57.4 MB
        # a gait of temporaries, 2026-12-25)
        X = _lu_solve(lu, perm, jnp.concatenate([R, E], 2))
        FA, XE = -jnp.einsum("pbi,pbj->pij", R, X[..., :nl]), X[..., nl:]
        FE, dG = -jnp.einsum("pbi,pbj->pij", R, XE), jnp.einsum("pbi,pbj->ij", E, XE)
        FE, dG, lu, E = jax.lax.optimization_barrier((FE, dG, lu, E))
        G = G - dG
        stored = (_pinned(lu), perm, jnp.stack([fl[1], fr[1]]))  # both stages in one slab: in place
        stacks = tuple(_pinned(put2(a, x, i)) for a, x in zip(stacks, stored, strict=True))
        carry = ((FA[0], FE[0]), (FA[1], FE[1]), G, stacks)
        return carry, count(jnp.stack([Sf, Sb]), X)  # both in one call

    # the factor's stacks are written in place in the loop's carry (batch-major under vmap,
    # as the solves read them: as the scan's outputs they would be stage-major, and copied
    # whole into batch-major order and back, 2 x 13.6 MB a Digit gait)
    stacks = (jnp.zeros((2 * P, nb, nb), dt), jnp.zeros((2 * P, nb), jnp.int32),
              jnp.zeros((2 * P, nl, nG), dt))  # fmt: skip
    zero = (jnp.zeros((nl, nl), dt), jnp.zeros((nl, nG), dt))
    carry = (zero, zero, G0, stacks)
    neg = jnp.asarray(0)
    if P:
        carry, negs = jax.lax.scan(pair, carry, jnp.arange(P))
        neg = negs.sum()
    fl, fr, G, (lu_s, perm_s, fill_s) = carry
    # the middle stages (one or two) in a loop of their own, one copy of their code: each
    # takes its left neighbour's fill, the last also the backward chain's (fr, zero for the
    # others); each solves its couplings [C, E] (the last's C part unused)
    nm = len(middle)
    put = _update_along(0)

    def mid_body(carry, inp):
        fl, G, neg, stacks = carry
        j, k, last = inp
        S, C, E = pivot(k, fl, jax.tree.map(lambda a: jnp.where(last, a, 0.0), fr))
        lu, perm = _lu(S)
        X = _lu_solve(lu, perm, jnp.concatenate([C, E], 1))
        stacks = tuple(put(a, x, j) for a, x in zip(stacks, (lu, perm, fl[1]), strict=True))
        fl = (-C.T @ X[:, :nl], -C.T @ X[:, nl:])
        return (fl, G - E.T @ X[:, nl:], neg + count(S, X), stacks), None

    mstacks = (jnp.zeros((nm, nb, nb), dt), jnp.zeros((nm, nb), jnp.int32),
               jnp.zeros((nm, nl, nG), dt))  # fmt: skip
    xs = (jnp.arange(nm), jnp.asarray(middle), jnp.arange(nm) == nm - 1)
    (_, G, neg, (lu_m, perm_m, fill_m)), _ = jax.lax.scan(mid_body, (fl, G, neg, mstacks), xs)
    G_lu, G_perm = _lu(G)
    neg = neg + _negatives(G, G_lu) if inertia else jnp.asarray(-1)
    return TwoEndedFactor(lu_s, perm_s, fill_s, lu_m, perm_m, fill_m, fr[1], G_lu, G_perm, neg)


def _negatives(S: jnp.ndarray, dep: jnp.ndarray) -> jnp.ndarray:
    """Negative eigenvalues of the symmetric S (its symmetric part; or of each of a stack
    of them, summed), counted once ``dep`` is made (the pivot's LAPACK calls before this
    one: two at once can hang jaxlib 0.10's CPU runtime, hzdjax.xla_cpu), on the
    congruent D S D, D = diag(1 / sqrt(row max |S_ij|)), which has the same inertia
    (Sylvester's law) and entries of magnitude <= 1. Unscaled, the count was noise late in a
    solve: a stage's pivot has more constraint rows than state columns (Digit: 220 and 192),
    so some of its eigenvalues are the equality rows' -delta_c (1e-10), while the barrier's
    Sigma grows like 1 / mu (|S| ~ 1e9 at mu 1e-9): eigvalsh's error eps |S| then exceeds
    1e-10 and their signs flip at random (on 0.39 m at 0.44 m/s: a regularisation at every
    one of the last 30 iterations, where IPOPT needs none)."""
    S = after(S, dep)
    d = 1.0 / jnp.sqrt(jnp.maximum(jnp.abs(S).max(-1), 1e-300))
    S = d[..., :, None] * S * d[..., None, :]
    return jnp.sum(jnp.linalg.eigvalsh(0.5 * (S + jnp.swapaxes(S, -1, -2))) < 0)


def solve(nlp: StageNLP, blk: StageBlocks, fac: Factor | TwoEndedFactor, r: jnp.ndarray):
    """Solve the KKT system factored by ``factor(nlp, blk, ...)`` for a right-hand side
    r = [r_z (n), r_y (m)] (flat order): forward substitution in the factor's elimination
    order, then back substitution in the reverse order."""
    # every LAPACK call of the solve after the factorisation's last (its final block's
    # LU): the forward substitution could otherwise start beside it, and two LAPACK calls
    # at once can hang jaxlib 0.10's CPU runtime (hzdjax.xla_cpu; tests/test_ipm.py)
    r = after(after(r, fac.G_lu), fac.neg)  # neg: the inertia's last eigenvalues, if any
    if isinstance(fac, TwoEndedFactor):
        return _solve_two_ended(nlp, blk, fac, r)
    return _solve_forward(nlp, blk, fac, r)


def _split_rhs(nlp: StageNLP, r: jnp.ndarray):
    """A flat right-hand side [r_z, r_y] -> the stages' (K, nb) rows and the final block's."""
    K, nx, ncs, n = nlp.K, nlp.nx, nlp.ncs, nlp.n
    rz, ry = r[:n], r[n:]
    R = jnp.concatenate([rz[: K * nx].reshape(K, nx), ry[: K * ncs].reshape(K, ncs)], 1)
    return R, jnp.concatenate([rz[K * nx :], ry[K * ncs :]])


def _join_solution(nlp: StageNLP, U: jnp.ndarray, uG: jnp.ndarray) -> jnp.ndarray:
    """The stages' (K, nb) and the final block's solution -> flat [dz, dy]."""
    nx = nlp.nx
    dz = jnp.concatenate([U[:, :nx].reshape(-1), uG[: nlp.ng]])
    dy = jnp.concatenate([U[:, nx:].reshape(-1), uG[nlp.ng :]])
    return jnp.concatenate([dz, dy])


def _solve_forward(nlp: StageNLP, blk: StageBlocks, fac: Factor, r: jnp.ndarray):
    K, nl = nlp.K, nlp.nlink
    R, rG = _split_rhs(nlp, r)

    def stage(k):  # the factor's stage k, read in place (see factor)
        lu, perm, fill = (_index_along(0)(a, k) for a in fac[:3])
        return (lu, perm), _solve_couplings(nlp, blk, fill, k)

    def fwd(carry, inp):
        fill_r, rG = carry
        rk, k = inp
        lp, (C, E) = stage(k)
        rk = rk.at[:nl].add(fill_r)
        xr = _lu_solve(*lp, rk)
        return (-C.T @ xr, rG - E.T @ xr), rk

    ks = jnp.arange(K)
    (_, rG), Rm = jax.lax.scan(fwd, (jnp.zeros(nl, r.dtype), rG), (R, ks))
    uG = _lu_solve(fac.G_lu, fac.G_perm, rG)

    def bwd(u_next_link, inp):
        rk, k = inp
        lp, (C, E) = stage(k)
        uk = _lu_solve(*lp, rk - C @ u_next_link - E @ uG)
        return uk[:nl], uk

    _, U = jax.lax.scan(bwd, jnp.zeros(nl, r.dtype), (Rm, ks), reverse=True)
    return _join_solution(nlp, U, uG)


def _solve_two_ended(nlp: StageNLP, blk: StageBlocks, fac: TwoEndedFactor, r: jnp.ndarray):
    K, nx, ncs, nl = nlp.K, nlp.nx, nlp.ncs, nlp.nlink
    R, rG = _split_rhs(nlp, r)
    P, middle = _order(K)
    get = _index_along(0)

    def pair(i):  # pair step i's factor (both stages) and couplings, read in place
        lu, perm, fill = (_pinned(_along(_pair_index_op, 0)(a, i)) for a in fac[:3])
        f = _solve_couplings(nlp, blk, fill[0], i)
        b = _solve_couplings(nlp, blk, fill[1], K - 1 - i, back=True)
        return (lu, perm), f, b

    def fwd(carry, i):
        ff, fb, rG = carry
        kf, kb = i, K - 1 - i
        lp, (Cf, Ef), (Cb, Eb) = pair(i)
        rf = get(R, kf).at[:nl].add(ff)
        rb = get(R, kb) + Cb @ fb
        x = _lu_solve(*lp, jnp.stack([rf, rb]))  # both chains in one batched solve
        carry = (-Cf.T @ x[0], -x[1, :nl], rG - Ef.T @ x[0] - Eb.T @ x[1])
        return carry, jnp.stack([rf, rb])

    zero = jnp.zeros(nl, r.dtype)
    carry, Rm = (zero, zero, rG), None
    if P:
        carry, Rm = jax.lax.scan(fwd, carry, jnp.arange(P))
    ff, fb, rG = carry
    nm = len(middle)
    upd = _update_along(0)

    def mid_stage(j, k, last):  # a middle stage's factor and couplings, read in place
        lp = (get(fac.lu_m, j), get(fac.perm_m, j))
        fr = jnp.where(last, fac.fill_r, 0.0)
        return lp, _solve_couplings(nlp, blk, get(fac.fill_m, j), k, fill_r=fr)

    def mfwd(carry, inp):
        ff, rG = carry
        j, k, last = inp
        lp, (C, E) = mid_stage(j, k, last)
        rk = get(R, k).at[:nl].add(ff) + jnp.where(last, C @ fb, 0.0)
        xr = _lu_solve(*lp, rk)
        return (-C.T @ xr, rG - E.T @ xr), rk

    xs = (jnp.arange(nm), jnp.asarray(middle), jnp.arange(nm) == nm - 1)
    (ff, rG), Rmid = jax.lax.scan(mfwd, (ff, rG), xs)
    uG = _lu_solve(fac.G_lu, fac.G_perm, rG)

    def mbwd(carry, inp):
        vf, vb, U = carry
        j, k, last, rk = inp
        lp, (C, E) = mid_stage(j, k, last)
        uk = _lu_solve(*lp, rk - E @ uG - jnp.where(last, 0.0, C @ vf))
        return (uk[:nl], jnp.where(last, C.T @ uk, vb), upd(U, uk, k)), None

    U = jnp.zeros((K, nx + ncs), r.dtype)
    (vf, vb, U), _ = jax.lax.scan(mbwd, (zero, zero, U), (*xs, Rmid), reverse=True)

    if P:

        def bwd(carry, inp):
            vf, vb, U = carry
            rm, i = inp
            kf, kb = i, K - 1 - i
            lp, (Cf, Ef), (Cb, Eb) = pair(i)
            b = jnp.stack([rm[0] - Cf @ vf - Ef @ uG, rm[1].at[:nl].add(-vb) - Eb @ uG])
            u = _lu_solve(*lp, b)
            U = upd(upd(U, u[0], kf), u[1], kb)
            return (u[0, :nl], Cb.T @ u[1], U), None

        (_, _, U), _ = jax.lax.scan(bwd, (vf, vb, U), (Rm, jnp.arange(P)), reverse=True)
    return _join_solution(nlp, U, uG)


def matvec(nlp: StageNLP, blk: StageBlocks, dz_diag, dy_diag, u: jnp.ndarray) -> jnp.ndarray:
    """The KKT matrix times u = [dz, dy], from the derivative blocks (for refinement)."""
    dz, dy = u[: nlp.n], u[nlp.n :]
    top = hess_vec(nlp, blk, dz) + dz_diag * dz + jacT_vec(nlp, blk, dy)
    return jnp.concatenate([top, jac_vec(nlp, blk, dz) - dy_diag * dy])


def dense(nlp: StageNLP, blk: StageBlocks, dz_diag, dy_diag) -> np.ndarray:
    """The whole KKT matrix as a dense array (tests and diagnostics only)."""
    n = nlp.n + nlp.m
    f = jax.jit(lambda u: matvec(nlp, blk, dz_diag, dy_diag, u))
    return np.stack([np.asarray(f(e)) for e in np.eye(n)], 1)
