"""Digit standing under the whole-body QP controller (:mod:`hzdjax.sim.wbc`): the settled
standing state and its targets, batched MJX standing rollouts under perturbations, and the
``hzdjax simulate --scenario stand`` runner (one rollout per push, a table, ``stand.csv``).

A rollout falls when the torso origin drops below ``FallCriterion.min_height`` or the torso
tilts past ``max_tilt``. Logs are sampled every ``log_dt``; the QP entries of a sample are
the worst over the physics steps since the previous one (its residuals, iterations, steps
whose QP ended neither converged nor acceptable, steps with a clipped command).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import hzdjax.sim.rollout as ro
import hzdjax.sim.wbc as W
from hzdjax.errors import ConfigError
from hzdjax.solver.results import Status

STAND_CSV = "stand.csv"


# ---- the standing state ------------------------------------------------------------------
class Standing(NamedTuple):
    qpos: np.ndarray  # (nq,)
    qvel: np.ndarray  # (nv,)
    target: W.WbcTarget


SETTLE_OMEGA = 40.0  # rad/s, bandwidth of the joint PD hold that lets the springs settle


def _settle(w: W.Wbc, qpos: np.ndarray, duration: float) -> np.ndarray:
    """qpos after ``duration`` s of MuJoCo C under a joint PD hold of the actuated joints
    at their initial angles (kp = I omega^2, kd = 2 I omega, I the joint's mass-matrix
    diagonal): the springs deflect to carry the load, their ringing decays."""
    m = w.robot.sim_mj
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    inertia = np.diag(M)[w.act_dof]
    kp, kd = inertia * SETTLE_OMEGA**2, 2.0 * inertia * SETTLE_OMEGA
    q_hold = qpos[w.act_qadr]
    for _ in range(round(duration / m.opt.timestep)):
        tau = kp * (q_hold - d.qpos[w.act_qadr]) - kd * d.qvel[w.act_dof]
        d.ctrl[:] = np.clip(tau / w.gear, w.ctrl_lo, w.ctrl_hi)
        mujoco.mj_step(m, d)
    return d.qpos.copy()


def standing(w: W.Wbc, settle: float = 0.2, penetration: float = 0.0) -> Standing:
    """An initial standing state and its targets. The nominal keyframe, feet ``penetration``
    (m) into the floor, settled for ``settle`` s (:func:`_settle`; the keyframe's springs
    are at rest under load), then at rest (qvel = 0). Targets: the torso upright at its
    yaw, the CoM over the middle of the feet at its height, the actuated joints at the
    keyframe's angles."""
    from hzdjax.sim.initial import foot_clearance

    robot, m = w.robot, w.robot.sim_mj
    qpos = np.array(robot.qpos_nominal_sim)
    qpos[2] -= foot_clearance(robot, qpos).min() + penetration
    qpos = _settle(w, qpos, settle) if settle > 0 else qpos
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    q = d.xquat[w.sim.torso_body]
    yaw = np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
    com = np.append(d.site_xpos[list(w.foot_site), :2].mean(0), d.subtree_com[0, 2])
    target = W.WbcTarget(
        torso_quat=jnp.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]),
        com=jnp.asarray(com), q_posture=jnp.asarray(robot.qpos_nominal_sim[w.act_qadr]),
    )  # fmt: skip
    return Standing(qpos, np.zeros(m.nv), target)


# ---- batched standing rollouts -------------------------------------------------------------
class StandLog(NamedTuple):
    """Per-sample logs, (n_log, ...) for one rollout; QP entries cover the whole block of
    physics steps since the previous sample (worst case), the others its first step."""

    t: jnp.ndarray
    torso_error: jnp.ndarray  # () rad, torso orientation error
    base_height: jnp.ndarray  # () m, torso body origin
    com: jnp.ndarray  # (3,)
    foot_pos: jnp.ndarray  # (2, 3) left, right foot sites (m)
    foot_tilt: jnp.ndarray  # (2,) angle of each sole's normal from vertical (rad)
    foot_force: jnp.ndarray  # (2,) QP normal force per foot (N)
    tau: jnp.ndarray  # (nu,) QP torques (Nm)
    qp_residual: jnp.ndarray  # (4,) max eq, ineq, dual, compl residual over the block
    qp_iterations: jnp.ndarray  # () int, max over the block
    qp_unsolved: jnp.ndarray  # () int, steps whose QP ended neither converged nor acceptable
    saturated: jnp.ndarray  # () int, steps with a clipped ctrl
    fallen: jnp.ndarray  # () bool, the fall criterion has held at some step so far


class StandRollout(NamedTuple):
    log: StandLog
    fell: jnp.ndarray  # () bool
    t_fall: jnp.ndarray  # () s, first step with the fall criterion (inf: none)


class FallCriterion(NamedTuple):
    min_height: float = 0.7  # m, torso origin (Digit stands at ~1.03 m)
    max_tilt: float = 0.5  # rad, torso z axis from vertical


def _fallen(d: mjx.Data, torso: int, fc: FallCriterion):
    tilt = jnp.arccos(jnp.clip(d.xmat[torso, 2, 2], -1.0, 1.0))
    return (d.xpos[torso, 2] < fc.min_height) | (tilt > fc.max_tilt)


def _sample(w: W.Wbc, d: mjx.Data, info: W.WbcInfo, fallen) -> StandLog:
    torso, feet = w.sim.torso_body, jnp.asarray(w.foot_site)
    res = jnp.stack(list(info.residuals))
    ok = (info.status == int(Status.CONVERGED)) | (info.status == int(Status.ACCEPTABLE))
    return StandLog(
        t=d.time, torso_error=info.torso_error, base_height=d.xpos[torso, 2], com=info.com,
        foot_pos=d.site_xpos[feet],
        foot_tilt=jnp.arccos(jnp.clip(d.site_xmat[feet][:, 2, 2], -1.0, 1.0)),
        foot_force=info.force[..., 2].sum(-1), tau=info.tau, qp_residual=res,
        qp_iterations=info.iterations, qp_unsolved=(~ok).astype(int),
        saturated=info.saturated.any().astype(int), fallen=fallen,
    )  # fmt: skip


def _merge(acc: StandLog, new: StandLog) -> StandLog:
    """Fold one more physics step into a block's sample."""
    return acc._replace(
        qp_residual=jnp.maximum(acc.qp_residual, new.qp_residual),
        qp_iterations=jnp.maximum(acc.qp_iterations, new.qp_iterations),
        qp_unsolved=acc.qp_unsolved + new.qp_unsolved, saturated=acc.saturated + new.saturated,
        fallen=acc.fallen | new.fallen,
    )  # fmt: skip


def stand_one(w: W.Wbc, cfg: W.WbcConfig, m: mjx.Model, target: W.WbcTarget, qpos0, qvel0,
              pert: ro.Perturbation, n_log: int, log_every: int,
              fc: FallCriterion) -> StandRollout:  # fmt: skip
    """One standing rollout of n_log x log_every physics steps (jit/vmap-able)."""
    d = mjx.make_data(m).replace(qpos=qpos0, qvel=qvel0 + pert.dqvel)
    tb, nbody = w.sim.torso_body, w.robot.sim_mj.nbody

    def physics(carry, i):
        d, fell, t_fall, smp = carry
        xfrc = ro.push_wrench(w.sim, pert, d.time, nbody)
        t0 = d.time
        d, info = W.physics_step(w, m, d, target, xfrc, cfg)
        now = _fallen(d, tb, fc)
        t_fall = jnp.where(now & ~fell, t0, t_fall)
        fell = fell | now
        new = _sample(w, d, info, fell)._replace(t=t0)
        smp = jax.lax.cond(i == 0, lambda: new, lambda: _merge(smp, new))
        return (d, fell, t_fall, smp), None

    # the sample's layout, from one traced step (nothing of it is kept)
    smp0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(
        lambda: _sample(w, d, W.physics_step(w, m, d, target, jnp.zeros((nbody, 6)), cfg)[1],
                        jnp.asarray(False))))  # fmt: skip

    def block(carry, _):
        d, fell, t_fall = carry
        (d, fell, t_fall, smp), _ = jax.lax.scan(physics, (d, fell, t_fall, smp0),
                                                 jnp.arange(log_every))  # fmt: skip
        return (d, fell, t_fall), smp

    init = (d, jnp.asarray(False), jnp.asarray(jnp.inf, qpos0.dtype))
    (d, fell, t_fall), log = jax.lax.scan(block, init, None, length=n_log)
    return StandRollout(log=log, fell=fell, t_fall=t_fall)


def make_stand_rollout(w: W.Wbc, duration: float, log_dt: float = 0.01,
                       fall: FallCriterion | None = None):  # fmt: skip
    """A jitted f(target, qpos0, qvel0, perts, config=None) -> StandRollout with arrays
    (n_perts, ...): one standing rollout per perturbation (push on the torso, torso mass,
    friction, initial velocity: :class:`hzdjax.sim.rollout.Perturbation`), the WBC at every
    physics step; ``config`` (a W.WbcConfig, traced: no recompilation) defaults to w.config.
    On a 2-core CPU with jaxlib 0.10.2, batches of 8 or more were seen to hang inside XLA's
    runtime (benchmarks/bench_wbc.py says more); batches of up to 4 ran every time."""
    fc = fall or FallCriterion()
    log_every = max(1, round(log_dt / w.sim.timestep))
    n_log = int(np.ceil(duration / (log_every * w.sim.timestep)))

    def run(target, qpos0, qvel0, perts, cfg):
        models, axes = ro.batched_model(w.sim, perts)
        one = lambda m, pe: stand_one(w, cfg, m, target, qpos0, qvel0, pe, n_log, log_every, fc)
        return jax.vmap(one, in_axes=(axes, 0))(models, perts)

    jitted = jax.jit(run)

    def f(target, qpos0, qvel0, perts, config: W.WbcConfig | None = None) -> StandRollout:
        cfg = w.config if config is None else config
        if not any(isinstance(v, jax.core.Tracer) for v in cfg):
            W.check_config(cfg)
        return jitted(target, qpos0, qvel0, perts, jax.tree.map(jnp.asarray, cfg))

    return f


# ---- the stand scenario (hzdjax simulate --scenario stand) --------------------------------
STAND_COLUMNS = (
    "perturbation", "fell", "t_fall", "max_torso_error_deg", "final_torso_error_deg",
    "min_base_height", "qp_max_iterations", "qp_unsolved_steps", "qp_eq_residual",
    "qp_ineq_residual", "qp_dual_residual", "qp_compl_residual", "saturated_steps",
)  # fmt: skip
CPU_BATCH = 4  # rollouts per call on a CPU (make_stand_rollout's note on XLA CPU hangs)


class StandResult(NamedTuple):
    rows: list  # dicts with STAND_COLUMNS, one per perturbation ("none" first)
    csv: Path
    seconds: float


def summarize(out: StandRollout, k: int, text: str) -> dict:
    """One row of stand.csv from rollout ``k`` of a batch."""
    L = jax.tree.map(lambda a: np.asarray(a)[k], out.log)
    res = L.qp_residual.max(0)
    return {
        "perturbation": text, "fell": bool(np.asarray(out.fell)[k]),
        "t_fall": float(np.asarray(out.t_fall)[k]),
        "max_torso_error_deg": float(np.degrees(L.torso_error.max())),
        "final_torso_error_deg": float(np.degrees(L.torso_error[-1])),
        "min_base_height": float(L.base_height.min()),
        "qp_max_iterations": int(L.qp_iterations.max()),
        "qp_unsolved_steps": int(L.qp_unsolved.sum()),
        "qp_eq_residual": float(res[0]), "qp_ineq_residual": float(res[1]),
        "qp_dual_residual": float(res[2]), "qp_compl_residual": float(res[3]),
        "saturated_steps": int(L.saturated.sum()),
    }  # fmt: skip


def parse_pushes(pushes, seconds: float) -> list:
    """``FX,FY,FZ@T:DURATION`` specs (the command line's ``--push``) -> Spec list, "none"
    first; pushes that start after the rollout ends are rejected."""
    from hzdjax.sim.validate import Spec, parse_perturbation

    if not (np.isfinite(seconds) and seconds > 0):
        raise ConfigError(None, "--seconds", f"{seconds!r}: must be a duration > 0 s")
    specs = [Spec("none", {})]
    for text in pushes:
        try:
            s = parse_perturbation(f"push:{str(text).strip()}", "--push")
        except ConfigError:
            why = "expected FX,FY,FZ@T:DURATION (N, s, s; start >= 0, duration > 0)"
            raise ConfigError(None, "--push", f"{text!r}: {why}, e.g. 0,80,0@1:0.2") from None
        if s.kw["push_start"] >= seconds:
            raise ConfigError(None, "--push", f"{text!r}: starts at {s.kw['push_start']:g} s, "
                              f"not before the rollout's end ({seconds:g} s)")  # fmt: skip
        if any(p.text == str(text).strip() for p in specs):
            raise ConfigError(None, "--push", f"{text!r} given twice")
        specs.append(Spec(str(text).strip(), s.kw))
    return specs


def simulate_stand(robot="digit", pushes=(), seconds: float = 5.0, out=None) -> StandResult:
    """Digit standing for ``seconds`` under the WBC, unpushed and under each push (world
    force at the torso, ``FX,FY,FZ@T:DURATION``): batched MJX rollouts; one row per rollout
    in ``out/stand.csv`` (default runs/stand-ROBOT)."""
    import hzdjax
    from hzdjax.library import csv_text
    from hzdjax.sweep.runner import write_atomic

    specs = parse_pushes(pushes, seconds)
    hzdjax.enable_compilation_cache()
    rb = hzdjax.load_robot(robot) if isinstance(robot, str | Path) else robot
    w = W.make_wbc(rb)
    st = standing(w)
    f = make_stand_rollout(w, seconds)
    batch = CPU_BATCH if jax.default_backend() == "cpu" else len(specs)
    perts = [ro.nominal(rb, **s.kw) for s in specs]
    rows = []
    for i in range(0, len(perts), batch):
        part = perts[i : i + batch]
        part = part + [part[-1]] * (min(batch, len(perts)) - len(part))  # one shape: one compile
        res = f(st.target, jnp.asarray(st.qpos), jnp.asarray(st.qvel), ro.stack(part))
        rows += [summarize(res, k, specs[i + k].text) for k in range(min(batch, len(perts) - i))]
    folder = Path(out) if out is not None else Path("runs") / f"stand-{rb.name}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / STAND_CSV
    text = csv_text(STAND_COLUMNS, rows)
    write_atomic(path, lambda fh: fh.write(text.encode()))
    return StandResult(rows, path, float(seconds))
