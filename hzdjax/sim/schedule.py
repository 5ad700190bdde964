"""Walking that switches gaits: a speed schedule followed step by step by querying the
library.

Step k of the schedule has targets (step length, speed_k, the other axes at their middle
value unless given); its gait is the library's interpolation at those targets
(:meth:`hzdjax.library.GaitLibrary.query`: multilinear over the grid cell, else inverse
distance), applied to the whole stored gait (node states, torques, Bezier coefficients, T:
every array blended with the query's weights) so the controller's feedforward and phase
variable come from the same blend as its references. The rollout switches parameters at
each touchdown (:func:`hzdjax.sim.rollout.step_params`), starting from the first step's
blended gait. A step's speed is the torso's forward progress between touchdowns over their
time difference; the schedule is followed when the walker takes every step without a fall
and every step after the first (the start transient) is within ``tol`` of its target.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from hzdjax.errors import ConfigError, HzdError
from hzdjax.sim.validate import DURATION_FACTOR  # rollout length per step, in units of T

SCHEDULE = "schedule.csv"


class ScheduleResult(NamedTuple):
    csv: Path
    targets: np.ndarray  # (K, n_axes) per-step targets, library axis order
    axes: tuple  # axis names
    T: np.ndarray  # (K,) planned step durations (s)
    speed: np.ndarray  # (K,) measured speed of each step (m/s; nan if not reached)
    speed_error: np.ndarray  # (K,) relative
    steps_walked: int
    fell: bool
    passed: bool
    tol: float


def blend_gaits(gaits, weights):
    """The weighted sum of Gait records (every field)."""
    w = np.asarray(weights, float)
    fields = {}
    for name in gaits[0]._fields:
        vals = [np.asarray(getattr(g, name), float) for g in gaits]
        fields[name] = sum(wi * v for wi, v in zip(w, vals, strict=True))
    return type(gaits[0])(**{k: (float(v) if np.ndim(v) == 0 else v) for k, v in fields.items()})


def schedule_targets(lib, speeds, steps: int, step_length: float | None = None,
                     **others) -> tuple[np.ndarray, tuple]:  # fmt: skip
    """(K, n_axes) targets of a linear speed ramp over ``steps`` steps."""
    axes = tuple(lib.axes)
    if "speed" not in axes:
        raise ConfigError(lib.path, "axes", "the library has no speed axis to schedule")
    v0, v1 = speeds
    rows = []
    for v in np.linspace(v0, v1, steps):
        row = []
        for a in axes:
            vals = lib.axes[a]
            if a == "speed":
                row.append(float(v))
            elif a == "step_length" and step_length is not None:
                row.append(float(step_length))
            elif a in others and others[a] is not None:
                row.append(float(others[a]))
            else:
                row.append(float(vals[len(vals) // 2]))
        rows.append(row)
    return np.array(rows), axes


def parse_speeds(text: str, field: str = "--speeds") -> tuple[float, float]:
    """ "A:B" (m/s) -> (A, B), both > 0."""
    try:
        a, b = (float(x) for x in str(text).split(":"))
    except ValueError:
        raise ConfigError(
            None, field, f"{text!r}: expected START:END in m/s, e.g. 0.3:0.8"
        ) from None
    if not (np.isfinite(a) and np.isfinite(b) and a > 0 and b > 0):
        raise ConfigError(None, field, f"{text!r}: speeds must be finite and > 0")
    return a, b


_ROLLOUTS: dict = {}  # (robot, phase, duration) -> (robot, SimSetup, BatchRollout)
_ROLLOUTS_KEPT = 8


def _rollout(robot, phase: str, duration: float):
    """The schedule's SimSetup and rollout, made once a process for the same robot, phase
    and duration: the same schedule again runs the programs already traced and compiled."""
    from hzdjax.sim import rollout as ro
    from hzdjax.sim.control import ControlConfig

    key = (id(robot), phase, duration)
    if key not in _ROLLOUTS:
        while len(_ROLLOUTS) >= _ROLLOUTS_KEPT:  # the oldest first
            del _ROLLOUTS[next(iter(_ROLLOUTS))]
        sx = ro.setup(robot, ControlConfig(phase=phase))
        _ROLLOUTS[key] = (robot, sx, ro.make_rollout(sx, duration, scheduled=True))
    return _ROLLOUTS[key][1:]


def simulate_schedule(folder, speeds=(0.3, 0.8), steps: int = 10,
                      step_length: float | None = None, phase: str = "state",
                      tol: float = 0.10) -> ScheduleResult:  # fmt: skip
    """Roll out the speed schedule on the library in ``folder``; write ``schedule.csv``."""
    import jax
    import jax.numpy as jnp

    import hzdjax
    from hzdjax.library import GaitLibrary
    from hzdjax.sim import rollout as ro
    from hzdjax.sim.control import control_params
    from hzdjax.sim.initial import initial_state
    from hzdjax.sim.validate import library_problem, load_gaits

    d = Path(folder)
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 2:
        raise ConfigError(None, "--steps", f"{steps!r}: need an integer >= 2")
    if phase not in ("time", "state"):
        raise ConfigError(None, "--phase", f"{phase!r}: time or state")
    if not d.is_dir():
        raise HzdError(d, "simulate", "not a folder" if d.exists() else "folder not found")
    hzdjax.enable_compilation_cache()
    lib = GaitLibrary.load(d)
    targets, axes = schedule_targets(lib, speeds, int(steps), step_length)
    queries = [lib.query(**dict(zip(axes, t, strict=True))) for t in targets]
    need = sorted({i for q in queries for i in q.weights})
    loaded = dict(zip(need, load_gaits(lib.path, need), strict=True))
    plan = [blend_gaits([loaded[i] for i in q.weights], list(q.weights.values()))
            for q in queries]  # fmt: skip
    robot, prob = library_problem(lib)
    T = np.array([g.T for g in plan])
    duration = float(T.sum()) * DURATION_FACTOR
    sx, f = _rollout(robot, phase, duration)
    with ro.on_host():  # per-step eager work (see there)
        per_step = [control_params(sx.ctl, robot, prob, g) for g in plan]
        s0 = initial_state(robot, plan[0])
    params = jax.tree.map(lambda a: a[None], ro.stack(per_step))  # one "gait" (the schedule)
    out = f(params, jnp.asarray(s0.qpos)[None], jnp.asarray(s0.qvel)[None],
            ro.stack([ro.nominal(robot)]))  # fmt: skip
    ev = jax.tree.map(lambda a: np.asarray(a)[0, 0], out.events)
    log = jax.tree.map(lambda a: np.asarray(a)[0, 0], out.log)
    from hzdjax.sim.metrics import fall_flags

    flags = np.asarray(fall_flags(jax.tree.map(jnp.asarray, log), log.torso_pos[0, 2]))
    t_fall = float(log.t[np.argmax(flags)]) if flags.any() else np.inf
    ok = np.isfinite(ev.t) & (ev.t < t_fall)
    n_ev = int(ok.sum())  # events before the fall, the start included
    speed = np.full(len(plan), np.nan)
    for k in range(min(len(plan), n_ev - 1)):
        speed[k] = (ev.torso_pos[k + 1, 0] - ev.torso_pos[k, 0]) / (ev.t[k + 1] - ev.t[k])
    target_v = targets[:, axes.index("speed")]
    err = (speed - target_v) / target_v
    walked = min(n_ev - 1, len(plan))
    passed = bool(walked >= len(plan) and np.all(np.abs(err[1:]) <= tol))
    path = d / SCHEDULE
    cols = ["step", *axes, "T", "measured_speed", "speed_error"]
    rows = [dict(zip(cols, [k, *map(float, targets[k]), float(T[k]), float(speed[k]),
                            float(err[k])], strict=True)) for k in range(len(plan))]  # fmt: skip
    from hzdjax.library import csv_text
    from hzdjax.sweep.runner import write_atomic

    text = csv_text(cols, rows)
    write_atomic(path, lambda fh: fh.write(text.encode()))
    return ScheduleResult(path, targets, axes, T, speed, err, walked, bool(np.isfinite(t_fall)),
                          passed, tol)  # fmt: skip
