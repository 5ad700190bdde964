"""The sweep job: config -> grid -> chunks of solves (checkpointed) -> the gait library.

Pipeline of :func:`run_sweep`:
  1. load and validate the config, load the robot, build the gait problem, resolve every
     default, check the output folder (and, with ``resume``, that it holds this sweep);
     nothing is written before all of that has passed;
  2. plan: the grid points in a fixed order, cut into chunks of at most ``chunk`` points
     (``generic`` warm starts: flat grid order; ``continuation``: waves of equal grid
     distance |i - seed|_1 from the seed, a chunk never spanning two waves, so every warm
     start comes from an earlier chunk);
  3. per chunk: initial guesses, :func:`~hzdjax.sweep.backends.solve_chunk`, an atomic
     checkpoint ``chunks/chunk_00003.npz``; finished chunks are loaded on ``resume``;
  4. the library (``library.h5``, ``summary.csv``, heatmaps) from all chunks, a summary.

Everything but the solve times is a function of the config alone: an interrupted and
resumed sweep writes the same library as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from hzdjax.errors import ConfigError
from hzdjax.solver.results import Status
from hzdjax.sweep import backends
from hzdjax.sweep.config import (
    Grid,
    SweepConfig,
    check_output,
    check_step_widths,
    config_diff,
    load_config,
    make_grid,
    resolve_config,
)

RESOLVED = "config.resolved.yaml"
CHUNKS = "chunks"
USABLE = (Status.CONVERGED, Status.ACCEPTABLE)  # good enough to warm-start from
_UMASK = os.umask(0o022)
os.umask(_UMASK)
_ROBOTS: dict = {}  # robot.yaml path -> Robot
_PROBLEMS: dict = {}  # (robot.yaml path, GaitConfig) -> GaitProblem


class Plan(NamedTuple):
    chunks: tuple  # of (B,) flat point indices, in solving order
    wave: np.ndarray  # (N,) wave of every point (continuation; 0 for generic)

    @property
    def batch(self) -> int:
        """The largest chunk: every batched call is padded to it (one compiled program)."""
        return max(len(c) for c in self.chunks)


class Setup(NamedTuple):
    cfg: SweepConfig  # resolved
    robot: object
    problem: object
    grid: Grid
    plan: Plan


@dataclasses.dataclass
class Results:
    """Every point's solution (rows in flat grid order; status -1: not solved yet)."""

    z: np.ndarray
    y: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    objective: np.ndarray
    max_violation: np.ndarray
    solve_time: np.ndarray
    message: np.ndarray
    warm_from: np.ndarray  # flat index of the warm start's source point, -1: generic guess

    @classmethod
    def empty(cls, N: int, n: int, m: int) -> Results:
        f = lambda: np.full(N, np.nan)
        return cls(
            np.full((N, n), np.nan),
            np.full((N, m), np.nan),
            np.full(N, -1),
            np.zeros(N, int),
            f(),
            f(),
            f(),
            np.full(N, "", dtype=object),
            np.full(N, -1),
        )

    def chunk(self, pts) -> dict:
        d = {f.name: getattr(self, f.name)[pts] for f in dataclasses.fields(self)}
        d["message"] = d["message"].astype(str)
        return d

    def put(self, pts, data: dict) -> None:
        for f in dataclasses.fields(self):
            getattr(self, f.name)[pts] = data[f.name]


@dataclasses.dataclass(frozen=True)
class SweepResult:
    out: Path
    files: tuple  # paths written
    counts: dict  # status word -> number of gaits
    n_gaits: int
    n_solved: int  # solved in this run (the rest loaded from checkpoints)
    solve_time: float  # s (wall) spent solving chunks in this run, guesses and compiling included
    wall_time: float  # s, the whole run
    peak_memory: int | None = None  # bytes: the device's peak in use (backends that report it)
    chunk: int = 0  # gaits a device holds at once (a chunk, split over the devices)
    stream: object = None  # solver.stream: where its time went (ipm.StreamProfile), or None

    @property
    def library(self) -> Path:
        return self.out / "library.h5"


# ---- setup ----------------------------------------------------------------------------


def prepare(cfg: SweepConfig) -> Setup:
    """Robot, gait problem, resolved config, grid and plan (nothing written)."""
    from hzdjax.collocation import GaitConfig
    from hzdjax.robot import resolve

    path = str(resolve(cfg.robot).resolve())
    robot = shared_robot(path)
    if robot.base == "planar" and "step_width" in cfg.grid:
        raise ConfigError(cfg.file, "grid.step_width", f"{robot.name} is planar: no step width")
    if robot.base == "planar" and cfg.limits.foot_gap is not None:
        raise ConfigError(cfg.file, "limits.foot_gap", f"{robot.name} is planar: no foot gap")
    c = cfg.collocation
    gc = GaitConfig(
        n_intervals=c.intervals,
        scheme=c.scheme,
        degree=c.degree,
        hessian_chunk=c.hessian_chunk,
        cost=cfg.cost,
        mu=cfg.friction or robot.friction,
        torque_scale=cfg.limits.torque_scale,
        objective_scale=cfg.solver.objective_scale,
        foot_gap=cfg.limits.foot_gap,
        touchdown_speed=cfg.limits.touchdown_speed,
        T_min=cfg.limits.step_time[0],
        T_max=cfg.limits.step_time[1],
    )
    problem = shared_problem(path, gc)
    p = np.asarray(problem.targets(1.0, 1.0))
    defaults = {"step_width": problem.nominal_step_width, "clearance": p[3], "friction": gc.mu,
                "objective_scale": gc.objective_scale,
                "foot_gap": None if problem.planar else problem.foot_gap}  # fmt: skip
    if not problem.planar:
        check_step_widths(cfg, problem.foot_gap, problem.nominal_step_width)
    res = resolve_config(cfg, defaults)
    grid = make_grid(res)
    return Setup(res, robot, problem, grid, make_plan(res, grid))


def shared_robot(robot):
    """The Robot ``robot`` (a name, folder or robot.yaml path), loaded once a process: the
    sweeps' own, shared with whoever else asks (the tests, a notebook)."""
    import hzdjax
    from hzdjax.robot import resolve

    path = str(resolve(robot).resolve())
    return _memo(_ROBOTS, path, lambda: hzdjax.load_robot(path))


def shared_problem(robot, config):
    """The GaitProblem of ``robot`` (as :func:`shared_robot`) under ``config`` (a
    GaitConfig; no friction: the robot's), built once a process and shared with the sweeps
    of the same robot and settings, and with them its compiled programs (generic guess,
    IPOPT's callbacks: :func:`hzdjax.sweep.backends.ipopt_solver`)."""
    import dataclasses

    from hzdjax.collocation import GaitProblem
    from hzdjax.robot import resolve

    path = str(resolve(robot).resolve())
    r = shared_robot(path)
    if config.mu is None:  # as the sweep's config resolves it: one key for the same problem
        config = dataclasses.replace(config, mu=r.friction)
    return _memo(_PROBLEMS, (path, config), lambda: GaitProblem(r, config))


def _memo(cache: dict, key, build):
    if key not in cache:
        cache[key] = build()
    return cache[key]


def make_plan(cfg: SweepConfig, grid: Grid) -> Plan:
    B = cfg.chunk
    if cfg.warm_start.mode == "generic":
        order = np.arange(grid.size)
        return Plan(
            tuple(order[i : i + B] for i in range(0, grid.size, B)), np.zeros(grid.size, int)
        )
    wave = np.abs(grid.multi_index() - np.asarray(cfg.warm_start.seed)).sum(1)
    chunks = []
    for w in range(int(wave.max()) + 1):
        pts = np.flatnonzero(wave == w)
        chunks += [pts[i : i + B] for i in range(0, len(pts), B)]
    return Plan(tuple(chunks), wave)


def _what_it_computes(d: dict) -> dict:
    """A resolved config (as a dict) less what does not change the solutions: the output
    folder, where it runs (``devices``) and how the chunks are batched (``solver.stream``:
    each point's iterates are a chunk run's)."""
    d = {**d, "solver": {k: v for k, v in (d.get("solver") or {}).items() if k != "stream"}}
    for k in ("output", "devices"):
        d.pop(k, None)
    return d


def sweep_key(cfg: SweepConfig) -> str:
    """Hash of what the resolved config computes (:func:`_what_it_computes`: less its
    output folder, devices and solver.stream); identifies a sweep's chunks."""
    d = _what_it_computes(cfg.dump())
    return hashlib.sha256(yaml.safe_dump(d, sort_keys=True).encode()).hexdigest()[:16]


def _leftover(p: Path) -> bool:
    """Our temp files (a run killed mid-write), or an empty chunks folder."""
    if p.name.startswith(".") and p.name.endswith(".tmp"):
        return True
    return p.name == CHUNKS and p.is_dir() and all(_leftover(c) for c in p.iterdir())


def _holds_anything(out: Path) -> bool:
    return out.is_dir() and not all(_leftover(p) for p in out.iterdir())


def _check_folder(s: Setup, resume: bool) -> int:
    """Validate the output folder for a fresh run or a resume; returns the chunks done."""
    cfg, out = s.cfg, s.cfg.out
    check_output(out, cfg.file)
    if not _holds_anything(out):
        return 0
    stored_path = out / RESOLVED
    done = len(list((out / CHUNKS).glob("chunk_*.npz"))) if (out / CHUNKS).is_dir() else 0
    if not resume:
        what = (
            f"holds a sweep ({done} of {len(s.plan.chunks)} chunks done)"
            if stored_path.is_file()
            else "is not empty"
        )
        raise ConfigError(
            cfg.file,
            "output",
            f"{out} {what}: use --resume to continue it, or --out DIR to write elsewhere",
        )
    if not stored_path.is_file():
        raise ConfigError(
            cfg.file,
            "output",
            f"{out} is not empty and holds no {RESOLVED} "
            "(not a sweep folder): use --out DIR to write elsewhere",
        )
    stored = _what_it_computes(yaml.safe_load(stored_path.read_text()) or {})
    now = _what_it_computes(yaml.safe_load(cfg.to_yaml()))
    diff = config_diff(stored, now)
    if diff:
        raise ConfigError(
            cfg.file,
            diff,
            f"differs from the sweep in {out} ({RESOLVED}): "
            "resume with the same config, or use --out DIR",
        )
    return done


# ---- checkpoints ----------------------------------------------------------------------


def write_atomic(path: Path, write) -> None:
    """``write(file object)`` to a temp file in ``path``'s folder, fsync, rename onto path."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp's 0600 -> what open() would have made
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def chunk_path(out: Path, c: int) -> Path:
    return out / CHUNKS / f"chunk_{c:05d}.npz"


def save_checkpoint(path: Path, pts, data: dict, key: str) -> None:
    write_atomic(path, lambda f: np.savez(f, points=pts, sweep=key, **data))


def load_checkpoint(path: Path, pts, key: str, file) -> dict | None:
    """A finished chunk's arrays, or None if the file is unreadable (solved again)."""
    try:
        with np.load(path) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError) as e:
        print(f"warning: {path}: unreadable ({e}); solving this chunk again", file=sys.stderr)
        return None
    if str(data.get("sweep")) != key or not np.array_equal(data.get("points"), pts):
        raise ConfigError(file, "output", f"{path} belongs to another sweep: use --out DIR")
    return data


def _from_solutions(sols, warm_from) -> dict:
    return {
        "z": np.stack([np.asarray(s.z, float) for s in sols]),
        "y": np.stack([np.asarray(s.y, float) for s in sols]),
        "status": np.array([int(s.status) for s in sols]),
        "iterations": np.array([int(s.iterations) for s in sols]),
        "objective": np.array([float(s.objective) for s in sols]),
        "max_violation": np.array([float(s.max_violation) for s in sols]),
        "solve_time": np.array([float(s.solve_time) for s in sols]),
        "message": np.array([str(s.message) for s in sols]),
        "warm_from": np.asarray(warm_from, int),
    }


# ---- warm starts ----------------------------------------------------------------------


def warm_starts(s: Setup, pts, res: Results):
    """(Z0 (B, n), warm_from (B,)) for the chunk's points: the generic guess, or (continuation)
    the z of the converged neighbour one wave closer to the seed with the lowest flat index;
    failing that the nearest usable point of an earlier wave (|di|_1, then index); failing
    that the generic guess. Depends only on the config and earlier chunks' results."""
    from hzdjax.collocation import generic_guess_batch

    P = s.grid.targets()
    idx = s.grid.multi_index()
    ok = np.isin(res.status, [int(x) for x in USABLE])
    src = []
    for i in pts:
        j = -1
        if s.cfg.warm_start.mode == "continuation" and s.plan.wave[i] > 0:
            earlier = ok & (s.plan.wave < s.plan.wave[i])
            dist = np.abs(idx - idx[i]).sum(1)
            cand = np.flatnonzero(earlier & (dist == 1))
            if not cand.size:
                cand = np.flatnonzero(earlier)
                cand = cand[dist[cand] == dist[cand].min()] if cand.size else cand
            j = int(cand.min()) if cand.size else -1
        src.append(j)
    src = np.array(src, int)
    Z0 = np.empty((len(pts), s.problem.nlp.n))
    warm = src >= 0
    Z0[warm] = res.z[src[warm]]
    cold = np.asarray(pts)[~warm]
    if cold.size:
        Z0[~warm] = generic_guess_batch(s.problem, P[cold], pad_to=s.plan.batch)
    return Z0, src


# ---- progress -------------------------------------------------------------------------


class Progress:
    """Per-chunk progress: a rich bar on a terminal, plain lines otherwise."""

    def __init__(self, total: int, n_chunks: int, enabled: bool = True):
        self.total, self.n_chunks, self.enabled = total, n_chunks, enabled
        self.t0, self.solved, self.solve_wall = time.perf_counter(), 0, 0.0
        self.first = None  # per-gait solve time of the first solved chunk
        self.bar = None
        if enabled and sys.stdout.isatty():
            try:
                from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
            except ImportError:
                pass
            else:
                cols = (
                    TextColumn("gaits"),
                    BarColumn(),
                    MofNCompleteColumn(),
                    TextColumn("{task.fields[info]}"),
                )
                self.bar = Progress(*cols)
                self.task = self.bar.add_task("sweep", total=total, info="")
                self.bar.start()

    def update(self, c, done, converged, solved, wall, solve_sum=0.0) -> None:
        """After chunk ``c``: ``solved`` gaits solved now in ``wall`` s (0: loaded), their
        solver-reported times summing to ``solve_sum``. The ETA leaves out the first solved
        chunk's wall time (compilation) and uses its solve times until a second one ends."""
        if solved and self.first is None:
            self.first = solve_sum / solved
        elif solved:
            self.solved += solved
            self.solve_wall += wall
        per_gait = self.solve_wall / self.solved if self.solved else self.first
        eta = per_gait * (self.total - done) if per_gait is not None else float("nan")
        info = (
            f"converged {converged}  elapsed {time.perf_counter() - self.t0:.0f} s  "
            f"ETA {_fmt_time(eta)}"
        )
        if self.bar is not None:
            self.bar.update(self.task, completed=done, info=info)
        elif self.enabled:
            print(
                f"chunk {c + 1:>4}/{self.n_chunks}  gaits {done:>5}/{self.total}  {info}",
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _fmt_time(t: float) -> str:
    if not np.isfinite(t):
        return "?"
    return f"{t:.0f} s" if t < 120 else f"{t / 60:.1f} min"


# ---- the job --------------------------------------------------------------------------


def run_sweep(config_path, out=None, resume=False, backend=None, chunk=None, progress=True,
              devices=None, process=None):  # fmt: skip
    """Run (or resume) the sweep of ``config_path``; returns a :class:`SweepResult`.

    ``devices`` ("all" or N, overriding the config's): the jax backend splits each chunk
    over that many local devices. ``process`` = (index, count) (default: JAX's
    ``process_index()`` / ``process_count()``, i.e. several hosts after
    ``jax.distributed.initialize``): this process solves the chunks ``c`` with
    ``c % count == index`` and writes their checkpoints into the shared output folder; with
    continuation warm starts it waits for the other processes' earlier chunks. Process 0
    then waits for every chunk and writes the library; the others return without it."""
    import hzdjax
    from hzdjax.library import write_outputs

    t0 = time.perf_counter()
    hzdjax.enable_compilation_cache()  # before anything compiles (JAX reads it once)
    cfg = load_config(config_path, out=out, backend=backend, chunk=chunk, devices=devices)
    s = prepare(cfg)
    backends.check_backend(s.cfg.solver.backend, cfg.file)
    n_dev = backends.check_devices(s.cfg.devices, cfg.file)
    rank, n_proc = process if process is not None else _jax_process()
    out, key = s.cfg.out, sweep_key(s.cfg)
    if rank == 0:
        _check_folder(s, resume)
        (out / CHUNKS).mkdir(parents=True, exist_ok=True)
        for tmp in [*out.glob(".*.tmp"), *(out / CHUNKS).glob(".*.tmp")]:
            tmp.unlink()  # left by a killed run (ours: see write_atomic)
        write_atomic(out / RESOLVED, lambda f: f.write(s.cfg.to_yaml().encode()))
    else:  # process 0 checks and prepares the folder; then the same config is required
        _wait_for(out / RESOLVED)
        _check_folder(s, True)
    nlp = s.problem.nlp
    res = Results.empty(s.grid.size, nlp.n, nlp.m)
    opts = backends.SolveOptions(
        s.cfg.solver.tol,
        s.cfg.solver.max_iter,
        str(cfg.file),
        s.plan.batch,
        devices=n_dev if n_dev > 1 else None,
        polish=s.cfg.solver.polish,
        inertia=s.cfg.solver.inertia,
        elimination=s.cfg.solver.elimination,
    )
    waits = n_proc > 1 and (rank == 0 or s.cfg.warm_start.mode == "continuation")
    # solver.stream: the chunks to solve go through one batch of slots together (below)
    stream = s.cfg.solver.stream and s.cfg.solver.backend == "jax" and n_proc == 1
    todo = []  # (chunk, points) left to the stream
    _print_header(s, progress)
    bar = Progress(s.grid.size, len(s.plan.chunks), progress)
    done = n_solved = 0
    solve_wall, compiled, profile = 0.0, None, None
    try:
        for c, pts in enumerate(s.plan.chunks):
            path = chunk_path(out, c)
            mine = c % n_proc == rank
            if not mine:
                if not waits:
                    continue
                _wait_for(path)
            data = load_checkpoint(path, pts, key, cfg.file) if path.is_file() else None
            t, solved = time.perf_counter(), 0
            if data is None and stream:
                todo.append((c, pts))
                continue
            if data is None:
                P_c = s.grid.targets()[pts]
                # the first chunk solved here: the solver compiles while its guesses are made
                # (on a GPU once its programs are lowered: the tracing is the cold path)
                compiled = compiled or backends.compile_ahead(
                    s.problem, P_c, s.cfg.solver.backend, opts
                )
                compiled.before_guesses()
                Z0, src = warm_starts(s, pts, res)
                compiled()
                sols = backends.solve_chunk(s.problem, P_c, Z0, s.cfg.solver.backend, opts)
                data = _from_solutions(sols, src)
                save_checkpoint(path, pts, data, key)
                solved = len(pts)
            res.put(pts, data)
            done += len(pts)
            n_solved += solved
            wall = time.perf_counter() - t
            solve_wall += wall if solved else 0.0
            conv = int(np.sum(res.status == int(Status.CONVERGED)))
            bar.update(c, done, conv, solved, wall, float(np.sum(data["solve_time"])))
        if todo:
            n_solved += sum(len(p) for _, p in todo)
            done, wall, profile = _run_stream(s, opts, res, bar, todo, key, done)
            solve_wall += wall
    finally:
        bar.close()
    if rank > 0:  # process 0 merges the library
        counts = status_counts(res.status[np.isin(np.arange(s.grid.size), _mine(s, rank, n_proc))])
        return SweepResult(out, (), counts, s.grid.size, n_solved, solve_wall,
                           time.perf_counter() - t0)  # fmt: skip
    files = write_outputs(out, s, res)
    counts = status_counts(res.status)
    result = SweepResult(
        out,
        (out / RESOLVED, *files),
        counts,
        s.grid.size,
        n_solved,
        solve_wall,
        time.perf_counter() - t0,
        _peak_memory() if n_solved and s.cfg.solver.backend == "jax" else None,
        -(-s.plan.batch // max(n_dev, 1)),  # gaits a device holds at once
        profile,
    )
    if progress:
        print_summary(s, result)
    return result


def _run_stream(s: Setup, opts, res: Results, bar: Progress, todo, key, done: int):
    """The chunks ``todo`` [(chunk, points)] through one batch of slots kept full
    (``solver.stream``): their guesses first (the solver compiling meanwhile), then one
    :func:`backends.solve_stream`; each chunk's checkpoint is written as its last point
    stops. Returns (gaits done, the stream's wall time, its StreamProfile or None)."""
    P_all = s.grid.targets()
    t0 = time.perf_counter()
    compiled = backends.compile_ahead(s.problem, P_all[todo[0][1]], "jax", opts)
    compiled.before_guesses()  # on a GPU: beside XLA's compile, not beside the tracing
    guesses = [warm_starts(s, pts, res) for _, pts in todo]
    compiled()
    pts_all = np.concatenate([p for _, p in todo])
    owner = np.concatenate([np.full(len(p), j) for j, (_, p) in enumerate(todo)])
    first = np.cumsum([0] + [len(p) for _, p in todo])
    got: dict[int, dict] = {j: {} for j in range(len(todo))}
    state = {"done": done, "t": t0}

    def on_done(i, sol):
        j = int(owner[i])
        got[j][i - first[j]] = sol
        c, pts = todo[j]
        if len(got[j]) < len(pts):
            return
        data = _from_solutions([got[j][k] for k in range(len(pts))], guesses[j][1])
        save_checkpoint(chunk_path(s.cfg.out, c), pts, data, key)
        res.put(pts, data)
        state["done"] += len(pts)
        now = time.perf_counter()
        conv = int(np.sum(res.status == int(Status.CONVERGED)))
        bar.update(c, state["done"], conv, len(pts), now - state["t"],
                   float(np.sum(data["solve_time"])))  # fmt: skip
        state["t"] = now

    Z0 = np.concatenate([g[0] for g in guesses])
    prof = backends.solve_stream(s.problem, P_all[pts_all], Z0, opts, on_done)
    return state["done"], time.perf_counter() - t0, prof


def _jax_process() -> tuple[int, int]:
    import jax

    return jax.process_index(), jax.process_count()


def _peak_memory() -> int | None:
    """The largest peak in use over the local devices (bytes), where the backend keeps
    allocator statistics (GPU; not the CPU)."""
    import jax

    peaks = [(d.memory_stats() or {}).get("peak_bytes_in_use") for d in jax.local_devices()]
    peaks = [int(x) for x in peaks if x is not None]
    return max(peaks) if peaks else None


def _mine(s: Setup, rank: int, n_proc: int) -> np.ndarray:
    return np.concatenate([pts for c, pts in enumerate(s.plan.chunks) if c % n_proc == rank]
                          or [np.zeros(0, int)])  # fmt: skip


def _wait_for(path: Path, poll: float = 2.0) -> None:
    """Block until another process's checkpoint ``path`` exists (Ctrl-C to give up)."""
    while not path.is_file():
        time.sleep(poll)


def status_counts(status) -> dict:
    words = [Status(int(x)).word for x in status]
    return {st.word: words.count(st.word) for st in Status if st.word in words}


def _print_header(s: Setup, enabled: bool) -> None:
    if not enabled:
        return
    shape = " x ".join(str(n) for n in s.grid.shape)
    print(
        f"sweep {s.cfg.file}: robot {s.robot.name}, {s.grid.size} gaits ({shape}: "
        f"{' x '.join(s.grid.names)}), {len(s.plan.chunks)} chunks, backend "
        f"{s.cfg.solver.backend}, warm start {s.cfg.warm_start.mode}",
        flush=True,
    )
    print(f"output {s.cfg.out}", flush=True)


def print_summary(s: Setup, r: SweepResult) -> None:
    print(f"\n{'status':<16}{'gaits':>8}")
    for word, n in r.counts.items():
        print(f"{word:<16}{n:>8}")
    print(f"{'total':<16}{r.n_gaits:>8}")
    rate = f"{r.n_solved / r.solve_time:.2f}" if r.solve_time > 0 else "-"
    print(
        f"\nsolved {r.n_solved} gaits in this run ({r.n_gaits - r.n_solved} from checkpoints) "
        f"in {r.solve_time:.1f} s: {rate} gaits/s; total time {r.wall_time:.1f} s"
    )
    if r.peak_memory is not None:
        per = (
            f" ({r.peak_memory / r.chunk / 1e6:.1f} MB a gait, {r.chunk} a device)"
            if r.chunk
            else ""
        )
        print(f"peak device memory {r.peak_memory / 1e9:.2f} GB{per}")
    if r.stream is not None:
        print(r.stream.summary())
    print("written:")
    for f in r.files:
        print(f"  {f}")
