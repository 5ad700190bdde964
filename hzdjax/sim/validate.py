"""Validation of a gait library in simulation: every converged gait of ``DIR/library.h5``
under a list of perturbations, in one batched MJX call, its metrics against the gait's
targets, written to ``DIR/validation.csv`` (one row per gait and perturbation) and heatmaps
``DIR/heatmap_pass_rate.png`` and ``DIR/heatmap_speed_error.png`` over the first two axes.

Perturbation specs (the command line's ``--perturb``):

    none                        no perturbation
    push:FX,FY,FZ@T:DURATION    world force (N) on the torso from T (s) for DURATION (s)
    mass:SCALE                  torso mass and inertia scaled (> 0)
    friction:SCALE              sliding friction scaled (> 0)

A rollout lasts ``steps * T * 1.5`` (T the longest step duration of the validated gaits);
a row passes when the walker took ``steps`` steps before any fall and its mean speed is
within the metrics' tolerance (10 %) of the target (:class:`hzdjax.sim.metrics.Metrics`).
"""

from __future__ import annotations

import dataclasses
import re
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hzdjax.errors import ConfigError, HzdError

VALIDATION = "validation.csv"
CONTROLLERS = ("pd", "wbc")  # the HZD output PD controller, the whole-body QP (Digit)
# swing-foot placement gain (s) by default: the walking QP holds the torso but not the speed
# (Digit, 0.3 m at 0.6 m/s: without placement it slowed from 0.70 to 0.47 m/s over 17 steps;
# with 0.15-0.3 s it settled at 0.54-0.56 m/s for 21 steps)
PLACEMENT_DEFAULT = {"pd": 0.0, "wbc": 0.3}
# the placement's integral action on the speed (per step) by default (Digit, 0.3 m at 0.6
# m/s under the QP: speed error -7.0 % without, -1.8 % with 0.5; 27 and 29 steps in 15 s)
INTEGRAL_DEFAULT = {"pd": 0.0, "wbc": 0.5}
# the controller's phase by default: the QP walks short steps on the time phase and long ones
# on the state phase (hzdjax.sim.control.AUTO_LAMBDA_T); the PD controller's stays the state's
PHASE_DEFAULT = {"pd": "state", "wbc": "auto"}
CPU_BATCH = 4  # gaits per call of the QP rollouts on a CPU (see _simulate)


def output_name(name: str, controller: str) -> str:
    """validation.csv, heatmap_pass_rate.png... for pd; validation_wbc.csv... for wbc."""
    if controller == "pd":
        return name
    stem, dot, ext = name.rpartition(".")
    return f"{stem}_{controller}{dot}{ext}"


HEATMAPS = ("pass_rate", "speed_error")
DURATION_FACTOR = 1.5  # rollout length per step, in units of T (state-phase steps are longer)
SEGMENT_S = 3.0  # simulated seconds per jitted rollout call (they stop once all are decided)
METRIC_COLUMNS = (
    "survived_steps",
    "mean_speed",
    "speed_error",
    "step_length_error",
    "rms_tracking",
    "saturated_fraction",
    "slip",
    "fall_time",
    "passed",
    "failure",
)
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_PUSH = re.compile(rf"push:({_NUM}),({_NUM}),({_NUM})@({_NUM}):({_NUM})")
_SCALE = re.compile(rf"(mass|friction):({_NUM})")
SPEC_HELP = "none, push:FX,FY,FZ@T:DURATION, mass:SCALE or friction:SCALE"


@dataclasses.dataclass(frozen=True)
class Spec:
    """A parsed perturbation spec (keyword arguments of :func:`hzdjax.sim.rollout.nominal`)."""

    text: str
    kw: dict


@dataclasses.dataclass(frozen=True)
class Validation:
    csv: Path
    heatmaps: tuple  # paths
    n_gaits: int  # gaits in the library
    n_validated: int  # converged gaits rolled out
    rows: list  # dicts, as in the csv
    phase: str = "state"  # the controller's phase asked for (each row's own: its "phase")

    @property
    def files(self) -> tuple:
        return (self.csv, *self.heatmaps)

    @property
    def pass_rate(self) -> float:
        return float(np.mean([r["passed"] for r in self.rows])) if self.rows else float("nan")


def parse_perturbation(text: str, field: str = "--perturb") -> Spec:
    """One spec -> :class:`Spec`; a bad one -> ConfigError naming ``field`` and the value."""
    s = str(text).strip()

    def bad(why: str):
        return ConfigError(None, field, f"{text!r}: {why} (specs: {SPEC_HELP})")

    if s == "none":
        return Spec(s, {})
    if s.startswith("push"):
        m = _PUSH.fullmatch(s)
        if m is None:
            raise bad("not push:FX,FY,FZ@T:DURATION (numbers: N, s, s)")
        fx, fy, fz, t, dt = (float(x) for x in m.groups())
        if t < 0 or dt <= 0:
            raise bad("start must be >= 0 s and duration > 0 s")
        return Spec(s, {"push": [fx, fy, fz], "push_start": t, "push_duration": dt})
    m = _SCALE.fullmatch(s)
    if m is not None:
        scale = float(m.group(2))
        if not np.isfinite(scale) or scale <= 0:
            raise bad("scale must be > 0")
        return Spec(s, {f"{m.group(1)}_scale": scale})
    raise bad("unknown perturbation")


def parse_perturbations(specs, field: str = "--perturb") -> list[Spec]:
    out = [parse_perturbation(t, field) for t in specs]
    if not out:
        raise ConfigError(None, field, "no perturbation given")
    seen = set()
    for p in out:
        if p.text in seen:
            raise ConfigError(None, field, f"{p.text!r} given twice")
        seen.add(p.text)
    return out


def library_problem(lib):
    """Robot and GaitProblem of the library's (resolved) sweep config."""
    import yaml

    from hzdjax.sweep.config import SweepConfig
    from hzdjax.sweep.runner import prepare

    cfg = SweepConfig.model_validate(yaml.safe_load(lib.attrs["config"]))
    cfg._file = lib.path
    s = prepare(cfg)
    return s.robot, s.problem


def load_gaits(path: Path, idx) -> list:
    import h5py

    from hzdjax.collocation import Gait

    gaits = []
    with h5py.File(path, "r") as f:
        for i in idx:
            g = f["gaits"][f"g{i:05d}"]
            a = lambda k, g=g: np.asarray(g[k], dtype=float)
            gaits.append(
                Gait(t=a("time"), q=a("opt/q"), v=a("opt/v"), a=a("opt/a"), u=a("opt/u"),
                     lam_c=a("opt/lam_c"), lam_l=a("opt/lam_l"), T=float(g.attrs["T"]),
                     alpha=a("alpha"), impulse=a("impulse"))
            )  # fmt: skip
    return gaits


def validate(folder, steps: int = 20, perturbations=("none",), phase: str | None = None,
             controller: str = "pd", placement_gain=None,
             placement_integral=None, progress=None,
             placement_law: str = "velocity") -> Validation:  # fmt: skip
    """Roll out every converged gait of ``folder``'s library under ``perturbations`` (specs)
    for ``steps`` steps under ``controller`` (pd: the HZD output PD, wbc: the whole-body
    QP) on ``phase`` (time, state or auto; default ``PHASE_DEFAULT[controller]``); write
    validation.csv and the heatmaps (atomically; ``_wbc`` before the extension for the QP
    controller). ``placement_gain``: swing-foot placement (s), default
    ``PLACEMENT_DEFAULT[controller]``; ``placement_integral``: its integral action on the
    speed (per step, ``ControlConfig.placement_integral``), default
    ``INTEGRAL_DEFAULT[controller]``; ``placement_law``: ``ControlConfig.placement_law``
    (velocity or lip). The rollouts run in jitted segments of ``SEGMENT_S``
    simulated seconds and stop once every one has fallen or walked ``steps`` steps
    (:class:`hzdjax.sim.metrics.Settled`). ``progress``: called with a line of text after
    segments."""
    import hzdjax

    d = Path(folder)
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise ConfigError(None, "--steps", f"{steps!r}: need an integer >= 1")
    if controller not in CONTROLLERS:
        raise ConfigError(None, "--controller", f"{controller!r}: pd or wbc")
    if phase is None:
        phase = PHASE_DEFAULT[controller]
    if phase not in ("time", "state", "auto"):
        raise ConfigError(None, "--phase", f"{phase!r}: time, state or auto")
    if placement_gain is None:
        placement_gain = PLACEMENT_DEFAULT[controller]
    if not (np.isfinite(placement_gain) and placement_gain >= 0):
        raise ConfigError(None, "--placement-gain", f"{placement_gain!r}: a gain >= 0 (s)")
    if placement_integral is None:
        placement_integral = INTEGRAL_DEFAULT[controller]
    if not (np.isfinite(placement_integral) and 0 <= placement_integral <= 2):
        raise ConfigError(None, "--placement-integral",
                          f"{placement_integral!r}: a gain in [0, 2] (per step)")  # fmt: skip
    if placement_law not in ("velocity", "lip"):
        raise ConfigError(None, "--placement-law", f"{placement_law!r}: velocity or lip")
    specs = parse_perturbations(perturbations)
    if not d.is_dir():
        raise HzdError(d, "validate", "not a folder" if d.exists() else "folder not found")
    from hzdjax.library import GaitLibrary
    from hzdjax.sim.metrics import failure_reason

    hzdjax.enable_compilation_cache()
    lib = GaitLibrary.load(d)
    idx = np.flatnonzero(lib.table["status"] == "converged")
    rows = []
    if len(idx):
        m, phases = _simulate(lib, idx, specs, int(steps), phase, controller,
                              float(placement_gain), float(placement_integral), progress,
                              placement_law)  # fmt: skip
        for a, i in enumerate(idx):
            t = lib.table[i]
            for b, sp in enumerate(specs):
                row = {"gait": f"g{i:05d}", **{k: float(t[k]) for k in lib.axes}}
                row["perturbation"] = sp.text
                row["phase"] = phases[a]
                row |= {
                    "survived_steps": int(m.steps[a, b]),
                    "mean_speed": float(m.speed[a, b]),
                    "speed_error": float(m.speed_error[a, b]),
                    "step_length_error": float(m.step_length_error[a, b]),
                    "rms_tracking": float(m.tracking_rms[a, b]),
                    "saturated_fraction": float(m.saturation[a, b]),
                    "slip": float(m.slip[a, b]),
                    "fall_time": float(m.fall_time[a, b]),
                    "passed": bool(m.passed[a, b]),
                    "failure": failure_reason(m, (a, b), int(steps)),
                }
                rows.append(row)
    from hzdjax.sweep.runner import write_atomic

    path = d / output_name(VALIDATION, controller)
    text = _csv(list(lib.axes), rows)
    write_atomic(path, lambda f: f.write(text.encode()))
    maps = write_heatmaps(d, lib, rows, specs, controller)
    return Validation(path, tuple(maps), len(lib), len(idx), rows, phase)


def validate_library(folder, steps: int = 20, perturbations=("none",),
                     phase: str | None = None) -> Path:  # fmt: skip
    """:func:`validate`; returns the path of validation.csv."""
    return validate(folder, steps, perturbations, phase).csv


class RolloutInputs(NamedTuple):
    robot: object
    problem: object
    gaits: list
    setup: object  # hzdjax.sim.rollout.SimSetup
    params: object  # ControlParams batched over the gaits
    qpos: object  # (n_gaits, nq) initial states
    qvel: object


def rollout_inputs(lib, idx, phase: str, placement_gain: float = 0.0,
                   placement_integral: float = 0.0,
                   placement_law: str = "velocity") -> RolloutInputs:  # fmt: skip
    """Everything a batched rollout of the library's gaits ``idx`` needs."""
    import jax.numpy as jnp

    from hzdjax.sim import rollout as ro
    from hzdjax.sim.control import ControlConfig, control_params
    from hzdjax.sim.initial import initial_state

    robot, prob = library_problem(lib)
    gaits = load_gaits(lib.path, idx)
    sx = ro.setup(robot, ControlConfig(phase=phase, placement_gain=placement_gain,
                                       placement_integral=placement_integral,
                                       placement_law=placement_law))  # fmt: skip
    with ro.on_host():  # per-gait eager work: on a GPU launches and compiles (see there)
        per_gait = [control_params(sx.ctl, robot, prob, g) for g in gaits]
        starts = [initial_state(robot, g) for g in gaits]
    params = ro.stack(per_gait)
    qpos = jnp.asarray(np.stack([s.qpos for s in starts]))
    qvel = jnp.asarray(np.stack([s.qvel for s in starts]))
    return RolloutInputs(robot, prob, gaits, sx, params, qpos, qvel)


def rollout_step(robot, sx, controller: str):
    """The rollout step of ``controller`` for :func:`hzdjax.sim.rollout.make_rollout`: None
    (the SimSetup's PD controller) for pd, the walking QP's for wbc."""
    if controller != "wbc":
        return None
    from hzdjax.sim.wbc import make_wbc
    from hzdjax.sim.wbc_walk import make_walk_step

    return make_walk_step(make_wbc(robot), sx.ctl)


def _simulate(lib, idx, specs, steps: int, phase: str, controller: str = "pd",
              placement_gain: float = 0.0, placement_integral: float = 0.0,
              progress=None, placement_law: str = "velocity"):  # fmt: skip
    """Metrics (numpy, (n_gaits, n_perts)) of batched MJX calls (``progress``: see
    :func:`validate`) and each gait's phase ("time" or "state"; "auto" picks per gait)."""
    import jax
    import jax.numpy as jnp

    from hzdjax.sim import rollout as ro
    from hzdjax.sim.metrics import Settled, batch_metrics

    robot, _, gaits, sx, params, qpos, qvel = rollout_inputs(lib, idx, phase, placement_gain,
                                                             placement_integral,
                                                             placement_law)  # fmt: skip
    perts = ro.stack([ro.nominal(robot, **sp.kw) for sp in specs])
    duration = steps * float(max(g.T for g in gaits)) * DURATION_FACTOR
    step = rollout_step(robot, sx, controller)
    f = ro.make_rollout(sx, duration, step=step, segment=SEGMENT_S)
    n = len(gaits)
    # the QP rollouts hang inside XLA's CPU runtime for batches of 8 or more (jaxlib 0.10.2,
    # 2 cores; hzdjax.sim.stand.make_stand_rollout): on a CPU, chunks of CPU_BATCH gaits
    k = min(CPU_BATCH, n) if (step is not None and jax.default_backend() == "cpu") else n
    outs = []
    if progress is not None:  # the first segment's call compiles the rollout: minutes on a GPU
        progress(f"{n} gaits x {len(specs)} ({controller}, {duration:.1f} s simulated each, "
                 f"calls of {SEGMENT_S:.0f} s, {'one batch' if k == n else f'batches of {k}'}"
                 "); the first call compiles the rollout")  # fmt: skip
    for i in range(0, n, k):
        sel = np.minimum(np.arange(i, i + k), n - 1)  # the last chunk padded: one compile
        keep = min(k, n - i)
        report = None
        if progress is not None:
            t0 = time.perf_counter()
            every = max(1, f.segments // 5)

            def report(j, n_seg, i=i, keep=keep, t0=t0, every=every):
                if j == 1 or j % every == 0 or j == n_seg:
                    sim = j * f.blocks * f.log_every * sx.timestep
                    progress(f"gaits {i + 1}-{i + keep} of {n} x {len(specs)}: {sim:.0f} of "
                             f"{f.physics_steps * sx.timestep:.0f} s simulated, "
                             f"{time.perf_counter() - t0:.0f} s")  # fmt: skip

        o = f(jax.tree.map(lambda a, sel=sel: a[sel], params), qpos[sel], qvel[sel], perts,
              progress=report, until=Settled(steps))  # fmt: skip
        o = jax.tree.map(lambda a, keep=keep: a[:keep], o)
        t = lib.table[idx[i : i + keep]]  # chunks may stop at different lengths: metrics each
        mc = batch_metrics(o, jnp.asarray(t["step_length"]), jnp.asarray(t["speed"]), steps)
        outs.append(jax.tree.map(np.asarray, mc))
    phases = np.where(np.asarray(params.state_phase) > 0.5, "state", "time")  # 1 / 0 unless auto
    return jax.tree.map(lambda *a: np.concatenate(a), *outs), [str(x) for x in phases]


def failure_kind(text: str) -> str:
    """A failure's kind, from a row's ``failure`` text: "fell (CAUSE)", "too few
    touchdowns", "speed low", "speed high" ("" for a pass)."""
    if not text:
        return ""
    if text.startswith("fell"):
        return "fell" + (f" ({text.rsplit('(', 1)[1]}" if text.endswith(")") else "")
    if text.startswith("only"):
        return "too few touchdowns"
    return " ".join(text.split()[:2])


def failure_summary(rows) -> str:
    """Counts of the failed rows by kind, e.g. "3 fell (torso tilted), 1 speed low" (most frequent
    first); "" when every row passed."""
    from collections import Counter

    kinds = Counter(failure_kind(str(r.get("failure", ""))) for r in rows)
    kinds.pop("", None)  # the passes
    return ", ".join(f"{n} {k}" for k, n in kinds.most_common())


def _csv(axes, rows) -> str:
    from hzdjax.library import csv_text

    return csv_text(["gait", *axes, "perturbation", "phase", *METRIC_COLUMNS], rows)


def write_heatmaps(out: Path, lib, rows, specs, controller: str = "pd") -> list[Path]:
    """heatmap_pass_rate.png (fraction of the perturbations passed) and
    heatmap_speed_error.png (relative speed error under the first perturbation) over the
    first two axes (rows: the first axis, columns: the second), as the library's heatmaps:
    further axes at their middle value, blank where no gait was validated."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from hzdjax.library import middle_slice, save_heatmap

    names, values = list(lib.axes), list(lib.axes.values())
    shape = lib.shape
    N = len(lib)
    rate, serr = np.full(N, np.nan), np.full(N, np.nan)
    first = specs[0].text
    by_gait: dict = {}
    for r in rows:
        by_gait.setdefault(int(r["gait"][1:]), []).append(r)
    for i, rs in by_gait.items():
        rate[i] = np.mean([r["passed"] for r in rs])
        serr[i] = next(r["speed_error"] for r in rs if r["perturbation"] == first)
    sl, note = middle_slice(names, values, shape)
    paths = []
    for what, vals in (("pass_rate", rate), ("speed_error", serr)):
        vals = vals.reshape(shape)[sl].reshape(shape[0], -1)
        fig = Figure(figsize=(5.5, 4.2))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        if what == "pass_rate":
            kw = {"cmap": "RdYlGn", "vmin": 0.0, "vmax": 1.0}
            title = f"pass rate (over {len(specs)} perturbation{'s' * (len(specs) > 1)})"
            title = f"{controller}: {title}"
        else:
            finite = vals[np.isfinite(vals)]
            lim = max(float(np.abs(finite).max()) if finite.size else 0.0, 0.1)
            kw = {"cmap": "RdBu_r", "vmin": -lim, "vmax": lim}
            title = f"{controller}: speed error (relative, {first})"
        im = ax.imshow(vals, origin="lower", aspect="auto", **kw)
        fig.colorbar(im, ax=ax)
        png = out / output_name(f"heatmap_{what}.png", controller)
        paths.append(save_heatmap(fig, ax, names, values, f"{title}{note}", png))
    return paths
