"""Benchmark: the cost of one control step of ``hzdjax validate``'s batched rollout.

    PYTHONPATH=. python benchmarks/bench_validate_step.py LIBRARY --variant wbc
        [--gaits N] [--seconds 0.3] [--lock FILE] [--out path.json]

The library's converged gaits (the first ``--gaits``; default all) in one batch, as
``hzdjax validate`` rolls them out (:func:`hzdjax.sim.validate.rollout_inputs`, the
controller's defaults), for ``--seconds`` simulated seconds after an ahead-of-time compile;
reported: compile seconds, milliseconds per batch step (one control update and one physics
step of every gait), microseconds per gait step. Variants (``--variant``):

- ``pd``: the HZD output PD (``--controller pd``): the physics step and a cheap controller;
- ``wbc``: the walking QP (``--controller wbc``), QP options as ``make_wbc``'s defaults;
- ``wbc-lean``: the same with one refinement step per KKT solve and two Ruiz sweeps;
- ``wbc-iter0``: the QP built, scaled and reduced but no interior-point iteration (the
  controls are then wrong and the robots fall: a cost figure only);
- ``wbc-iter0-noscale``: as ``wbc-iter0`` without the Ruiz sweeps.

So ``wbc - wbc-iter0`` is the QP's iterations, ``wbc-iter0 - pd`` the QP's construction and
reduction, and ``pd`` the physics. On a GPU a batch of ~100 robots is latency-bound (kernel
launches inside ``while`` loops), so the per-batch-step figure is what sets the wall time of
a validation. ``--lock FILE``: variants started side by side (their compilation in parallel)
take turns on the device for the timing (an exclusive ``flock`` on FILE).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import fcntl  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
VARIANTS = ("pd", "wbc", "wbc-lean", "wbc-iter0", "wbc-iter0-noscale")


def _qp_options(variant: str):
    from hzdjax.sim.wbc import QP_DEFAULT as base

    return {
        "wbc": base,
        "wbc-lean": dataclasses.replace(base, refine=1, scaling_iters=2),
        "wbc-iter0": dataclasses.replace(base, max_iter=0),
        "wbc-iter0-noscale": dataclasses.replace(base, max_iter=0, scaling_iters=0),
    }[variant]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("library", help="a sweep folder with library.h5")
    ap.add_argument("--variant", default="wbc", choices=VARIANTS)
    ap.add_argument("--gaits", type=int, default=None, help="the first N converged gaits")
    ap.add_argument("--seconds", type=float, default=0.3, help="simulated s timed")
    ap.add_argument("--lock", default=None, help="flock this file around the timing")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if not a.seconds > 0:
        ap.error(f"--seconds: {a.seconds!r}: need a duration > 0")
    if a.gaits is not None and a.gaits < 1:
        ap.error(f"--gaits: {a.gaits!r}: need an integer >= 1")

    import jax
    import numpy as np

    import hzdjax
    from hzdjax.errors import HzdError
    from hzdjax.library import GaitLibrary
    from hzdjax.sim import rollout as ro
    from hzdjax.sim import validate as V

    hzdjax.enable_compilation_cache()
    t_start = time.perf_counter()

    def note(what):  # stage times on stderr: where a slow run spends its time
        print(f"[{time.perf_counter() - t_start:6.1f} s] {a.variant}: {what}", file=sys.stderr,
              flush=True)  # fmt: skip

    try:
        lib = GaitLibrary.load(Path(a.library))
    except HzdError as e:
        print(f"bench_validate_step: {e}", file=sys.stderr)
        return 2
    idx = np.flatnonzero(lib.table["status"] == "converged")[: a.gaits]
    if not len(idx):
        print(f"bench_validate_step: {a.library}: no converged gait", file=sys.stderr)
        return 2
    controller = "pd" if a.variant == "pd" else "wbc"
    defaults = (V.PLACEMENT_DEFAULT[controller], V.INTEGRAL_DEFAULT[controller])
    inp = V.rollout_inputs(lib, idx, V.PHASE_DEFAULT[controller], *defaults)
    sx = inp.setup
    step = None
    if controller == "wbc":
        from hzdjax.sim.wbc import make_wbc
        from hzdjax.sim.wbc_walk import make_walk_step

        step = make_walk_step(make_wbc(inp.robot, qp=_qp_options(a.variant)), sx.ctl)
    note(f"inputs of {len(idx)} gaits ready")
    perts = ro.stack([ro.nominal(inp.robot)])
    f = ro.make_rollout(sx, a.seconds, step=step)
    t0 = time.perf_counter()
    f.compile(inp.params, inp.qpos, inp.qvel, perts)
    compile_s = time.perf_counter() - t0
    note(f"compiled in {compile_s:.1f} s")
    steps = f.physics_steps
    lock = open(a.lock, "a") if a.lock else None
    if lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
    try:
        runs = []
        for _ in range(2):  # the first call also moves the inputs to the device
            t0 = time.perf_counter()
            jax.block_until_ready(f(inp.params, inp.qpos, inp.qvel, perts))
            runs.append(time.perf_counter() - t0)
            note(f"{steps} steps in {runs[-1]:.2f} s")
    finally:
        if lock:
            fcntl.flock(lock, fcntl.LOCK_UN)
    dev = jax.devices()[0]
    ms = 1e3 * runs[-1] / steps
    row = {
        "variant": a.variant, "gaits": len(idx), "physics_steps": steps,
        "compile_s": round(compile_s, 1), "first_call_s": round(runs[0], 3),
        "ms_per_batch_step": round(ms, 3), "us_per_gait_step": round(1e3 * ms / len(idx), 2),
    }  # fmt: skip
    print("| variant | gaits | steps timed | compile s | ms / batch step | us / gait step |")
    print("|---|---:|---:|---:|---:|---:|")
    print(f"| {a.variant} | {len(idx)} | {steps} | {compile_s:.1f} | {ms:.3f} | "
          f"{1e3 * ms / len(idx):.2f} |")  # fmt: skip
    if a.out:
        import mujoco

        try:
            commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                                    capture_output=True, text=True).stdout.strip()  # fmt: skip
        except OSError:
            commit = ""
        meta = {
            "device": f"{dev.platform} {getattr(dev, 'device_kind', '')}".strip(),
            "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "jax": jax.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "commit": commit,
            "date": datetime.date.today().isoformat(),
            "xla_flags": os.environ.get("XLA_FLAGS", ""), "library": str(a.library),
        }  # fmt: skip
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(json.dumps({"meta": meta, "result": row}, indent=1))
        tmp.replace(out)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
