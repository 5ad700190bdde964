"""Where the blocked LU's compile time goes: jax's profiler around the lowering and
compilation of ``vmap(hzdjax.solver.lu.lu_factor)`` (one batch, one panel setting): XLA's
own trace events (its passes, autotuners, LLVM / PTX compilers) summed by name, the longest
printed and written as JSON; the Python tracer off.

    python benchmarks/gpu/lu_compile_trace.py --batch 121 --n 412 --spec 32:8 --out F.json
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import tempfile
import time

import jax
import jax.numpy as jnp

from hzdjax.solver import lu as blu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=121)
    ap.add_argument("--n", type=int, default=412)
    ap.add_argument("--spec", default="32:8", metavar="PANEL:WARPS")
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    panel, warps = (int(x) for x in a.spec.split(":"))
    f = jax.jit(jax.vmap(lambda A: blu.lu_factor(A, panel, warps=warps)))
    A = jax.ShapeDtypeStruct((a.batch, a.n, a.n), jnp.float64)
    log = tempfile.mkdtemp(prefix="lu-trace-")
    t = time.perf_counter()
    opts = jax.profiler.ProfileOptions()
    opts.python_tracer_level = 0  # XLA's events only (the Python tracer's fill the buffer)
    with jax.profiler.trace(log, create_perfetto_trace=True, profiler_options=opts):
        f.lower(A).compile()
    wall = time.perf_counter() - t
    agg: collections.Counter = collections.Counter()
    count: collections.Counter = collections.Counter()
    longest: dict = collections.defaultdict(list)  # name -> [(s, args)] of single events
    for path in glob.glob(f"{log}/**/*.trace.json.gz", recursive=True):
        d = json.load(gzip.open(path))
        for e in d["traceEvents"] if isinstance(d, dict) else d:
            name = e.get("name", "")
            if e.get("ph") == "X" and not name.startswith("$"):
                agg[name] += e.get("dur", 0) / 1e6
                count[name] += 1
                longest[name].append((e.get("dur", 0) / 1e6, e.get("args", {})))
    top = agg.most_common(a.top)
    print(f"{jax.devices()[0].device_kind}, jax {jax.__version__}: lower + compile of the "
          f"blocked LU, batch {a.batch}, n {a.n}, {a.spec}: {wall:.1f} s")  # fmt: skip
    print(f"{'s (summed)':>11} {'count':>6}  event")
    for name, s in top:
        print(f"{s:>11.2f} {count[name]:>6}  {name[:110]}")
    for name, _ in top[:6]:  # what the longest single events were (their arguments)
        for s, args in sorted(longest[name], key=lambda x: -x[0])[:4]:
            print(f"  {name[:40]}: {s:.2f} s {json.dumps(args)[:200]}")
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"device": jax.devices()[0].device_kind, "jax": jax.__version__,
                       "batch": a.batch, "n": a.n, "spec": a.spec, "wall_s": wall,
                       "events_s": {k: [v, count[k]] for k, v in top},
                       "longest": {k: sorted(longest[k], key=lambda x: -x[0])[:20]
                                   for k, _ in top[:10]}}, fh, indent=1)  # fmt: skip


if __name__ == "__main__":
    main()
