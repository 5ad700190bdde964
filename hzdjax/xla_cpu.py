"""A check for a deadlock of jaxlib 0.10's CPU backend: LAPACK calls that may run at once.

jaxlib 0.10's LAPACK kernels (``lapack_*_ffi``: LU, SVD, triangular solves, eigenvalues...)
split a batched call into chunks on XLA's intra-op thread pool, which has one thread per
core, and wait for them on a pool thread. When as many such calls run at once as the pool
has threads (two on a 2-core machine), every thread waits and none is left to run a chunk:
the process hangs with every thread idle (measured here: the generic guesses of a 3 x 3
Digit grid hung in 9 of 14 runs, gdb showing the pool's two threads in an SVD and
an LU, 2026-12-25; jaxlib 0.11 runs the chunks inline). XLA runs independent instructions of
a program concurrently, so a program is safe when its LAPACK calls are ordered by data
dependence: :func:`concurrent_lapack` finds the pairs that are not, in a compiled program's
HLO text (``jax.jit(f).lower(...).compile().as_text()``), for tests of the CPU programs.
"""

from __future__ import annotations

import re

_HEADER = re.compile(r"^(?:ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_CALLED = re.compile(r"\b(?:calls|body|condition|to_apply|true_computation|false_computation)"
                     r"=%?([\w.\-]+)")  # fmt: skip
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")
_TARGET = re.compile(r'custom_call_target="([^"]+)"')
_NAME = re.compile(r"%?([\w.\-]+)")


def _balanced(s: str, i: int) -> int:
    """Index just past the parenthesis group opening at s[i]."""
    depth = 0
    for j in range(i, len(s)):
        depth += {"(": 1, ")": -1}.get(s[j], 0)
        if depth == 0:
            return j + 1
    raise ValueError(f"unbalanced parentheses in HLO line: {s[:120]!r}")


def _parse(hlo: str) -> dict:
    """{computation: {instruction: (operands, called computations, lapack target)}}."""
    comps: dict[str, dict] = {}
    entry, cur = None, None
    for line in hlo.splitlines():
        if cur is None:
            m = _HEADER.match(line)
            if m and "=" not in line.split("{")[0].split("(")[0]:
                cur = comps.setdefault(m.group(1), {})
                if line.startswith("ENTRY"):
                    entry = m.group(1)
            continue
        if line.strip() == "}":
            cur = None
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        name, rhs = m.groups()
        i = _balanced(rhs, 0) if rhs.startswith("(") else rhs.index(" ")  # skip the type
        k = rhs.index("(", i)
        args = rhs[k + 1 : _balanced(rhs, k) - 1]
        attrs = rhs[_balanced(rhs, k) :]
        called = _CALLED.findall(attrs)
        for group in _BRANCHES.findall(attrs):
            called += _NAME.findall(group)
        target = _TARGET.search(attrs)
        lapack = target.group(1) if target and target.group(1).startswith("lapack_") else None
        cur[name] = (_NAME.findall(args), called, lapack)
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")
    return comps


def _ancestors(instrs: dict, n: str, memo: dict) -> set:
    """The instructions of ``instrs`` that instruction ``n`` depends on (memoised)."""
    if n not in memo:
        seen, stack = set(), [o for o in instrs[n][0] if o in instrs]
        while stack:
            o = stack.pop()
            if o not in seen:
                seen.add(o)
                stack += [p for p in instrs[o][0] if p in instrs]
        memo[n] = seen
    return memo[n]


def concurrent_lapack(hlo: str) -> list[tuple[str, str]]:
    """The pairs of instructions, each a LAPACK call or an instruction whose computations
    make one (a while loop, a call, a fusion), of one computation with neither depending
    on the other: the pairs XLA's CPU runtime may run at the same time. Empty: every
    LAPACK call of the program runs after the one before it."""
    comps = _parse(hlo)
    memo: dict[str, bool] = {}

    def has_lapack(comp: str) -> bool:
        if comp not in memo:
            memo[comp] = False  # no recursion in HLO; guards a malformed text
            memo[comp] = any(lap or any(has_lapack(c) for c in called if c in comps)
                             for _, called, lap in comps[comp].values())  # fmt: skip
        return memo[comp]

    pairs = []
    for comp, instrs in comps.items():
        bearing = [n for n, (_, called, lap) in instrs.items()
                   if lap or any(has_lapack(c) for c in called if c in comps)]  # fmt: skip
        if len(bearing) < 2:
            continue
        memo_anc: dict[str, set] = {}
        for i, a in enumerate(bearing):
            for b in bearing[i + 1 :]:
                if a not in _ancestors(instrs, b, memo_anc) and b not in _ancestors(
                    instrs, a, memo_anc
                ):
                    pairs.append((f"{comp}/{a}", f"{comp}/{b}"))
    return pairs


def after(x, dep):
    """``x``, computed only once ``dep`` is: ``x + 0 * dep[0]``, a data dependence that
    orders two LAPACK calls (above). XLA keeps the product of a float with zero because it
    is not zero for an infinite or NaN ``dep`` (and then neither is the result: a non-finite
    factor gives a non-finite solve either way); a product with a flag known to be finite
    (``0 * isfinite(dep[0])``) it folds away, and ``jax.lax.optimization_barrier`` does not
    survive XLA's CPU pipeline (both tried, 2026-12-25)."""
    import jax.numpy as jnp

    return x + jnp.zeros((), x.dtype) * jnp.ravel(dep)[0].astype(x.dtype)
