"""Where an iteration's device time goes: the split driver's programs for the Digit grid
(11 x 11, one batch), a few iterations from the generic guess to get past the start, then
each program timed alone (pre parts and step, blocked after each) and a few iterations
under jax's profiler (the Python tracer off). The device's kernel events are summed by
program, by kernel and by HLO instruction, and each instruction is named by the JAX
operation and source line XLA's compiled text gives it (its metadata), summed by source
line too: the table says which lines of hzdjax the card spends its time on. Kernels that XLA
ran inside CUDA graphs (command buffers) are matched to their fusions by name; cuBLAS's and
cuSOLVER's kernels there stay unattributed ("?"): ``XLA_FLAGS=--xla_gpu_enable_command_buffer=``
runs every kernel on its own (slower, but each with its instruction).

    python benchmarks/gpu/iter_trace.py --warm 8 --iters 3 --out F.json [--elimination E]
      [--hessian-chunk 24] [--top 40]
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/: bench_solve

import bench_solve  # noqa: E402

from hzdjax.collocation import generic_guess_batch  # noqa: E402
from hzdjax.solver import ipm  # noqa: E402

# an instruction of XLA's compiled text and its metadata: name, op_name, stack frame
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?metadata=\{([^}]*)\}")
_META = re.compile(r'(\w+)=("(?:[^"\\]|\\.)*"|\S+)')
_TABLE_ROW = re.compile(r"^(\d+) (.*)$")


def _tables(text: str) -> dict:
    """The module's stack-frame tables (FileNames, FunctionNames, FileLocations,
    StackFrames: id -> value) of ``HloModule.to_string()``."""
    out, cur = {}, None
    for line in text.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            cur = out.setdefault(line, {})
        elif cur is not None and (m := _TABLE_ROW.match(line)):
            v = m.group(2)
            fields = {k: int(x) for k, x in re.findall(r"(\w+)=(-?\d+)", v)}
            cur[int(m.group(1))] = v.strip('"') if v.startswith('"') else fields
        elif not line.strip():
            cur = None
    return out


def instruction_sources(text: str) -> dict:
    """{instruction name: (op_name, "file:line function < caller's file:line")} of a
    compiled program's HLO module text (the fusions' own metadata, as XLA gives it; the
    source from the module's stack-frame tables where it has them)."""
    t = _tables(text)
    files, funcs = t.get("FileNames", {}), t.get("FunctionNames", {})
    locs, frames = t.get("FileLocations", {}), t.get("StackFrames", {})

    def where(fid, depth=2):
        parts = []
        while fid in frames and len(parts) < depth:
            loc = locs.get(frames[fid].get("file_location_id"), {})
            f = files.get(loc.get("file_name_id"), "?").rsplit("/hzdjax/", 1)[-1]
            fn = funcs.get(loc.get("function_name_id"), "?")
            parts.append(f"{f}:{loc.get('line', '?')} {fn}")
            # printed one above the frame's id (0: none), as this jaxlib's to_string does
            fid = frames[fid].get("parent_frame_id", 0) - 1
        return " < ".join(parts) or "?"

    out = {}
    for line in text.splitlines():
        m = _INSTR.match(line)
        if not m:
            continue
        meta = {k: v.strip('"') for k, v in _META.findall(m.group(2))}
        if "source_file" in meta:
            src = f"{meta['source_file'].rsplit('/hzdjax/', 1)[-1]}:{meta.get('source_line', '?')}"
        else:
            src = where(int(meta["stack_frame_id"])) if "stack_frame_id" in meta else "?"
        out[m.group(1)] = (meta.get("op_name", "?"), src)
    return out


def module_text(compiled) -> str:
    """A compiled program's HLO module text with its stack-frame tables (the executable's
    modules; ``as_text()`` where this jaxlib has no such accessor)."""
    try:
        return "\n".join(m.to_string() for m in compiled.runtime_executable().hlo_modules())
    except Exception:  # noqa: BLE001 (jaxlib's accessors vary across versions)
        return compiled.as_text()


def _instruction_of_kernel(kernel: str, src: dict) -> str | None:
    """The instruction of ``src`` (:func:`instruction_sources`) a kernel was generated
    from, by name (XLA names a fusion's kernel after it, "fusion.12" -> "fusion_12")."""
    if kernel in src:
        return kernel
    base, _, num = kernel.rpartition("_")
    return f"{base}.{num}" if num.isdigit() and f"{base}.{num}" in src else None


def device_events(log: str):
    """(name, microseconds, args) of every complete event on a device's lanes of the
    profile under ``log`` (processes whose name says GPU or TPU, not the host's)."""
    for path in glob.glob(f"{log}/**/*.trace.json.gz", recursive=True):
        d = json.load(gzip.open(path))
        evs = d["traceEvents"] if isinstance(d, dict) else d
        names = {e["pid"]: e.get("args", {}).get("name", "") for e in evs
                 if e.get("ph") == "M" and e.get("name") == "process_name"}  # fmt: skip
        dev = {p for p, n in names.items() if ("GPU" in n or "TPU" in n) and "ost" not in n}
        for e in evs:
            if e.get("ph") == "X" and e.get("pid") in dev:
                yield e.get("name", ""), float(e.get("dur", 0)), e.get("args", {})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    bench_solve.grid_arguments(ap)
    ap.add_argument("--warm", type=int, default=8, help="iterations before the timing")
    ap.add_argument("--iters", type=int, default=3, help="iterations traced")
    ap.add_argument("--elimination", default="auto")
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--out", default=None)
    ap.add_argument("--save-hlo", default=None, metavar="DIR",
                    help="write each program's compiled HLO module text there (for the "
                    "kernels the trace could not attribute)")  # fmt: skip
    a = ap.parse_args()
    prob, P = bench_solve.grid_problem(a)
    o = ipm.IpmOptions(tol=1e-4, max_iter=500, elimination=a.elimination)
    solver = ipm.IpmSolver(prob.nlp, P[0], o)
    t0 = time.perf_counter()
    Z0 = jnp.asarray(generic_guess_batch(prob, P))
    Pd = jnp.asarray(P)
    t_guess = time.perf_counter() - t0
    (start, pre, stp), ct = solver._split_programs(o, Z0, Pd)
    print(f"{jax.devices()[0].device_kind}, jax {jax.__version__}, batch {len(P)}, "
          f"elimination {o.stage_elimination()}, hessian_chunk {a.hessian_chunk}: guesses "
          f"{t_guess:.1f} s, compile {ct['compile_s']:.1f} s", flush=True)  # fmt: skip
    st = jax.block_until_ready(start(Z0, Pd))
    for _ in range(a.warm):
        st = stp(st, pre(st, Pd), Pd)
    st = jax.block_until_ready(st)
    # each program alone, blocked after each: ms an iteration
    alone = collections.defaultdict(list)
    for _ in range(a.iters):
        parts = []
        for i, f in enumerate(pre):
            t = time.perf_counter()
            parts.append(jax.block_until_ready(f(st, Pd)))
            alone[f"pre{i}"].append(1e3 * (time.perf_counter() - t))
        t = time.perf_counter()
        st = jax.block_until_ready(stp(st, tuple(parts), Pd))
        alone["step"].append(1e3 * (time.perf_counter() - t))
    t = time.perf_counter()
    for _ in range(a.iters):
        st = stp(st, pre(st, Pd), Pd)
    jax.block_until_ready(st)
    per_iter = 1e3 * (time.perf_counter() - t) / a.iters
    running = int((np.asarray(st.status) == ipm.RUNNING).sum())
    print(f"ms an iteration, unblocked: {per_iter:.1f} (running {running} / {len(P)}); each "
          "program alone: " + ", ".join(f"{k} {np.median(v):.1f}" for k, v in alone.items()),
          flush=True)  # fmt: skip

    # each program traced alone (the programs' HLO names are not unique across them): the
    # pre parts at this state, then the step from their outputs
    parts = pre(st, Pd)
    runs = {**{f"pre{i}": (lambda f=f: f(st, Pd)) for i, f in enumerate(pre)},
            "step": lambda: stp(st, parts, Pd)}  # fmt: skip
    progs = {**{f"pre{i}": f for i, f in enumerate(pre)}, "step": stp}
    by_kernel, by_module, by_op, by_line, by_prim = (collections.Counter() for _ in range(5))
    count: collections.Counter = collections.Counter()
    op_name, sample = {}, []
    total = 0.0
    opts = jax.profiler.ProfileOptions()
    opts.python_tracer_level = 0
    for prog, run in runs.items():
        text = module_text(progs[prog])
        src = instruction_sources(text)
        if a.save_hlo:
            Path(a.save_hlo).mkdir(parents=True, exist_ok=True)
            (Path(a.save_hlo) / f"{prog}.hlo.txt").write_text(text)
        log = tempfile.mkdtemp(prefix=f"iter-trace-{prog}-")
        jax.block_until_ready(run())
        with jax.profiler.trace(log, profiler_options=opts):
            for _ in range(a.iters):
                jax.block_until_ready(run())
        for name, us, args in device_events(log):
            if len(sample) < 4:
                sample.append([prog, name, args])
            ms = us / 1e3 / a.iters
            total += ms
            hop = str(args.get("hlo_op", name))
            if hop not in src or hop.startswith("command_buffer"):
                # a kernel of a CUDA graph (XLA's command buffers) carries the graph's name
                # as its instruction: its fusion's own name is the kernel's, "." for "_N"
                hop = _instruction_of_kernel(name, src) or hop
            by_kernel[name[:90]] += ms
            by_module[prog] += ms
            key = (prog, hop)
            by_op[key] += ms
            count[key] += 1
            on, line = src.get(hop, ("?", "?"))
            op_name[key] = on
            by_line[line] += ms
            by_prim[on.rsplit("/", 1)[-1]] += ms
    print(f"device time an iteration (trace): {total:.1f} ms")
    print("by program: " + ", ".join(f"{k} {v:.1f}" for k, v in by_module.most_common()))
    print(f"device events' arguments (samples): {sample}")
    print(f"\n{'ms/it':>8}  JAX primitive (the instructions' op_name, last part)")
    for k, v in by_prim.most_common(a.top // 2):
        print(f"{v:>8.2f}  {k}")
    print(f"\n{'ms/it':>8}  source line (summed over its instructions)")
    for k, v in by_line.most_common(a.top):
        print(f"{v:>8.2f}  {k}")
    print(f"\n{'ms/it':>8} {'n':>4}  program / instruction  (JAX op)")
    for k, v in by_op.most_common(a.top):
        print(f"{v:>8.2f} {count[k] // a.iters:>4}  {k[0]}/{k[1]}  ({op_name[k][-110:]})")
    print(f"\n{'ms/it':>8}  kernel")
    for k, v in by_kernel.most_common(a.top // 2):
        print(f"{v:>8.2f}  {k}")
    if a.out:
        Path(a.out).write_text(json.dumps({
            "device": jax.devices()[0].device_kind, "jax": jax.__version__, "batch": len(P),
            "elimination": o.stage_elimination(), "hessian_chunk": a.hessian_chunk,
            "warm": a.warm, "iters": a.iters, "running_after": running,
            "compile_times": ct, "ms_per_iteration_unblocked": per_iter,
            "ms_alone": {k: v for k, v in alone.items()}, "device_ms_per_iteration": total,
            "by_program": dict(by_module), "event_samples": sample,
            "by_primitive": dict(by_prim.most_common(100)),
            "by_line": dict(by_line.most_common(200)),
            "by_op": [[k[0], k[1], v, count[k] // a.iters, op_name[k]]
                      for k, v in by_op.most_common(300)],
            "by_kernel": dict(by_kernel.most_common(100)),
        }, indent=1))  # fmt: skip
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
