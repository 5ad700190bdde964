"""Compile only the split driver's step program for Digit at batch B (argv[1], default 2),
lowered from the other programs' output shapes, and print XLA's memory analysis per gait;
with argv[2], write the lowered program's text there. HC: hessian_chunk (default 24).
Run from the repository's root: ``python benchmarks/results/cpu-2026-12-25-parts/step_mem.py 4``
(with ``XLA_FLAGS=--xla_dump_to=DIR`` for the buffer assignment)."""

import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import hzdjax
from hzdjax.collocation import GaitConfig, GaitProblem
from hzdjax.solver import ipm

jax.config.update("jax_enable_x64", True)


def main() -> None:
    B = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    hc = int(os.environ.get("HC", "24"))
    cfg = GaitConfig(n_intervals=10, hessian_chunk=hc)
    prob = GaitProblem(hzdjax.load_robot("digit"), cfg)
    nlp = prob.nlp
    o = ipm.IpmOptions(tol=1e-4, max_iter=500)
    s = ipm.IpmSolver(nlp, None, o)
    P = jnp.asarray(np.tile(np.asarray(prob.targets(0.3, 0.6)), (B, 1)))
    Z0 = jnp.zeros((B, nlp.n))
    Pd = s.P
    start = s._batched(lambda z0, p: ipm._strong(ipm.init(nlp, Pd, z0, p, o)))
    pres = [s._batched(lambda st, p, i=i: ipm.pre_blocks(nlp, p, st, i))
            for i in range(len(nlp.blocks_pre))]  # fmt: skip
    stp = s._batched(lambda st, pr, p: ipm.split_step(nlp, Pd, p, st, pr, o), batched=3)
    t0 = time.time()
    st = start.lower(Z0, P).out_info
    infos = tuple(f.lower(st, P).out_info for f in pres)
    lo = stp.lower(st, infos, P)
    t1 = time.time()
    m = lo.compile().memory_analysis()
    t2 = time.time()
    mb = lambda x: x / 1e6 / B  # noqa: E731
    print(f"lower {t1 - t0:.1f} s compile {t2 - t1:.1f} s; per gait MB: "
          f"arg {mb(m.argument_size_in_bytes):.2f} out {mb(m.output_size_in_bytes):.2f} "
          f"temp {mb(m.temp_size_in_bytes):.2f}")  # fmt: skip
    if len(sys.argv) > 2:
        with open(sys.argv[2], "w") as f:
            f.write(lo.as_text())


if __name__ == "__main__":
    main()
