"""The scatters in the batched solver's programs, read op by op from their lowered StableHLO:
for each of the split driver's programs (start, the derivative programs pre0 .., the rest of
the iteration), how many scatters there are and, of the scatter-adds whose indices are not
declared unique (those XLA's GPU backend does with atomic adds: where an index repeats,
the order of its sum varies from run to run), the count by output shape and source line.

    python benchmarks/scatter_report.py [--robot digit] [--batch 3] [--out FILE.json]

By default it shows what :func:`hzdjax.model.spatial.take` leaves (``HZDJAX_DETERMINISTIC``
on, the default since 2026-12-24); with ``HZDJAX_DETERMINISTIC=0`` the plain gathers'
scatter-adds (lowering only, nothing is compiled or run; Digit: ~2 min on a 2-core CPU).
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_node_derivs import hzdjax_locator  # noqa: E402

import hzdjax  # noqa: E402
from hzdjax.collocation import GaitConfig, GaitProblem  # noqa: E402
from hzdjax.model.spatial import deterministic  # noqa: E402
from hzdjax.solver import ipm  # noqa: E402


def scatters(text: str) -> tuple[int, collections.Counter]:
    """(scatters, Counter of (output shape, our source line) of the scatter-adds whose
    indices are not declared unique) in a program's StableHLO text with debug info."""
    ours = hzdjax_locator(text)
    lines, n, racy, i = text.splitlines(), 0, collections.Counter(), 0
    while i < len(lines):
        if '"stablehlo.scatter"' not in lines[i]:
            i += 1
            continue
        j = i
        while not re.match(r"\s*\}\)\s*:", lines[j]):
            j += 1
        body, n = "\n".join(lines[i : j + 1]), n + 1
        if "stablehlo.add" in body and "unique_indices = true" not in body:
            shape = re.search(r"-> tensor<([0-9x]+)x\w+>", lines[j])
            ref = re.search(r"loc\(#(loc\d+)\)\s*$", lines[j])
            racy[(shape.group(1) if shape else "?", (ours(ref.group(1)) if ref else "") or "")] += 1
        i = j + 1
    return n, racy


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="digit")
    ap.add_argument("--intervals", type=int, default=10)
    ap.add_argument("--batch", type=int, default=3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    prob = GaitProblem(hzdjax.load_robot(args.robot), GaitConfig(n_intervals=args.intervals))
    P = np.stack([np.asarray(prob.targets(0.3, 0.6))] * args.batch)  # shapes are what count
    lowered = []
    compile_ = ipm._compile
    ipm._compile = lambda lo, opts=None: lowered.append(lo)  # lower only: keep the texts
    try:
        solver = ipm.IpmSolver(prob.nlp, P[0], split=True, tail=0)
        solver._split_programs(solver.options, jnp.zeros((args.batch, prob.nlp.n)), jnp.asarray(P))
    finally:
        ipm._compile = compile_
    names = ["start"] + [f"pre{i}" for i in range(len(lowered) - 2)] + ["step"]
    res = {"robot": args.robot, "batch": args.batch, "deterministic": deterministic(),
           "programs": {}}  # fmt: skip
    print(f"{args.robot}, batch {args.batch}, HZDJAX_DETERMINISTIC {deterministic()}")
    print(f"{'program':<8} {'scatters':>8} {'adds not declared unique':>25}  where (shape, source)")
    for name, lo in zip(names, lowered, strict=True):
        n, racy = scatters(lo.as_text(debug_info=True))
        by_site = {f"{s} {w}": c for (s, w), c in racy.items()}
        res["programs"][name] = {"scatters": n, "adds_not_unique": sum(racy.values()),
                                 "by_site": by_site}  # fmt: skip
        where = ", ".join(f"{c} x {s} {w or '(jax)'}" for (s, w), c in racy.most_common(6))
        print(f"{name:<8} {n:>8} {sum(racy.values()):>25}  {where}")
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
