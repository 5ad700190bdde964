"""Per-rollout metrics: steps walked before a fall, speed and step length against the gait's
targets, tracking error, torque saturation, foot slip, and a pass flag.

Pure jnp on one :class:`~hzdjax.sim.rollout.Rollout` (vmap it over a batch:
:func:`batch_metrics`). A fall is the first log sample with the torso origin below
``height_fraction`` of its initial height, the torso tilted more than ``max_tilt`` from
upright, a non-foot geom in contact with the floor, or the origin of a body that carries no
foot geom within ``body_margin`` of the floor (the sim models' only collisions are the feet's
pairs, so bodies are checked by their origins). Everything else is measured on what came
before the fall, up to the ``n_steps``-th touchdown (the test is to walk ``n_steps``
steps: what comes after does not count, so a rollout may stop there, see :class:`Settled`).
Speed and step length are measured over whole steps, between touchdown events, leaving out
the first ``skip_steps`` (the start transient).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class MetricsConfig(NamedTuple):
    height_fraction: float = 0.7
    max_tilt: float = np.pi / 4  # rad
    body_margin: float = 0.02  # m
    speed_tol: float = 0.10  # |relative speed error| for a pass
    skip_steps: int = 1


# the fall criteria, in the order of fall_criteria's last axis (Metrics.fall_cause - 1)
FALL_CAUSES = ("torso low", "torso tilted", "non-foot contact", "body near the floor")


class Metrics(NamedTuple):
    steps: jnp.ndarray  # touchdowns before the fall (at most n_steps)
    fell: jnp.ndarray  # bool: fell before the n_steps-th touchdown
    fall_time: jnp.ndarray  # s (inf if no fall)
    fall_cause: jnp.ndarray  # int: 0 no fall, else 1 + the first criterion that fired
    speed: jnp.ndarray  # mean forward speed of the torso (m/s; nan: too few steps)
    speed_error: jnp.ndarray  # (speed - target) / target
    step_length: jnp.ndarray  # mean (m)
    step_length_error: jnp.ndarray  # relative
    tracking_rms: jnp.ndarray  # rad, all outputs and samples before the fall
    saturation: jnp.ndarray  # fraction of samples with an actuator at its ctrl limit
    slip: jnp.ndarray  # max horizontal displacement of a stance foot during its stance (m)
    passed: jnp.ndarray  # bool: >= n_steps steps before any fall and |speed_error| <= tol


def tilt(quat: jnp.ndarray) -> jnp.ndarray:
    """Angle (rad) between a body's z axis and the world's, from its (w, x, y, z) quat."""
    c = 1.0 - 2.0 * (quat[..., 1] ** 2 + quat[..., 2] ** 2)  # R[2, 2]
    return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def fall_criteria(log, height0, cfg: MetricsConfig | None = None) -> jnp.ndarray:
    """(..., n_log, 4) bool: each fall criterion (:data:`FALL_CAUSES`) at every sample
    (``height0`` broadcast against (..., n_log))."""
    cfg = cfg or MetricsConfig()
    return jnp.stack(
        [
            log.torso_pos[..., 2] < cfg.height_fraction * height0,
            tilt(log.torso_quat) > cfg.max_tilt,
            jnp.asarray(log.other_contact, bool),
            log.min_body_height < cfg.body_margin,
        ],
        -1,
    )


def fall_flags(log, height0, cfg: MetricsConfig | None = None) -> jnp.ndarray:
    """(..., n_log) bool: any fall criterion at every sample."""
    return fall_criteria(log, height0, cfg).any(-1)


def metrics(ro, step_length, speed, n_steps: int, height0=None,
            cfg: MetricsConfig | None = None) -> Metrics:  # fmt: skip
    """Metrics of one rollout against targets (step_length m, speed m/s); ``height0`` the
    nominal torso height (default: the first sample's)."""
    cfg = cfg or MetricsConfig()
    log, ev = ro.log, ro.events
    h0 = log.torso_pos[0, 2] if height0 is None else height0
    K = ev.t.shape[0]
    # the n_steps-th touchdown ends the test (inf: not reached, or past the events stored)
    t_n = jnp.where(jnp.isfinite(ev.t[n_steps]), ev.t[n_steps], jnp.inf) if n_steps < K else jnp.inf
    crit = fall_criteria(log, h0, cfg) & (log.steps < n_steps)[:, None]
    flags = crit.any(-1)
    fell = flags.any()
    i_fall = jnp.argmax(flags)
    cause = jnp.where(fell, jnp.argmax(crit[i_fall]) + 1, 0)
    t_fall = jnp.where(fell, log.t[i_fall], jnp.inf)
    steps = jnp.where(fell, log.steps[i_fall], jnp.minimum(ro.steps, n_steps))
    # events 0 .. i1 happened before the fall (event 0 is the start), at most n_steps steps
    valid = jnp.isfinite(ev.t) & (ev.t < t_fall)
    i1 = jnp.minimum(jnp.sum(valid) - 1, n_steps)
    k = jnp.arange(K)
    before = log.t < jnp.minimum(t_fall, t_n)  # samples before the fall or the last step
    i0 = jnp.minimum(cfg.skip_steps, i1)
    dx = ev.torso_pos[i1, 0] - ev.torso_pos[i0, 0]
    v = jnp.where(i1 > i0, dx / (ev.t[i1] - ev.t[i0]), jnp.nan)
    # step i: the landing foot (new stance) ahead of the other (the previous stance)
    st = ev.stance
    land = jnp.take_along_axis(ev.foot_pos[:, :, 0], st[:, None], 1)[:, 0]
    other = jnp.take_along_axis(ev.foot_pos[:, :, 0], (1 - st)[:, None], 1)[:, 0]
    use = (k > cfg.skip_steps) & (k <= i1)
    L = _masked_mean(land - other, use)
    # slip: stance foot of step i (stance st[i]) from event i to event i + 1
    nxt = jnp.roll(ev.foot_pos, -1, axis=0)
    foot_i = jnp.take_along_axis(ev.foot_pos, st[:, None, None], 1)[:, 0, :2]
    foot_n = jnp.take_along_axis(nxt, st[:, None, None], 1)[:, 0, :2]
    slip = jnp.where(k < i1, jnp.linalg.norm(foot_n - foot_i, axis=-1), 0.0).max(initial=0.0)
    err = log.error
    n_before = jnp.maximum(before.sum(), 1)
    rms = jnp.sqrt(jnp.sum(jnp.where(before[:, None], err**2, 0.0)) / (n_before * err.shape[1]))
    sat = jnp.sum(before & log.saturated.any(-1)) / n_before
    speed_err = (v - speed) / speed
    return Metrics(
        steps=steps, fell=fell, fall_time=t_fall, fall_cause=cause, speed=v,
        speed_error=speed_err, step_length=L, step_length_error=(L - step_length) / step_length,
        tracking_rms=rms, saturation=sat, slip=slip,
        passed=(steps >= n_steps) & (jnp.abs(speed_err) <= cfg.speed_tol),
    )  # fmt: skip


def failure_reason(m: Metrics, i, n_steps: int) -> str:
    """Why rollout ``i`` (an index into host-side metrics ``m``) did not pass ("" if it
    did): the fall (after how many steps, when, which criterion), too few touchdowns, or the
    speed off its target."""
    if m.passed[i]:
        return ""
    if m.fell[i] and m.steps[i] < n_steps:
        cause = int(m.fall_cause[i])
        why = f" ({FALL_CAUSES[cause - 1]})" if cause > 0 else ""
        return f"fell after {int(m.steps[i])} steps at t = {float(m.fall_time[i]):.2f} s{why}"
    if m.steps[i] < n_steps:
        return f"only {int(m.steps[i])} touchdowns in the rollout"
    e = float(m.speed_error[i])
    return f"speed {'low' if e < 0 else 'high'} by {abs(e):.0%}"


def _masked_mean(x, mask):
    n = mask.sum()
    return jnp.where(n > 0, jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(n, 1), jnp.nan)


@functools.partial(jax.jit, static_argnames=("n_steps", "cfg"))
def batch_metrics(ro, step_length, speed, n_steps: int, height0=None,
                  cfg: MetricsConfig | None = None) -> Metrics:  # fmt: skip
    """Metrics of a (n_gaits, n_perts) batch of rollouts (jitted); targets and height0 per
    gait (height0 default: each rollout's first sample)."""
    G = ro.steps.shape[0]
    h0 = jnp.full(G, jnp.nan) if height0 is None else jnp.asarray(height0)

    def one(r, L, v, h):
        h = jnp.where(jnp.isnan(h), r.log.torso_pos[0, 2], h)
        return metrics(r, L, v, n_steps, h, cfg)

    per_pert = jax.vmap(one, in_axes=(0, None, None, None))
    return jax.vmap(per_pert)(ro, jnp.broadcast_to(step_length, (G,)),
                              jnp.broadcast_to(speed, (G,)), h0)  # fmt: skip


class Settled:
    """A stopping rule for a rollout run in segments (``BatchRollout``'s ``until``): True
    once every rollout of the batch is decided, fallen before its ``n_steps``-th touchdown
    or past it; the metrics then no longer change. Called with each segment's Log
    (..., n_log) and the touchdown counts (...); the first call fixes the initial torso
    heights (as :func:`batch_metrics`' default), falls are remembered across segments."""

    def __init__(self, n_steps: int, cfg: MetricsConfig | None = None):
        self.n_steps, self.cfg = n_steps, cfg
        self.h0 = self.fallen = None
        self.done = False  # the last call's answer

    def __call__(self, log, steps) -> bool:
        if self.h0 is None:  # the first segment's first sample
            self.h0 = np.asarray(log.torso_pos[..., 0, 2])
            self.fallen = np.zeros(self.h0.shape, bool)
        # a fall counts only before the n_steps-th touchdown (the sample's own step count)
        flags = np.asarray(fall_flags(log, self.h0[..., None], self.cfg)) & (
            np.asarray(log.steps) < self.n_steps
        )
        self.fallen |= flags.any(-1)
        self.done = bool(np.all(self.fallen | (np.asarray(steps) >= self.n_steps)))
        return self.done
