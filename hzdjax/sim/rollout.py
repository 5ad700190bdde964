"""Closed-loop rollouts of the sim model: batched MJX (vmap over gaits x perturbations of a
lax.scan of mjx.step, the controller at every physics step) and the same loop on MuJoCo C
(mj_step in Python, the same jitted controller) for parity checks. Both hold a robot still
once it is well past a fall (:func:`halted`).

Logs are subsampled: one sample every ``log_every`` physics steps, taken at the start of
that physics step (the state the controller saw and what it sent). As in MuJoCo, after a
step the positions of bodies and sites, the contacts and the constraint forces belong to
the step's start (its forward pass) while qpos/qvel are the integrated ones; both backends
read the same fields, so they agree. Touchdowns are recorded exactly, as events (time, both
feet, torso), event 0 being the start.

Perturbations (one :class:`Perturbation` per rollout, batched along a leading axis): a push
on the torso body (world force, start, duration; through xfrc_applied, at the body's centre
of mass), the torso's mass and inertia scaled, the contact friction scaled (pair and geom
sliding friction), and an initial velocity offset. Mass and friction enter through a
batched mjx Model (``vmap`` with in_axes on those fields); the solver's diagonal
approximations (invweight) stay those of the nominal model, as usual for such sweeps.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from hzdjax.robot import Robot
from hzdjax.sim.control import (
    ControlConfig,
    ControlInfo,
    Controller,
    ControlParams,
    ControlState,
    Sensed,
    control,
    initial_control_state,
    make_controller,
)
from hzdjax.sim.initial import foot_geoms

MAX_EVENTS = 64  # touchdowns recorded per rollout (later ones are counted, not stored)
# A robot well past a fall is held still (``halt``): torso origin below this fraction of its
# start height, or the torso tilted more than HALT_TILT. Both lie beyond the metrics' fall
# criteria (hzdjax.sim.metrics.MetricsConfig: 0.7 and 45 deg), which therefore fire first;
# what follows a fall does not count. Held, a robot's state stops changing (its clock runs
# on): a fallen robot's chaotic contacts and hard QPs would otherwise set the iteration
# counts of every while loop of the batch (the solver's, the line search's, the QP's).
HALT_HEIGHT_FRACTION = 0.5
HALT_TILT = np.pi / 3
_BATCHED_FIELDS = ("body_mass", "body_inertia", "geom_friction", "pair_friction")


class Perturbation(NamedTuple):
    push: jnp.ndarray  # (3,) world force on the torso (N)
    push_start: jnp.ndarray  # () s
    push_duration: jnp.ndarray  # () s
    mass_scale: jnp.ndarray  # () torso mass and inertia factor
    friction_scale: jnp.ndarray  # () sliding friction factor
    dqvel: jnp.ndarray  # (nv_sim,) added to the initial qvel


def nominal(robot: Robot, **kw) -> Perturbation:
    """No perturbation (fields in ``kw`` override)."""
    p = Perturbation(
        push=jnp.zeros(3), push_start=jnp.zeros(()), push_duration=jnp.zeros(()),
        mass_scale=jnp.ones(()), friction_scale=jnp.ones(()), dqvel=jnp.zeros(robot.sim_mj.nv),
    )  # fmt: skip
    return p._replace(**{k: jnp.asarray(v, jnp.float64) for k, v in kw.items()})


def on_host():
    """A context for the per-gait preparation of rollouts (controller parameters, initial
    states: a few hundred small eager JAX ops and jits a gait) on the CPU backend: on a GPU
    each of them is a kernel launch or a compile (272 s for the 121 gaits of the 11 x 11
    Digit library on an H200, measured), on the CPU milliseconds. Leave the context with
    :func:`stack` (or ``jnp.asarray(np.asarray(x))``) to place the results on the default
    device."""
    import contextlib

    if jax.default_backend() == "cpu":
        return contextlib.nullcontext()
    return jax.default_device(jax.devices("cpu")[0])


def stack(items):
    """Stack pytrees (perturbations, controller params) along a new leading axis, on the
    default device (whatever device the items are on: see :func:`on_host`)."""
    return jax.tree.map(lambda *x: jnp.asarray(np.stack([np.asarray(a) for a in x])), *items)


class Log(NamedTuple):
    """Per-sample logs, (n_log, ...) for one rollout."""

    t: jnp.ndarray
    qpos: jnp.ndarray  # (n, nq)
    qvel: jnp.ndarray  # (n, nv); base velocity = qvel[:, :3] (planar) or [:, :6] (free)
    torso_pos: jnp.ndarray  # (n, 3) torso body origin, world
    torso_quat: jnp.ndarray  # (n, 4) torso body orientation, world
    foot_pos: jnp.ndarray  # (n, 2, 3) left, right foot sites
    foot_force: jnp.ndarray  # (n, 2) normal contact force per foot (N)
    contact: jnp.ndarray  # (n, 2) bool, foot force above the touchdown threshold
    other_contact: jnp.ndarray  # (n,) bool, a non-foot geom touching the floor
    min_body_height: jnp.ndarray  # (n,) lowest origin of the bodies that carry no foot geom
    error: jnp.ndarray  # (n, nu) output tracking error (rad)
    saturated: jnp.ndarray  # (n, nu_sim) bool
    tau: jnp.ndarray  # (n,)
    stance: jnp.ndarray  # (n,) int
    steps: jnp.ndarray  # (n,) int


class Events(NamedTuple):
    """Touchdowns, (MAX_EVENTS, ...); event 0 is the start; unused rows have t = nan."""

    t: jnp.ndarray
    foot_pos: jnp.ndarray  # (K, 2, 3) both feet at the event
    torso_pos: jnp.ndarray  # (K, 3)
    stance: jnp.ndarray  # (K,) the new stance side


class Rollout(NamedTuple):
    log: Log
    events: Events
    steps: jnp.ndarray  # () touchdowns in the whole rollout


@dataclasses.dataclass(frozen=True)
class SimSetup:
    """Static structure of the rollouts of one robot (indices, tables, the controller)."""

    robot: Robot
    ctl: Controller
    mx: mjx.Model
    timestep: float
    torso_body: int
    foot_sites: tuple[int, int]
    geom_side: np.ndarray  # (ngeom,) 0 left foot, 1 right foot, -1 other
    floor: int
    other_bodies: np.ndarray  # bodies (world excluded) that carry no foot geom
    con_rows: np.ndarray  # (ncon_mjx, rmax) efc rows of each MJX contact's normal force
    con_mask: np.ndarray  # (ncon_mjx, rmax) which of them are used
    ctl_fn: object  # the controller jitted for the C loop: (params, state, Sensed) -> ...


def setup(robot: Robot, config: ControlConfig | None = None) -> SimSetup:
    """The rollouts' static structure for ``robot`` (controller settings ``config``)."""
    m = robot.sim_mj
    mx = mjx.put_model(m)
    left, right, floor = foot_geoms(robot)
    side = -np.ones(m.ngeom, int)
    side[left], side[right] = 0, 1
    foot_bodies = {int(m.geom_bodyid[g]) for g in left + right}
    others = np.array([b for b in range(1, m.nbody) if b not in foot_bodies])
    c = mjx.make_data(mx)._impl.contact
    # normal force of a contact: its first efc row (elliptic) or the sum of its 2 (dim - 1)
    # pyramid edges (pyramidal), as mj_contactForce
    n_rows = [1 if (m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC or dm == 1) else 2 * (dm - 1)
              for dm in c.dim]  # fmt: skip
    rmax = max(n_rows, default=1)
    rows = np.zeros((len(n_rows), rmax), int)
    mask = np.zeros((len(n_rows), rmax), bool)
    for i, (a, n) in enumerate(zip(c.efc_address, n_rows, strict=True)):
        rows[i, :n], mask[i, :n] = a + np.arange(n), a >= 0
    ctl = make_controller(robot, config)
    return SimSetup(
        robot=robot, ctl=ctl, mx=mx, timestep=float(m.opt.timestep),
        torso_body=int(m.site(robot.torso_site).bodyid[0]),
        foot_sites=tuple(int(m.site(robot.contacts[s].site).id) for s in ("left", "right")),
        geom_side=side, floor=floor, other_bodies=others, con_rows=rows, con_mask=mask,
        ctl_fn=jax.jit(lambda p, cs, s: control(ctl, p, cs, s)),
    )  # fmt: skip


# ---- the model under a perturbation ----------------------------------------------------


def perturbed_model(sx: SimSetup, p: Perturbation, mx: mjx.Model | None = None) -> mjx.Model:
    mx = sx.mx if mx is None else mx
    b = sx.torso_body
    return mx.replace(
        body_mass=mx.body_mass.at[b].multiply(p.mass_scale),
        body_inertia=mx.body_inertia.at[b].multiply(p.mass_scale),
        geom_friction=mx.geom_friction.at[:, 0].multiply(p.friction_scale),
        pair_friction=mx.pair_friction.at[:, :2].multiply(p.friction_scale),
    )


def batched_model(sx: SimSetup, perts: Perturbation):
    """(model with the perturbed fields batched along axis 0, its vmap in_axes)."""
    fields = jax.vmap(lambda p: {k: getattr(perturbed_model(sx, p), k) for k in _BATCHED_FIELDS})(
        perts
    )
    models = sx.mx.replace(**fields)
    axes = jax.tree.map(lambda _: None, sx.mx)
    return models, axes.replace(**dict.fromkeys(_BATCHED_FIELDS, 0))


def apply_model(m: mujoco.MjModel, sx: SimSetup, p: Perturbation) -> mujoco.MjModel:
    """The same perturbation on a copy of a MuJoCo C model."""
    import copy

    m = copy.copy(m)
    s, f = float(p.mass_scale), float(p.friction_scale)
    m.body_mass[sx.torso_body] *= s
    m.body_inertia[sx.torso_body] *= s
    m.geom_friction[:, 0] *= f
    m.pair_friction[:, :2] *= f
    return m


# ---- sensing ----------------------------------------------------------------------------


class Observed(NamedTuple):
    sensed: Sensed
    foot_pos: jnp.ndarray  # (2, 3)
    torso_pos: jnp.ndarray
    torso_quat: jnp.ndarray
    other_contact: jnp.ndarray
    min_body_height: jnp.ndarray


def sense_mjx(sx: SimSetup, d: mjx.Data) -> Observed:
    c = d._impl.contact
    f_rows = d._impl.efc_force[jnp.asarray(sx.con_rows)] * jnp.asarray(sx.con_mask)
    fn = f_rows.sum(-1)  # (ncon,)
    side = jnp.asarray(sx.geom_side)
    g = c.geom
    s = jnp.where(g >= 0, side[jnp.maximum(g, 0)], -1)  # (ncon, 2)
    on_floor = (g == sx.floor).any(-1)
    foot = jnp.stack([((s == k).any(-1) & on_floor) for k in (0, 1)])  # (2, ncon)
    force = (foot * fn).sum(-1)
    other = on_floor & ~foot.any(0) & (c.dist < 0)
    return _observed(sx, jnp, d.time, d.qpos, d.qvel, force, d.site_xpos, d.xpos, d.xquat,
                     other.any())  # fmt: skip


def sense_c(sx: SimSetup, m: mujoco.MjModel, d: mujoco.MjData) -> Observed:
    force = np.zeros(2)
    other = False
    f6 = np.zeros(6)
    for i in range(d.ncon):
        con = d.contact[i]
        g1, g2 = int(con.geom[0]), int(con.geom[1])
        if sx.floor not in (g1, g2):
            continue
        k = max(sx.geom_side[g1], sx.geom_side[g2])
        mujoco.mj_contactForce(m, d, i, f6)
        if k >= 0:
            force[k] += f6[0]
        elif con.dist < 0:
            other = True
    return _observed(sx, np, d.time, d.qpos.copy(), d.qvel.copy(), force, d.site_xpos, d.xpos,
                     d.xquat, other)  # fmt: skip


def _observed(sx, xp, t, qpos, qvel, force, site_xpos, xpos, xquat, other) -> Observed:
    """The same observation from MJX (xp = jnp) or MuJoCo C (xp = np) data fields."""
    feet = xp.asarray(site_xpos)[np.asarray(sx.foot_sites)]
    sensed = Sensed(t=xp.asarray(t), qpos=xp.asarray(qpos), qvel=xp.asarray(qvel),
                    foot_force=xp.asarray(force), foot_x=feet[:, 0], foot_y=feet[:, 1])  # fmt: skip
    return Observed(
        sensed=sensed, foot_pos=feet, torso_pos=xp.array(xpos[sx.torso_body]),
        torso_quat=xp.array(xquat[sx.torso_body]), other_contact=xp.asarray(other),
        min_body_height=xp.asarray(xpos)[sx.other_bodies][:, 2].min(),
    )  # fmt: skip


def push_wrench(sx: SimSetup, p: Perturbation, t, nbody: int):
    on = (t >= p.push_start) & (t < p.push_start + p.push_duration)
    f = jnp.where(on, p.push, 0.0)
    return jnp.zeros((nbody, 6), f.dtype).at[sx.torso_body, :3].set(f)


# ---- one control + physics step, shared bookkeeping --------------------------------------


def _sample(sx: SimSetup, ob: Observed, info: ControlInfo, cs: ControlState) -> Log:
    s = ob.sensed
    return Log(
        t=s.t, qpos=s.qpos, qvel=s.qvel, torso_pos=ob.torso_pos, torso_quat=ob.torso_quat,
        foot_pos=ob.foot_pos, foot_force=s.foot_force,
        contact=s.foot_force > sx.ctl.force_threshold, other_contact=ob.other_contact,
        min_body_height=ob.min_body_height, error=info.error, saturated=info.saturated,
        tau=info.tau, stance=cs.stance, steps=cs.steps,
    )  # fmt: skip


def _empty_events(dtype) -> Events:
    K = MAX_EVENTS
    return Events(t=jnp.full(K, jnp.nan, dtype), foot_pos=jnp.zeros((K, 2, 3), dtype),
                  torso_pos=jnp.zeros((K, 3), dtype), stance=jnp.zeros(K, int))  # fmt: skip


def _record(ev: Events, idx, happened, ob: Observed, stance) -> Events:
    i = jnp.minimum(idx, MAX_EVENTS - 1)
    ok = happened & (idx < MAX_EVENTS)
    put = lambda a, v: a.at[i].set(jnp.where(ok, v, a[i]))
    return Events(
        t=put(ev.t, ob.sensed.t),
        foot_pos=put(ev.foot_pos, ob.foot_pos),
        torso_pos=put(ev.torso_pos, ob.torso_pos),
        stance=put(ev.stance, stance),
    )


# ---- MJX ----------------------------------------------------------------------------------


def _init_mjx(sx: SimSetup, m: mjx.Model, qpos, qvel):
    d = mjx.make_data(m)
    d = mjx.forward(m, d.replace(qpos=qpos, qvel=qvel))
    return d


def step_params(params: ControlParams, steps) -> ControlParams:
    """A schedule's parameters for step number ``steps`` (leaves (K, ...); the last one
    holds after K steps)."""
    return jax.tree.map(lambda a: a[jnp.minimum(steps, a.shape[0] - 1)], params)


def pd_step(sx: SimSetup):
    """The default rollout step: the PD output controller (:func:`control`), mjx.step.
    A step is (m, d, params, state, Observed, xfrc) -> (d, state, ControlInfo)."""

    def step(m, d, pr, cs, ob, xfrc):
        cs, ctrl, info = control(sx.ctl, pr, cs, ob.sensed)
        return mjx.step(m, d.replace(ctrl=ctrl, xfrc_applied=xfrc)), cs, info

    return step


def _start_one(sx: SimSetup, m: mjx.Model, qpos0, qvel0, pert: Perturbation):
    """A rollout's carry at t = 0: (mjx.Data, ControlState, Events with the start)."""
    d = _init_mjx(sx, m, qpos0, qvel0 + pert.dqvel)
    cs = initial_control_state(qpos0.dtype, qpos0[0])
    ev = _record(_empty_events(qpos0.dtype), 0, jnp.asarray(True), sense_mjx(sx, d), cs.stance)
    return d, cs, ev


def halted(ob: Observed, height0):
    """True once a robot is well past a fall (HALT_HEIGHT_FRACTION, HALT_TILT); ``height0``:
    its torso's start height. Arithmetic only (numpy or jnp alike: MuJoCo C's loop calls it
    at every physics step); the tilt as in :func:`hzdjax.sim.metrics.tilt`, by its cosine."""
    q = ob.torso_quat
    cos_tilt = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)  # the torso's R[2, 2]
    return (ob.torso_pos[2] < HALT_HEIGHT_FRACTION * height0) | (cos_tilt < np.cos(HALT_TILT))


def _advance_one(sx: SimSetup, m: mjx.Model, params: ControlParams, pert: Perturbation, carry,
                 n_log: int, log_every: int, scheduled: bool, step, halt: bool = True):  # fmt: skip
    """n_log * log_every physics steps from ``carry``: (carry, Log of n_log samples);
    ``halt``: a robot past a fall is held still (:func:`halted`)."""
    step = pd_step(sx) if step is None else step
    nbody = sx.robot.sim_mj.nbody
    d, cs, ev = carry

    def physics(carry, i):
        d, cs, ev, smp = carry
        ob = sense_mjx(sx, d)
        pr = step_params(params, cs.steps) if scheduled else params
        d_new, cs_new, info = step(m, d, pr, cs, ob, push_wrench(sx, pert, d.time, nbody))
        touchdown = info.touchdown
        if halt:  # held still past a fall (see HALT_HEIGHT_FRACTION); the clock runs on
            down = halted(ob, ev.torso_pos[0, 2])
            keep = lambda old, new: jnp.where(down, old, new)
            # the solver warm-started from this very state: the next (identical) step
            # converges at once
            held = jax.tree.map(keep, d, d_new)
            d_new = held.replace(time=d_new.time, qacc_warmstart=d_new.qacc_warmstart)
            cs_new = jax.tree.map(keep, cs, cs_new)
            touchdown = touchdown & ~down
        d, cs = d_new, cs_new
        ev = _record(ev, cs.steps, touchdown, ob, cs.stance)
        new = _sample(sx, ob, info, cs)
        smp = jax.tree.map(lambda a, b: jnp.where(i == 0, a, b), new, smp)
        return (d, cs, ev, smp), None

    pr0 = step_params(params, 0) if scheduled else params
    shapes = jax.eval_shape(lambda: _sample_shape(sx, pr0, cs, sense_mjx(sx, d)))
    smp0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    def block(carry, _):
        d, cs, ev = carry
        (d, cs, ev, smp), _ = jax.lax.scan(physics, (d, cs, ev, smp0), jnp.arange(log_every))
        return (d, cs, ev), smp

    return jax.lax.scan(block, (d, cs, ev), None, length=n_log)


def rollout_mjx_one(sx: SimSetup, m: mjx.Model, params: ControlParams, qpos0, qvel0,
                    pert: Perturbation, n_log: int, log_every: int,
                    scheduled: bool = False, step=None, halt: bool = True) -> Rollout:  # fmt: skip
    """One MJX rollout of n_log * log_every physics steps (jit/vmap-able). ``scheduled``:
    params carry a leading step axis and step k (counted in touchdowns) uses params[k].
    ``step``: the controller and physics step (default :func:`pd_step`; the whole-body QP:
    :func:`hzdjax.sim.wbc_walk.make_walk_step`). ``halt``: see :func:`halted`."""
    carry = _start_one(sx, m, qpos0, qvel0, pert)
    (_, cs, ev), log = _advance_one(sx, m, params, pert, carry, n_log, log_every, scheduled,
                                    step, halt)  # fmt: skip
    return Rollout(log=log, events=ev, steps=cs.steps)


def _sample_shape(sx, params, cs, ob) -> Log:
    _, _, info = control(sx.ctl, params, cs, ob.sensed)
    return _sample(sx, ob, info, cs)


class BatchRollout:
    """A batched MJX rollout, ``f(params, qpos0, qvel0, perts) -> Rollout`` with arrays
    (n_gaits, n_perts, ...), run as ``segments`` jitted calls of ``blocks`` log samples each
    (one compiled program, called again on its own carry): long rollouts report progress
    and can stop at a deadline. See :func:`make_rollout`."""

    def __init__(self, sx: SimSetup, n_log: int, log_every: int, segments: int,
                 scheduled: bool, step, halt: bool = True):  # fmt: skip
        self.sx, self.log_every, self.segments = sx, log_every, segments
        self.blocks = -(-n_log // segments)  # log samples per segment
        self.n_log = self.blocks * segments  # the duration rounded up to whole segments
        self.physics_steps = self.n_log * log_every

        def start(params, qpos0, qvel0, perts):
            models, axes = batched_model(sx, perts)
            one = lambda m, q, v, pe: _start_one(sx, m, q, v, pe)
            over_perts = jax.vmap(one, in_axes=(axes, None, None, 0))
            return jax.vmap(over_perts, in_axes=(None, 0, 0, None))(models, qpos0, qvel0, perts)

        def advance(params, perts, carry):
            models, axes = batched_model(sx, perts)
            one = lambda m, pr, pe, c: _advance_one(sx, m, pr, pe, c, self.blocks, log_every,
                                                    scheduled, step, halt)  # fmt: skip
            over_perts = jax.vmap(one, in_axes=(axes, None, 0, 0))
            return jax.vmap(over_perts, in_axes=(None, 0, None, 0))(models, params, perts, carry)

        self._start, self._advance = jax.jit(start), jax.jit(advance)
        self._compiled = None

    def compile(self, params, qpos0, qvel0, perts) -> None:
        """Compile ahead of time for these shapes (later calls with them skip tracing)."""
        start = self._start.lower(params, qpos0, qvel0, perts).compile()
        carry = jax.eval_shape(self._start, params, qpos0, qvel0, perts)
        self._compiled = (start, self._advance.lower(params, perts, carry).compile())

    def __call__(self, params, qpos0, qvel0, perts, progress=None,
                 deadline: float | None = None, until=None) -> Rollout:  # fmt: skip
        """``progress(k, segments)`` after each segment (results ready); ``deadline`` (a
        time.perf_counter() value): stop after the segment that passes it; ``until(log,
        steps)`` (the segment's Log and the touchdown counts, (n_gaits, n_perts, ...)):
        stop once it returns True (:class:`hzdjax.sim.metrics.Settled`). A stopped Rollout
        is shorter: its log has fewer samples (``out.log.t.shape[2]``)."""
        start, advance = self._compiled or (self._start, self._advance)
        carry = start(params, qpos0, qvel0, perts)
        logs = []
        for k in range(self.segments):
            carry, log = advance(params, perts, carry)
            logs.append(log)
            if progress is not None or deadline is not None:
                jax.block_until_ready(log)
            if progress is not None:
                progress(k + 1, self.segments)
            if deadline is not None and time.perf_counter() > deadline:
                break
            if until is not None and until(log, carry[1].steps):
                break
        _, cs, ev = carry
        log = logs[0] if len(logs) == 1 else jax.tree.map(
            lambda *a: jnp.concatenate(a, axis=2), *logs)  # fmt: skip
        return Rollout(log=log, events=ev, steps=cs.steps)


def make_rollout(sx: SimSetup, duration: float, log_dt: float = 0.01, scheduled: bool = False,
                 step=None, segment: float | None = None,
                 halt: bool = True) -> BatchRollout:  # fmt: skip
    """A batched rollout f(params, qpos0, qvel0, perts) -> Rollout with arrays
    (n_gaits, n_perts, ...): params/qpos0/qvel0 batched over gaits (axis 0), perturbations
    (batched Perturbation) shared by every gait. ``scheduled``: each gait's params carry a
    step axis after the gait axis (a schedule of gaits, see :func:`step_params`). ``step``:
    see :func:`rollout_mjx_one`. ``segment`` (s): run as jitted calls of about this much
    simulated time each (the duration then rounded up to whole segments); default one call.
    ``halt``: a robot past a fall is held still (:func:`halted`; False: simulated on)."""
    log_every = max(1, round(log_dt / sx.timestep))
    n_log = int(np.ceil(duration / (log_every * sx.timestep)))
    segments = 1
    if segment is not None:
        if not segment > 0:
            raise ValueError(f"make_rollout: segment must be > 0 s, got {segment!r}")
        segments = max(1, int(np.ceil(duration / segment)))
    return BatchRollout(sx, n_log, log_every, min(segments, n_log), scheduled, step, halt)


# ---- MuJoCo C -----------------------------------------------------------------------------


def rollout_c(sx: SimSetup, params: ControlParams, qpos0, qvel0, pert: Perturbation,
              duration: float, log_dt: float = 0.01, halt: bool = True,
              ctl_fn=None) -> Rollout:  # fmt: skip
    """The same closed loop on MuJoCo C: mj_step in a Python loop, the same controller
    (jitted once per SimSetup), one Perturbation; numpy logs of the same layout; ``halt``
    as in MJX (:func:`halted`: held still, no physics step). ``ctl_fn``: another controller
    (params, ControlState, Sensed) -> (ControlState, ctrl, ControlInfo), jitted (e.g. the
    walking QP's, :func:`hzdjax.sim.wbc_walk.make_walk_controller`); default the
    SimSetup's."""
    log_every = max(1, round(log_dt / sx.timestep))
    n_log = int(np.ceil(duration / (log_every * sx.timestep)))
    m = apply_model(sx.robot.sim_mj, sx, pert)
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = np.asarray(qpos0), np.asarray(qvel0) + np.asarray(pert.dqvel)
    mujoco.mj_forward(m, d)
    ctl_fn = sx.ctl_fn if ctl_fn is None else ctl_fn
    cs = initial_control_state(x0=float(d.qpos[0]))
    ob = sense_c(sx, m, d)
    ev = _record(_empty_events(jnp.float64), 0, jnp.asarray(True), ob, cs.stance)
    height0 = float(ob.torso_pos[2])
    samples = []
    t_on, t_off = float(pert.push_start), float(pert.push_start + pert.push_duration)
    push = np.asarray(pert.push)
    for k in range(n_log * log_every):
        ob = sense_c(sx, m, d)
        down = halt and bool(halted(ob, height0))  # numpy: no dispatch
        cs_new, ctrl, info = ctl_fn(params, cs, ob.sensed)
        if not down:
            cs = cs_new
            if bool(info.touchdown):
                ev = _record(ev, cs.steps, jnp.asarray(True), ob, cs.stance)
        if k % log_every == 0:
            samples.append(_sample(sx, ob, info, cs))
        if down:  # held still; the clock runs on
            d.time += m.opt.timestep
            continue
        d.ctrl[:] = np.asarray(ctrl)
        d.xfrc_applied[sx.torso_body, :3] = push if t_on <= d.time < t_off else 0.0
        mujoco.mj_step(m, d)
    log = jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *samples)
    return Rollout(log=log, events=ev, steps=cs.steps)
