"""Compile and run time of a gait NLP's node derivatives, by how they are differentiated.

    python benchmarks/bench_node_derivs.py [--robot digit] [--batch 4] [--modes hess revfwd]
        [--check] [--ops] [--out F.json]

The split driver's node-derivative program (``GaitProblem._node_blocks``, the first of
``StageNLP.blocks_pre``) is most of the solver's XLA compilation, and on a GPU its compile is
the cold run's critical path (benchmarks/README.md). This compiles, from an empty
compilation cache, each variant of that program's work for every node of a batch of gaits
(all nodes vmapped, then the batch), and times one run:

- ``primal``: the node rows alone; ``jac``: their Jacobian (``jax.jacfwd``); ``grad``: the
  rows and the gradient of y . rows (``jax.vjp``): the first-order parts;
- ``hess``: what the solver does, the Jacobian and the Hessian of y . rows in one forward
  pass over (rows, the y-weighted gradient), tangents ``--hessian-chunk`` at a time
  (forward over reverse, ``_jacfwd_chunked``);
- ``hess0``: the same with every tangent at once;
- ``revfwd``: the Jacobian by ``jax.jacfwd`` and the Hessian's columns H v as gradients of
  y . (J v) (reverse over forward), every tangent at once.

``--check``: the Hessians and Jacobians of every variant against ``hess``'s at the point.
``--ops``: also count each variant's StableHLO operations, by the hzdjax source line they
come from (the lowered text with its locations): the table's ``ops`` column and, in the
JSON, the lines with the most (how the 2026-12-24 pointer-jumping kinematics and vectorised
loop closures were found: benchmarks/README.md).
Each variant compiles in a process of its own (one core each: XLA compiles a program on
one). Prints a table, writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

MODES = ("primal", "jac", "grad", "hess", "hess0", "revfwd")


def hzdjax_locator(text: str):
    """f(loc ref) -> the innermost hzdjax file:line of that debug location in a lowered
    program's StableHLO text (``as_text(debug_info=True)``), or None (jax's own, constants,
    helpers outlined as functions)."""
    import re

    locs = dict(re.findall(r"^#(loc\d+) = loc\((.*)\)$", text, re.M))

    def hzdjax_line(ref: str, depth: int = 0) -> str | None:
        s = locs.get(ref, "")
        hit = re.search(r'"[^"]*hzdjax/([^"]+)":(\d+)', s)
        if hit:
            return f"{hit.group(1)}:{hit.group(2)}"
        for sub in re.findall(r"#(loc\d+)", s) if depth < 30 else ():
            found = hzdjax_line(sub, depth + 1)
            if found:
                return found
        return None

    return hzdjax_line


def ops_by_line(text: str, top: int = 15) -> tuple[int, list]:
    """(number of operations, [(hzdjax file:line, operations)] most first) of a lowered
    program's StableHLO text with its debug locations (``as_text(debug_info=True)``): each
    operation goes to the innermost hzdjax frame of its location ("?" where it has none:
    jax's own, constants, helpers outlined as functions)."""
    import collections
    import re

    hzdjax_line = hzdjax_locator(text)
    count, n = collections.Counter(), 0
    for line in text.splitlines():
        if not re.search(r'= "?(stablehlo|chlo)\.\w+', line):
            continue
        n += 1
        ref = re.search(r"loc\(#(loc\d+)\)\s*$", line)
        count[(hzdjax_line(ref.group(1)) if ref else None) or "?"] += 1
    return n, count.most_common(top)


def one(robot: str, batch: int, mode: str, chunk: int, check: str | None, ops=False) -> dict:
    """Compile and run ``mode`` in this process (an empty cache: HZDJAX_CACHE)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import hzdjax as hz
    from hzdjax.collocation import GaitConfig, GaitProblem
    from hzdjax.collocation.gait import _jacfwd_chunked, _with_weighted_gradient

    prob = GaitProblem(hz.load_robot(robot), GaitConfig(n_intervals=10, hessian_chunk=chunk))
    p = jnp.asarray(prob.targets(0.3, 0.6))
    nw, nr = prob.lay.size, prob.n_node_eq + prob.n_node_ineq

    def rows(w):
        return jnp.concatenate(prob._node(w, p))

    def node(w, y):
        both = _with_weighted_gradient(rows, y)
        if mode == "primal":
            return rows(w)
        if mode == "jac":
            return jax.jacfwd(rows)(w)
        if mode == "grad":
            return both(w)
        if mode == "hess":
            return _jacfwd_chunked(both, w, chunk)
        if mode == "hess0":
            return jax.jacfwd(both)(w)

        def hv(v):  # revfwd
            return jax.grad(lambda u: y @ jax.jvp(rows, (u,), (v,))[1])(w)

        return jax.jacfwd(rows)(w), jax.vmap(hv)(jnp.eye(nw, dtype=w.dtype))

    rng = np.random.default_rng(0)
    n_nodes = prob.nlp.K * prob.per_stage + 1
    W = jnp.asarray(0.1 * rng.normal(size=(batch, n_nodes, nw)))
    Y = jnp.asarray(rng.normal(size=(batch, n_nodes, nr)))
    f = jax.jit(jax.vmap(jax.vmap(node)))
    t0 = time.perf_counter()
    lo = f.lower(W, Y)
    t_lower = time.perf_counter() - t0
    n_ops, by_line = ops_by_line(lo.as_text(debug_info=True)) if ops else (None, None)
    t1 = time.perf_counter()
    c = lo.compile()
    t2 = time.perf_counter()
    out = jax.block_until_ready(c(W, Y))
    t3 = time.perf_counter()
    jax.block_until_ready(c(W, Y))
    t4 = time.perf_counter()
    m = c.memory_analysis()
    res = {"mode": mode, "lower_s": t_lower, "compile_s": t2 - t1, "run_s": t4 - t3,
           "first_run_s": t3 - t2, "ops": n_ops, "ops_by_line": by_line,
           "temp_mb_a_gait": (m.temp_size_in_bytes / batch / 1e6) if m else None}  # fmt: skip
    if check and mode in ("hess", "hess0", "revfwd"):
        J, H = out
        np.savez(f"{check}-{mode}.npz", J=np.asarray(J), H=np.asarray(H))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="digit")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--hessian-chunk", type=int, default=16)
    ap.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    ap.add_argument("--check", action="store_true", help="compare the Hessians with hess's")
    ap.add_argument("--ops", action="store_true",
                    help="count the StableHLO operations, by hzdjax source line")  # fmt: skip
    ap.add_argument("--out", default="node_derivs.json")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one mode, print JSON
    ap.add_argument("--tag", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        r = one(args.robot, args.batch, args.one, args.hessian_chunk, args.tag, args.ops)
        print("RESULT " + json.dumps(r))
        return
    import numpy as np

    modes = list(args.modes)
    if args.check and "hess" not in modes:
        modes.insert(0, "hess")
    rows, tmp = [], tempfile.mkdtemp(prefix="node_derivs-")
    for mode in modes:
        env = {**os.environ, "HZDJAX_CACHE": os.path.join(tmp, f"cache-{mode}")}
        cmd = [sys.executable, __file__, "--robot", args.robot, "--batch", str(args.batch),
               "--hessian-chunk", str(args.hessian_chunk), "--one", mode]  # fmt: skip
        if args.check:
            cmd += ["--tag", os.path.join(tmp, "d")]
        if args.ops:
            cmd += ["--ops"]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
        if p.returncode or not line:
            sys.exit(f"{mode}: failed (rc {p.returncode}):\n{p.stderr[-2000:]}")
        rows.append(json.loads(line[0][7:]))
        print(f"{mode:8s} lower {rows[-1]['lower_s']:6.1f} s  compile {rows[-1]['compile_s']:6.1f}"
              f" s  run {rows[-1]['run_s']:7.3f} s", flush=True)  # fmt: skip
    if args.check:
        ref = np.load(os.path.join(tmp, "d-hess.npz"))
        for r in rows:
            f = os.path.join(tmp, f"d-{r['mode']}.npz")
            if r["mode"] != "hess" and os.path.exists(f):
                d = np.load(f)
                r["max_abs_diff_J"] = float(np.abs(d["J"] - ref["J"]).max())
                r["max_abs_diff_H"] = float(np.abs(d["H"] - ref["H"]).max())
                r["max_abs_H"] = float(np.abs(ref["H"]).max())
    import jax

    print(f"\n{args.robot}, batch {args.batch}, hessian_chunk {args.hessian_chunk}, "
          f"{jax.devices()[0].device_kind}, jax {jax.__version__}")  # fmt: skip
    print(f"| {'variant':8s} | lower s | compile s | run s | temp MB a gait | max |dH| | ops |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        dh = r.get("max_abs_diff_H")
        t, dh = r["temp_mb_a_gait"], "" if dh is None else f"{dh:.1e}"
        print(f"| {r['mode']:8s} | {r['lower_s']:.1f} | {r['compile_s']:.1f} | {r['run_s']:.3f} "
              f"| {t if t is None else round(t, 1)} | {dh} | {r['ops'] or ''} |")  # fmt: skip
    for r in rows if args.ops else ():
        print(f"\n{r['mode']}: {r['ops']} operations; the source lines with the most:")
        for where, k in r["ops_by_line"]:
            print(f"  {k:6d}  {where}")
    with open(args.out, "w") as fh:
        meta = {"robot": args.robot, "batch": args.batch, "hessian_chunk": args.hessian_chunk,
                "device": jax.devices()[0].device_kind, "jax": jax.__version__,
                "date": time.strftime("%Y-%m-%dT%H:%M:%S")}  # fmt: skip
        json.dump({**meta, "variants": rows}, fh, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
