"""Compile only the split driver's step program for Digit at batch B; print XLA's memory
analysis (per gait) and, with a dump folder, the peak's live values."""
import sys, time, os
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import hzdjax
from hzdjax.collocation import GaitConfig, GaitProblem
from hzdjax.solver import ipm

B = int(sys.argv[1]) if len(sys.argv) > 1 else 2
hc = int(os.environ.get("HC", "24"))
prob = GaitProblem(hzdjax.load_robot("digit"), GaitConfig(n_intervals=10, hessian_chunk=hc))
nlp = prob.nlp
o = ipm.IpmOptions(tol=1e-4, max_iter=500)
s = ipm.IpmSolver(nlp, None, o)
P = jnp.asarray(np.tile(np.asarray(prob.targets(0.3, 0.6)), (B, 1)))
Z0 = jnp.zeros((B, nlp.n))
Pd = s.P
start = s._batched(lambda z0, p: ipm._strong(ipm.init(nlp, Pd, z0, p, o)))
pres = [s._batched(lambda st, p, i=i: ipm.pre_blocks(nlp, p, st, i)) for i in range(len(nlp.blocks_pre))]
stp = s._batched(lambda st, pr, p: ipm.split_step(nlp, Pd, p, st, pr, o), batched=3)
t0 = time.time()
st = start.lower(Z0, P).out_info
infos = tuple(f.lower(st, P).out_info for f in pres)
lo = stp.lower(st, infos, P)
t1 = time.time()
c = lo.compile()
t2 = time.time()
m = c.memory_analysis()
mb = lambda x: x / 1e6 / B
print(f"lower {t1-t0:.1f} s compile {t2-t1:.1f} s; per gait MB: arg {mb(m.argument_size_in_bytes):.2f} "
      f"out {mb(m.output_size_in_bytes):.2f} temp {mb(m.temp_size_in_bytes):.2f}")
if len(sys.argv) > 2:
    open(sys.argv[2], "w").write(lo.as_text())
