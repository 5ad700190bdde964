"""Size and write time of the Rerun recording (``hzdjax view``) of gait libraries.

    python benchmarks/bench_viz.py [--libraries DIR ...] [--gaits 121] [--repeats 2]
        [--keep DIR] [--out benchmarks/results/bench_viz.json]

A Digit library of ``--gaits`` gaits on the 11 x 11 grid of sweeps/digit_forward.yaml is
synthesised (nothing is solved): every grid point gets the one Digit gait stored in
benchmarks/results/gait_ipopt-digit.npy (bench_gait_ipopt.py's IPOPT solution, 0.3 m at
0.6 m/s), written by the library's own writer (``hzdjax.library.write_outputs``), so the file
has the real schema and sizes; only the trajectories repeat. ``--libraries`` adds existing
sweep folders (e.g. the five-link test library). Each library is timed as ``hzdjax view DIR``
in a fresh process (the wall time a user sees: imports, robot, the mirrored step's opt -> sim
map, logging, writing), once with an empty XLA compilation cache and then with the warm
cache (median of ``--repeats``). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
GAIT = REPO / "benchmarks/results/gait_ipopt-digit.npy"
CONFIG = REPO / "sweeps/digit_forward.yaml"


def fake_digit_library(out: Path, n_gaits: int) -> Path:
    """library.h5 (+ summary, heatmaps) of digit_forward.yaml's grid (its first n_gaits
    points) with one stored Digit gait at every point; returns the folder."""
    import hzdjax
    from hzdjax.library import write_outputs
    from hzdjax.sweep.config import load_config
    from hzdjax.sweep.runner import Results, prepare

    hzdjax.enable_compilation_cache()
    s = prepare(load_config(CONFIG, out=str(out)))
    z = np.load(GAIT)
    if z.shape[0] != s.problem.nlp.n:
        raise SystemExit(f"{GAIT}: {z.shape[0]} variables, the config's NLP has {s.problem.nlp.n}")
    N = s.grid.size
    res = Results.empty(N, z.shape[0], 0)
    res.z[:] = z
    res.status[:] = 0  # converged: every gait is drawn
    res.iterations[:], res.objective[:], res.max_violation[:] = 1000, 0.0155, 9.8e-9
    res.solve_time[:], res.message[:] = 0.0, "synthesised: one gait copied to every point"
    out.mkdir(parents=True, exist_ok=True)
    write_outputs(out, s, res)
    if n_gaits < N:  # keep the first n_gaits points (the grid's first rows)
        _truncate(out / "library.h5", n_gaits)
    return out


def _truncate(path: Path, n: int) -> None:
    import h5py

    with h5py.File(path, "r+") as f:
        for k in sorted(f["gaits"])[n:]:
            del f["gaits"][k]


def view_once(folder: Path, rrd: Path, cache: Path) -> float:
    """Wall time (s) of ``hzdjax view folder --rrd rrd`` in a fresh process."""
    env = dict(os.environ, HZDJAX_CACHE=str(cache), PYTHONPATH=str(REPO))
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "hzdjax.cli", "view", str(folder), "--rrd", str(rrd)],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def measure(folder: Path, repeats: int, tmp: Path) -> dict:
    import h5py

    with h5py.File(folder / "library.h5", "r") as f:
        robot, n = str(f.attrs["robot"]), len(f["gaits"])
        nn = f["gaits"][sorted(f["gaits"])[0]]["qpos"].shape[0]
    rrd, cache = tmp / f"{folder.name}.rrd", tmp / f"cache-{folder.name}"
    cold = view_once(folder, rrd, cache)
    warm = [view_once(folder, rrd, cache) for _ in range(repeats)]
    size = rrd.stat().st_size
    return {
        "library": str(folder),
        "robot": robot,
        "gaits": n,
        "nodes_per_step": nn,
        "frames": 2 * nn - 1,
        "rrd_bytes": size,
        "rrd_MB": size / 1e6,
        "MB_per_gait": size / 1e6 / n,
        "cold_cache_s": cold,
        "warm_cache_s": float(np.median(warm)),
        "warm_runs_s": warm,
        "library_h5_MB": (folder / "library.h5").stat().st_size / 1e6,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--libraries", nargs="*", default=[], help="existing sweep folders")
    ap.add_argument("--gaits", type=int, default=121, help="gaits of the synthetic Digit library")
    ap.add_argument("--repeats", type=int, default=2, help="warm-cache runs per library")
    ap.add_argument("--keep", help="write the synthetic library here (and keep it)")
    ap.add_argument("--out", default=str(REPO / "benchmarks/results/bench_viz.json"))
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_viz."))
    try:
        digit = Path(args.keep) if args.keep else tmp / "digit_fake"
        t = time.perf_counter()
        fake_digit_library(digit, args.gaits)
        print(f"synthesised {digit} in {time.perf_counter() - t:.0f} s")
        rows = [measure(Path(d), args.repeats, tmp) for d in args.libraries]
        rows.append(measure(digit, args.repeats, tmp) | {"synthetic": True})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(
        f"\n{'library':<28}{'gaits':>6}{'frames':>7}{'MB':>8}{'MB/gait':>9}"
        f"{'cold s':>8}{'warm s':>8}"
    )
    for r in rows:
        name = f"{r['robot']} {Path(r['library']).name}"[:27]
        print(
            f"{name:<28}{r['gaits']:>6}{r['frames']:>7}{r['rrd_MB']:>8.1f}"
            f"{r['MB_per_gait']:>9.3f}{r['cold_cache_s']:>8.1f}{r['warm_cache_s']:>8.1f}"
        )
    from importlib.metadata import version

    import mujoco

    doc = {
        "what": "hzdjax view DIR: recording size and wall time in a fresh process",
        "targets": {"rrd_MB": 200, "write_s": 60, "gaits": 121},
        "rows": rows,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "versions": {
            "rerun-sdk": version("rerun-sdk"),
            "mujoco": mujoco.__version__,
            "python": platform.python_version(),
        },
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
