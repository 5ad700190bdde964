"""Gaits in simulation (hzdjax.sim) on the five-link walker: initial state, controller,
MJX against MuJoCo C, walking, a push that fells it, Floquet multipliers; Digit (slow)."""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import hzdjax.model as hm
import hzdjax.sim.metrics as mt
import hzdjax.sim.rollout as ro
from hzdjax.collocation import GaitConfig, GaitProblem, generic_guess
from hzdjax.sim.control import (
    ControlConfig,
    Sensed,
    control,
    control_params,
    initial_control_state,
    references,
)
from hzdjax.sim.initial import foot_clearance, initial_state

N_INTERVALS = 10
STEP, SPEED = 0.4, 0.8  # test_gait's targets (T = 0.5 s)
N_STEPS = 6  # steps the gait must walk in MJX
DURATION = 5.0  # s of MJX rollout: ~8 steps of the state-phase closed loop (0.55-0.6 s each)
STATE = ControlConfig(phase="state")
TIME = ControlConfig(phase="time")
# MJX and MuJoCo C run the same float64 algorithms (sphere-plane pairs, Newton solver) and
# the same jitted controller: measured 2e-15 over the first step; 1e-8 leaves room for
# solver iteration counts that end differently, far below any physical effect.
PARITY_TOL = 1e-8
# jacfwd through RK4, guard and impact vs central differences (step 1e-6) of the same
# float64 map: truncation ~ eps^2 |P'''| and rounding ~ 1e-16 / eps, ~1e-8 relative (measured
# 9e-9); 1e-6 relative to max |DP|.
FD_EPS, FD_TOL = 1e-6, 1e-6
FLOQUET_STEPS = 200  # RK4 steps per gait period in the return map (dt = 2.5 ms)
TRIVIAL_TOL = 1e-6  # |multiplier| of the 3 directions across the post-impact set
REFERENCE_JUMP_TOL = 1e-3  # rad: P r(0) vs r(1) (the gait's periodicity, N = 10 HS)

cyipopt = pytest.importorskip("cyipopt")


# ---- fixtures -----------------------------------------------------------------------------


@pytest.fixture(scope="session")
def five_gait(fivelink, shared_problem, shared_ipopt):
    """(problem, gait) of a five-link gait solved by IPOPT from the generic guess."""
    from hzdjax.solver import Status

    prob = shared_problem(fivelink, N_INTERVALS)  # the sweeps' (test_schedule.py's) too
    p = prob.targets(STEP, SPEED)
    sol = shared_ipopt(prob, p).solve(generic_guess(prob, p), p)
    assert sol.status in (Status.CONVERGED, Status.ACCEPTABLE), sol.message
    return prob, prob.unpack(sol.z)


@pytest.fixture(scope="module")
def start(fivelink, five_gait):
    return initial_state(fivelink, five_gait[1])


@pytest.fixture(scope="module")
def sx_state(fivelink):
    return ro.setup(fivelink, STATE)


@pytest.fixture(scope="module")
def params_state(sx_state, fivelink, five_gait):
    return control_params(sx_state.ctl, fivelink, *five_gait)


def _perturbations(robot):
    """nominal, a push (150 N forward for 0.2 s at 1.2 s), torso mass +-10 %, friction / 2,
    initial joint-velocity noise (0.1 rad/s)."""
    noise = np.zeros(robot.sim_mj.nv)
    noise[3:] = 0.1 * np.random.default_rng(0).standard_normal(robot.sim_mj.nv - 3)
    return ro.stack([
        ro.nominal(robot),
        ro.nominal(robot, push=[150.0, 0.0, 0.0], push_start=1.2, push_duration=0.2),
        ro.nominal(robot, mass_scale=1.1),
        ro.nominal(robot, mass_scale=0.9),
        ro.nominal(robot, friction_scale=0.5),
        ro.nominal(robot, dqvel=noise),
    ])  # fmt: skip


NOMINAL, PUSH, HEAVY, LIGHT, SLIPPERY, NOISY = range(6)


@pytest.fixture(scope="module")
def batch(fivelink, sx_state, params_state, start):
    """One batched MJX run: 1 gait x the perturbations above, and its metrics."""
    f = ro.make_rollout(sx_state, DURATION)
    perts = _perturbations(fivelink)
    out = f(ro.stack([params_state]), jnp.asarray(start.qpos)[None],
            jnp.asarray(start.qvel)[None], perts)  # fmt: skip
    m = mt.batch_metrics(out, STEP, SPEED, N_STEPS)
    return out, jax.tree.map(lambda a: np.asarray(a)[0], m)


# ---- initial state and controller -------------------------------------------------------------


def test_initial_state_touches_floor(fivelink, five_gait, start):
    """Stance foot geom just touching the floor (the shift is ~0 for the five-link walker:
    its floor is lowered by the foot radius), swing foot on the ground too (it has just
    been the stance foot) and the opt state mapped exactly."""
    assert abs(start.clearance[0]) < 1e-9
    assert abs(start.shift) < 1e-6
    assert -1e-9 < start.clearance[1] < 1e-4
    np.testing.assert_allclose(foot_clearance(fivelink, start.qpos), start.clearance, atol=1e-12)
    q0 = five_gait[1].q[0]
    np.testing.assert_allclose(start.qpos[2:], q0[2:], atol=1e-12)  # pitch and joints


def test_mirror_references_continuous(fivelink, five_gait, sx_state, params_state):
    """Right stance uses P r: at the switch P r(0) equals r(1) of the left-stance step
    (relabelled periodicity), so the references do not jump; P is an involution. With the
    time phase the left-stance references are the gait's outputs and torques."""
    sx_time = ro.setup(fivelink, TIME)
    params_time = control_params(sx_time.ctl, fivelink, *five_gait)
    P = sx_state.ctl.P
    np.testing.assert_allclose(P @ P, np.eye(len(P)), atol=0)
    for sx, p in ((sx_time, params_time), (sx_state, params_state)):
        r1, _, u1 = references(sx.ctl, p, 0, 1.0, 1.0)
        r0, _, u0 = references(sx.ctl, p, 1, 0.0, 1.0)
        assert np.abs(np.asarray(r1 - r0)).max() < REFERENCE_JUMP_TOL, sx.ctl.config.phase
    prob, g = five_gait
    k = 6  # the node at tau = 0.3 (HS, N = 10: 21 nodes)
    np.testing.assert_allclose(g.t[k] / g.T, 0.3, atol=1e-12)
    r, _, u = references(sx_time.ctl, params_time, 0, 0.3, 1.0 / g.T)
    np.testing.assert_allclose(r, g.q[k, prob.out_idx], atol=1e-4)  # y = 0 to HS accuracy
    np.testing.assert_allclose(u, g.u[k], atol=1e-9)


def _sampled_sensed(start, n: int, seed: int) -> Sensed:
    """n random sensor readings around the gait's initial state (a batch, leading axis n)."""
    rng = np.random.default_rng(seed)
    return Sensed(
        t=jnp.asarray(rng.uniform(0.0, 0.6, n)),
        qpos=jnp.asarray(start.qpos + 0.02 * rng.standard_normal((n, len(start.qpos)))),
        qvel=jnp.asarray(start.qvel + 0.1 * rng.standard_normal((n, len(start.qvel)))),
        foot_force=jnp.asarray(rng.uniform(0.0, 300.0, (n, 2))),
        foot_x=jnp.asarray(rng.uniform(-0.4, 0.4, (n, 2))),
        foot_y=jnp.zeros((n, 2)),
    )


def test_controller_jit_vmap(sx_state, params_state, start):
    """control() under jit and vmap equals per-sample calls."""
    n = 3
    S = _sampled_sensed(start, n, seed=0)
    cs = initial_control_state()
    f = jax.jit(jax.vmap(lambda s: control(sx_state.ctl, params_state, cs, s)))
    batch = f(S)
    for i in range(n):
        one = control(sx_state.ctl, params_state, cs, jax.tree.map(lambda a, i=i: a[i], S))
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(batch), strict=True):
            np.testing.assert_allclose(np.asarray(b)[i], a, atol=1e-12)


@pytest.mark.parametrize("bound", [0.0, 1e3])  # lambda T of every gait above it / below it
def test_auto_phase_is_the_gaits_own(fivelink, five_gait, start, monkeypatch, bound):
    """phase="auto" picks the state phase for a gait with lambda T >= AUTO_LAMBDA_T and the
    time phase below it: its references, and the control at sampled states under jit and vmap
    over a batch holding one gait of each kind, equal those of that phase's controller."""
    import hzdjax.sim.control as C

    monkeypatch.setattr(C, "AUTO_LAMBDA_T", bound)
    want = "state" if bound == 0.0 else "time"
    ctl = {k: C.make_controller(fivelink, ControlConfig(phase=k)) for k in ("auto", want)}
    p = {k: control_params(c, fivelink, *five_gait) for k, c in ctl.items()}
    assert float(p["auto"].state_phase) == (1.0 if want == "state" else 0.0)
    np.testing.assert_array_equal(p["auto"].alpha, p[want].alpha)
    np.testing.assert_array_equal(p["auto"].tau_nodes, p[want].tau_nodes)
    n = 3
    S = _sampled_sensed(start, n, seed=1)
    cs = initial_control_state()
    other = "time" if want == "state" else "state"  # the same gait on the other phase
    ctl_other = C.make_controller(fivelink, ControlConfig(phase=other))
    p_other = control_params(ctl_other, fivelink, *five_gait)  # its state_phase: 1 / 0
    mixed = ro.stack([p["auto"], p_other])
    f = jax.jit(jax.vmap(lambda pp, s: control(ctl["auto"], pp, cs, s)[1], in_axes=(0, None)))
    for i in range(n):
        s = jax.tree.map(lambda a, i=i: a[i], S)
        got = np.asarray(f(mixed, s))
        np.testing.assert_allclose(got[0], control(ctl[want], p[want], cs, s)[1], atol=1e-12)
        np.testing.assert_allclose(got[1], control(ctl_other, p_other, cs, s)[1], atol=1e-12)


# ---- MJX rollouts -------------------------------------------------------------------------


def test_mjx_matches_mujoco_c(fivelink, sx_state, params_state, start, batch, five_gait):
    """The batched MJX rollout (nominal element) and the MuJoCo C loop with the same
    controller agree over the first step (until the first touchdown)."""
    out, _ = batch
    T = five_gait[1].T
    c = ro.rollout_c(sx_state, params_state, start.qpos, start.qvel, ro.nominal(fivelink), T)
    n = len(c.log.t)
    mjx_log = jax.tree.map(lambda a: np.asarray(a)[0, NOMINAL, :n], out.log)
    assert c.steps == 0 and np.all(mjx_log.steps == 0)
    np.testing.assert_allclose(mjx_log.t, c.log.t, atol=1e-12)
    np.testing.assert_allclose(mjx_log.qpos, c.log.qpos, atol=PARITY_TOL)
    np.testing.assert_allclose(mjx_log.qvel, c.log.qvel, atol=PARITY_TOL)
    np.testing.assert_allclose(mjx_log.foot_force, c.log.foot_force, atol=PARITY_TOL * 1e3)


@pytest.mark.slow  # ~70 s of compilation
def test_segmented_rollout_matches_one_call(fivelink, sx_state, params_state, start, batch):
    """The rollout run as 4 jitted segments (progress after each, one program called on its
    own carry) gives the one-call rollout's logs, events and step count; a deadline already
    passed stops it after the first segment."""
    out, _ = batch
    f = ro.make_rollout(sx_state, DURATION, segment=DURATION / 4)
    assert f.segments == 4 and f.n_log == out.log.t.shape[2]
    args = (ro.stack([params_state]), jnp.asarray(start.qpos)[None],
            jnp.asarray(start.qvel)[None], _perturbations(fivelink))  # fmt: skip
    seen = []
    seg = f(*args, progress=lambda k, n: seen.append((k, n)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    for a, b in zip(jax.tree.leaves(seg), jax.tree.leaves(out), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-9)
    short = f(*args, deadline=0.0)
    assert short.log.t.shape[2] == f.blocks
    with pytest.raises(ValueError, match="segment"):
        ro.make_rollout(sx_state, DURATION, segment=0.0)


def test_walks_n_steps(batch, five_gait):
    """The state-phase closed loop walks N_STEPS steps (and on to the end of the rollout)
    at the gait's speed within 10 %."""
    out, m = batch
    assert not m.fell[NOMINAL]
    assert m.steps[NOMINAL] >= N_STEPS
    assert abs(m.step_length_error[NOMINAL]) < 0.05
    assert m.passed[NOMINAL], f"speed error {m.speed_error[NOMINAL]:+.3f}"
    assert m.saturation[NOMINAL] < 0.01
    assert m.tracking_rms[NOMINAL] < 0.02


def test_perturbed_models_walk(batch):
    """Torso mass +-10 %, half the friction and initial velocity noise: still N_STEPS."""
    _, m = batch
    for k in (HEAVY, LIGHT, SLIPPERY, NOISY):
        assert not m.fell[k] and m.steps[k] >= N_STEPS, k


def test_push_fells_it(batch):
    """A 150 N push for 0.2 s (30 Ns, ~1 m/s for 32 kg) mid-walk: a fall, after the push,
    and the metrics do not pass it."""
    out, m = batch
    assert m.fell[PUSH] and not m.passed[PUSH]
    assert 1.2 < m.fall_time[PUSH] < DURATION
    assert m.steps[PUSH] < N_STEPS
    assert m.steps[PUSH] >= 2  # it walked until the push
    # the cause: the first criterion true at the fall's sample, recomputed from the log
    log = jax.tree.map(lambda a: jnp.asarray(a)[0, PUSH], out.log)
    crit = np.asarray(mt.fall_criteria(log, log.torso_pos[0, 2]))
    i = int(np.argmax(np.asarray(log.t) >= m.fall_time[PUSH]))
    assert crit[i].any() and not crit[:i].any()
    assert m.fall_cause[PUSH] == 1 + int(np.argmax(crit[i]))
    assert m.fall_cause[NOMINAL] == 0
    why = mt.failure_reason(m, PUSH, N_STEPS)
    assert why.startswith(f"fell after {int(m.steps[PUSH])} steps")
    assert why.endswith(f"({mt.FALL_CAUSES[int(m.fall_cause[PUSH]) - 1]})")
    assert mt.failure_reason(m, NOMINAL, N_STEPS) == ""


def _held_from(log):
    """The first sample past the halt criteria (asserting that the state is held from there
    on, the clock running, and that the metrics' fall criteria fired first)."""
    h0 = log.torso_pos[0, 2]
    down = (log.torso_pos[:, 2] < ro.HALT_HEIGHT_FRACTION * h0) | (
        np.asarray(mt.tilt(log.torso_quat)) > ro.HALT_TILT
    )
    assert down.any(), "the push did not take the robot past the halt criteria"
    i = int(np.argmax(down))
    fell = np.asarray(mt.fall_flags(jax.tree.map(jnp.asarray, log), h0))
    assert fell.any() and np.argmax(fell) < i
    assert down[i:].all()
    np.testing.assert_array_equal(
        log.qpos[i + 1 :], np.broadcast_to(log.qpos[i + 1], log.qpos[i + 1 :].shape)
    )
    np.testing.assert_array_equal(
        log.qvel[i + 1 :], np.broadcast_to(log.qvel[i + 1], log.qvel[i + 1 :].shape)
    )
    assert np.all(np.diff(log.t[i:]) > 0)
    assert np.all(log.steps[i + 1 :] == log.steps[i + 1])
    return i


def test_fallen_robot_is_held_still(batch, fivelink, sx_state, params_state, start):
    """Past the fall (torso below half its start height or tilted 60 deg) the pushed robot's
    state stops changing while the clock runs on, no touchdown is counted after it, and the
    metrics' fall came first, in MJX and on MuJoCo C alike; the walking rollouts are never
    held; without ``halt`` the fallen robot moves on."""
    out, m = batch
    i = _held_from(jax.tree.map(lambda a: np.asarray(a)[0, PUSH], out.log))
    assert out.log.t[0, PUSH, i] > m.fall_time[PUSH]
    pert = jax.tree.map(lambda a: a[PUSH], _perturbations(fivelink))
    run_c = lambda halt: ro.rollout_c(sx_state, params_state, start.qpos, start.qvel, pert,
                                      DURATION, halt=halt).log  # fmt: skip
    i = _held_from(run_c(True))
    assert np.ptp(run_c(False).qpos[i + 1 :], axis=0).max() > 1e-3
    for k in (NOMINAL, HEAVY, LIGHT, SLIPPERY, NOISY):
        lk = jax.tree.map(lambda a, k=k: np.asarray(a)[0, k], out.log)
        assert np.all(lk.torso_pos[:, 2] > ro.HALT_HEIGHT_FRACTION * lk.torso_pos[0, 2]), k


@pytest.mark.parametrize("fallback", [1.0, 1.5])
def test_time_phase_touchdown_logic(fivelink, five_gait, start, fallback):
    """The time phase (tau = (t - t_td) / T) on MuJoCo C (sparing an MJX compilation).
    Switching stance at tau = 1 whether or not the swing foot has landed (it lands 1-2 %
    late in the sim) falls within a few steps: the time-phased stance-leg pendulum is
    open-loop unstable (Floquet multiplier ~9, slow test below). Holding the final pose
    until the contact (the default fallback, 1.5 T) walks: the touchdown resets the clock,
    which feeds the pendulum's state back through the step timing."""
    sx = ro.setup(fivelink, TIME._replace(fallback_phase=fallback))
    p = control_params(sx.ctl, fivelink, *five_gait)
    c = ro.rollout_c(sx, p, start.qpos, start.qvel, ro.nominal(fivelink), DURATION)
    m = mt.metrics(c, STEP, SPEED, N_STEPS)
    if fallback == 1.0:
        assert bool(m.fell) and int(m.steps) < N_STEPS
    else:
        assert not bool(m.fell) and int(m.steps) >= N_STEPS


# ---- Floquet --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def floquet_state(five_gait):
    from hzdjax.sim.floquet import compile_map, floquet, return_map

    prob, g = five_gait
    rm = return_map(prob, g, "state", steps=FLOQUET_STEPS)
    cm = compile_map(rm)
    return rm, cm, floquet(prob, g, maps=(rm, cm), newton_iters=4)


def test_floquet_matches_finite_differences(floquet_state):
    rm, cm, fl = floquet_state
    x = jnp.asarray(fl.x_fixed)
    cols = []
    for i in range(x.shape[0]):
        hi = np.asarray(cm.P(x.at[i].add(FD_EPS))[0])
        lo = np.asarray(cm.P(x.at[i].add(-FD_EPS))[0])
        cols.append((hi - lo) / (2 * FD_EPS))
    fd = np.stack(cols, 1)
    np.testing.assert_allclose(fl.DP, fd, atol=FD_TOL * np.abs(fd).max())


def test_floquet_walking_gait_stable(floquet_state):
    """State phase (the controller that walks in MJX): a periodic orbit, every nontrivial
    multiplier inside the unit circle, the trivial ones zero."""
    _, _, fl = floquet_state
    assert fl.fixed_point_error < 1e-10
    assert fl.invariance_error < 1e-8
    assert len(fl.multipliers) == 10  # 13 reduced coordinates - 3 across the impact set
    assert np.abs(fl.multipliers).max() < 1.0, fl.multipliers
    assert np.sort(np.abs(fl.all_multipliers))[:3].max() < TRIVIAL_TOL


def test_vector_field_matches_hybrid_simulate(five_gait):
    """The return map's closed loop (time phase) is hzdjax.hybrid.simulate's: one RK4 step
    from a few states along the gait."""
    from hzdjax.hybrid.simulate import make_step_fn
    from hzdjax.sim.floquet import _rk4, vector_field

    prob, g = five_gait
    ref, _ = make_step_fn(prob, g)
    ours = jax.jit(_rk4(vector_field(prob, g, "time")))
    for k in (0, 7, 15):
        a = ref(g.t[k], jnp.asarray(g.q[k]), jnp.asarray(g.v[k]), 1e-3)
        b = ours(g.t[k], jnp.asarray(g.q[k]), jnp.asarray(g.v[k]), 1e-3)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(y, x, atol=1e-10)


@pytest.mark.slow
def test_floquet_time_phase_unstable(five_gait):
    """The time-phased closed loop: the collocated orbit is periodic (to the HS accuracy),
    but one multiplier is > 1 (the stance-leg pendulum), which is why it falls in MJX."""
    from hzdjax.sim.floquet import floquet

    prob, g = five_gait
    fl = floquet(prob, g, "time", steps=FLOQUET_STEPS)
    assert fl.fixed_point_error < 1e-3
    assert np.abs(fl.multipliers).max() > 1.0
    assert np.sort(np.abs(fl.multipliers))[-2] < 1.0  # only one unstable direction


# ---- Digit (slow) -------------------------------------------------------------------------

# Digit: 6 connect loops, 8 box-floor contact points, Newton solver stopping at its
# tolerance: MJX and C differ by ~1e-5 in qpos and ~1e-3 in qvel over 0.3 s (measured 1e-5,
# 1.4e-3); the bounds are 10x those.
DIGIT_QPOS_TOL, DIGIT_QVEL_TOL = 1e-4, 2e-2


@pytest.mark.slow
def test_digit_rollout_end_to_end(digit):
    """A Digit gait (benchmarks/results/gait_ipopt-digit.npy) through the whole path:
    initial state (loops closed, springs at rest, foot on the floor), 20 sim actuators (12
    outputs + arms held), MJX for 0.6 s with a touchdown, parity with MuJoCo C."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks/results/gait_ipopt-digit.npy"
    prob = GaitProblem(digit, GaitConfig(n_intervals=10))
    z = np.load(path)
    if z.shape[0] != prob.nlp.n:
        pytest.skip(f"{path.name} has {z.shape[0]} variables, the NLP {prob.nlp.n}")
    g = prob.unpack(z)
    st = initial_state(digit, g)
    m = digit.sim_mj
    assert abs(st.clearance[0]) < 1e-9
    for j in ("left_shin", "left_heel_spring", "right_shin", "right_heel_spring"):
        a = m.joint(j).qposadr[0]
        assert st.qpos[a] == m.qpos_spring[a]
    d = mujoco.MjData(m)
    d.qpos[:] = st.qpos
    mujoco.mj_forward(m, d)
    assert np.abs(d.efc_pos[: d.ne]).max() < 1e-6  # the connect loops closed
    sx = ro.setup(digit, TIME)
    p = control_params(sx.ctl, digit, prob, g)
    r1, _, _ = references(sx.ctl, p, 0, 1.0, 1.0)
    r0, _, _ = references(sx.ctl, p, 1, 0.0, 1.0)
    assert np.abs(np.asarray(r1 - r0)).max() < REFERENCE_JUMP_TOL
    dur = 0.6
    out = ro.make_rollout(sx, dur)(
        ro.stack([p]),
        jnp.asarray(st.qpos)[None],
        jnp.asarray(st.qvel)[None],
        ro.stack([ro.nominal(digit)]),
    )
    log = jax.tree.map(lambda a: np.asarray(a)[0, 0], out.log)
    assert log.saturated.shape[1] == m.nu == 20
    assert int(out.steps[0, 0]) == 1  # touchdown near T
    assert 0.8 * g.T < float(out.events.t[0, 0, 1]) < 1.1 * g.T
    assert not bool(mt.fall_flags(jax.tree.map(jnp.asarray, log), log.torso_pos[0, 2]).any())
    c = ro.rollout_c(sx, p, st.qpos, st.qvel, ro.nominal(digit), dur)
    np.testing.assert_allclose(log.qpos, c.log.qpos, atol=DIGIT_QPOS_TOL)
    np.testing.assert_allclose(log.qvel, c.log.qvel, atol=DIGIT_QVEL_TOL)


def test_placement_moves_the_swing_foot_along_the_velocity_error(digit):
    """Swing-foot placement (ControlConfig.placement_gain): a base velocity error e moves the
    swing foot by k e tau (through the placement map at the nominal pose), mirrored in y on
    right stance; no error, no offset."""
    from hzdjax.sim.control import ControlState, _placement, make_controller, placement_map

    k, tau = 0.2, 0.5
    ctl = make_controller(digit, ControlConfig(placement_gain=k))
    G = placement_map(digit)
    opt = digit.opt
    dof = np.array([opt.jnt_dofadr[opt.joint_id(j)] for j in digit.actuators])
    kin = hm.forward_kinematics(opt, jnp.asarray(digit.q_nominal))
    J = np.asarray(hm.all_sites(opt, kin).jac[opt.site_id("right_foot")])[:2][:, dof]
    nn = 3
    p = SimpleNamespace(tau_nodes=jnp.linspace(0, 1, nn), v_nodes=jnp.tile(jnp.array([0.6, 0.0]),
                                                                          (nn, 1)))  # fmt: skip
    qvel = np.zeros(digit.sim_mj.nv)
    for stance, flip in ((0, 1.0), (1, -1.0)):
        st = ControlState(jnp.zeros(()), jnp.asarray(stance), jnp.asarray(0))
        qvel[:2] = [0.7, 0.05]  # 0.1 m/s fast, 0.05 m/s to the left (world)
        s = SimpleNamespace(qvel=jnp.asarray(qvel))
        off, _ = _placement(ctl, p, st, s, tau, 1.0)
        dp = np.array([k * 0.1 * tau, flip * k * 0.05 * tau])
        np.testing.assert_allclose(np.asarray(off), G @ dp, atol=1e-12)
        qvel[:2] = [0.6, 0.0]
        off, _ = _placement(ctl, p, st, SimpleNamespace(qvel=jnp.asarray(qvel)), tau, 1.0)
        assert np.abs(np.asarray(off)).max() == 0.0
    assert np.count_nonzero(np.abs(G).sum(1)) == 2  # right hip roll and pitch
    np.testing.assert_allclose(np.diag(J @ G), [1.0, 1.0], atol=1e-12)  # foot moves by dp


def test_placement_integral_action(digit):
    """ControlConfig.placement_integral: at a touchdown the step's mean speed error (base x
    travelled over the step's time, against the gait's step length / T) times the gain is
    added to the velocity bias (clamped); between touchdowns the bias holds; the placement
    acts on velocity error + bias (a slow walk lands the swing foot shorter)."""
    from hzdjax.sim import control as C

    ki, k, tau = 0.5, 0.2, 0.5
    ctl = C.make_controller(digit, ControlConfig(placement_gain=k, placement_integral=ki))
    T, span = 0.5, 0.3  # the gait: 0.3 m a step in 0.5 s (0.6 m/s)
    p = SimpleNamespace(T=jnp.asarray(T), theta_plus=jnp.asarray(-0.15),
                        theta_minus=jnp.asarray(0.15), tau_nodes=jnp.linspace(0, 1, 3),
                        v_nodes=jnp.tile(jnp.array([0.6, 0.0]), (3, 1)))  # fmt: skip
    st = C.ControlState(jnp.asarray(1.0), jnp.asarray(0), jnp.asarray(2), jnp.asarray(0.4),
                        jnp.asarray(0.01))  # fmt: skip
    qpos = np.zeros(digit.sim_mj.nq)
    qpos[0] = 0.4 + 0.27  # 0.27 m in 0.5 s: 0.54 m/s, 10 % slow
    force = jnp.asarray([0.0, 1e4])  # the swing (right) foot loaded: a touchdown
    s = SimpleNamespace(t=jnp.asarray(1.0 + T), qpos=jnp.asarray(qpos), foot_force=force)
    new, td = C.detect_touchdown(ctl, p, st, s)
    assert bool(td) and int(new.steps) == 3 and float(new.x_touchdown) == qpos[0]
    assert float(new.v_bias) == pytest.approx(0.01 + ki * (0.54 - span / T), abs=1e-12)
    early = SimpleNamespace(t=jnp.asarray(1.1), qpos=jnp.asarray(qpos), foot_force=force)
    held, td = C.detect_touchdown(ctl, p, st, early)  # before min_phase: no touchdown
    assert not bool(td) and float(held.v_bias) == 0.01
    qpos[0] = 0.4 + 10.0  # a runaway step: the bias is clamped
    big, _ = C.detect_touchdown(ctl, p, st, SimpleNamespace(t=s.t, qpos=jnp.asarray(qpos),
                                                            foot_force=force))  # fmt: skip
    assert float(big.v_bias) == C.V_BIAS_MAX
    qvel = np.zeros(digit.sim_mj.nv)
    qvel[0] = 0.6  # on the reference speed now: the bias alone places the foot
    off, _ = C._placement(ctl, p, new, SimpleNamespace(qvel=jnp.asarray(qvel)), tau, 1.0)
    dp = np.array([k * float(new.v_bias) * tau, 0.0])
    np.testing.assert_allclose(np.asarray(off), C.placement_map(digit) @ dp, atol=1e-12)
    assert dp[0] < 0  # slow: the swing foot lands shorter


def test_lip_placement_is_deadbeat():
    """lip_placement on the linear inverted pendulum it is derived from: the foot placed by
    it relative to the base at touchdown (so off the gait's landing point by the base's
    error plus it) zeroes the velocity error one step later and both errors two steps later
    (H-LIP's deadbeat step-to-step gain), and computed mid-step (the errors predicted to the
    touchdown) it gives the placement of the touchdown."""
    from hzdjax.sim.control import lip_placement

    lam, T, t_left = 3.2, 0.8, 0.3

    def flow(t):
        c, s = np.cosh(lam * t), np.sinh(lam * t)
        return np.array([[c, s / lam], [lam * s, c]])

    place = lambda e, t: float(lip_placement(jnp.asarray(e[0]), jnp.asarray(e[1]), lam, T, t))
    for e in np.random.default_rng(0).normal(0.0, [0.05, 0.2], (5, 2)):
        e_td = flow(t_left) @ e
        assert place(e, t_left) == pytest.approx(place(e_td, 0.0), abs=1e-12)
        e1 = flow(T) @ (e_td - [e_td[0] + place(e_td, 0.0), 0.0])
        assert abs(e1[1]) < 1e-12 and abs(e1[0]) > 1e-4
        e2 = flow(T) @ (e1 - [e1[0] + place(e1, 0.0), 0.0])
        np.testing.assert_allclose(e2, 0.0, atol=1e-12)
    assert place([0.0, 0.0], t_left) == 0.0


def test_lip_placement_law_wiring(digit):
    """ControlConfig(placement_law="lip"): the errors of the base relative to the stance
    foot (position, velocity) against the gait's at the phase, mirrored in y on right
    stance, through lip_placement and the placement map, phased in by tau."""
    from hzdjax.errors import ConfigError
    from hzdjax.sim import control as C

    tau, T, lam = 0.4, 0.6, 3.1
    ctl = C.make_controller(digit, ControlConfig(placement_gain=0.3, placement_law="lip"))
    nn = 3
    p = SimpleNamespace(tau_nodes=jnp.linspace(0, 1, nn), T=jnp.asarray(T),
                        lip_lambda=jnp.asarray(lam),
                        v_nodes=jnp.tile(jnp.array([0.6, -0.1]), (nn, 1)),
                        p_nodes=jnp.tile(jnp.array([0.02, 0.09]), (nn, 1)))  # fmt: skip
    G = C.placement_map(digit)
    for stance, flip in ((C.LEFT, 1.0), (C.RIGHT, -1.0)):
        st = C.ControlState(jnp.zeros(()), jnp.asarray(stance), jnp.asarray(0))
        foot = np.array([[0.3, 0.1], [0.5, -0.1]])[stance]  # the stance foot's x, y
        qpos, qvel = np.zeros(digit.sim_mj.nq), np.zeros(digit.sim_mj.nv)
        qpos[:2] = foot + [0.05, flip * 0.12]
        qvel[:2] = [0.7, flip * -0.05]
        feet = dict(foot_x=jnp.array([0.3, 0.5]), foot_y=jnp.array([0.1, -0.1]))
        s = SimpleNamespace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), **feet)
        off, _ = C._placement(ctl, p, st, s, tau, 1.0)
        dp = [float(C.lip_placement(e_p, e_v, lam, T, (1 - tau) * T))
              for e_p, e_v in ((0.03, 0.1), (0.03, 0.05))]  # fmt: skip
        np.testing.assert_allclose(np.asarray(off), G @ (np.array(dp) * tau), atol=1e-12)
        qpos[:2], qvel[:2] = foot + [0.02, flip * 0.09], [0.6, flip * -0.1]  # on the gait
        s.qpos, s.qvel = jnp.asarray(qpos), jnp.asarray(qvel)
        off, _ = C._placement(ctl, p, st, s, tau, 1.0)
        assert np.abs(np.asarray(off)).max() < 1e-12
    with pytest.raises(ConfigError, match="placement_law"):
        C.make_controller(digit, ControlConfig(placement_law="capture"))


def test_torso_map_turns_the_torso(digit):
    """torso_map: an output change G[:, a] eps with the stance foot held (the base found by
    Newton on MuJoCo's opt model: mj_kinematics, mj_comPos, mj_jacSite) turns the base roll
    (a = 0) or pitch (a = 1) by eps, the other angle by under 1 % of eps (the hip axes are
    not exactly the base's)."""
    from hzdjax.sim.control import torso_map

    G = torso_map(digit)
    m = mujoco.MjModel.from_xml_string(digit.opt_xml)
    d = mujoco.MjData(m)
    site = m.site("left_foot").id
    adr = lambda j: int(m.joint(j).qposadr[0])
    base = [adr(j) for j in ("base_x", "base_y", "base_z", "base_yaw", "base_pitch", "base_roll")]
    dof = np.array([adr(j) for j in digit.actuators])

    def pose(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)  # cdof, for mj_jacSite
        return d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy()

    q0 = np.array(digit.q_nominal)
    p0, R0 = pose(q0)
    eps = 1e-4
    assert np.count_nonzero(np.abs(G).sum(1)) == 2  # left hip roll and pitch
    ang = [adr("base_roll"), adr("base_pitch")]
    for a in (0, 1):
        q = q0.copy()
        q[dof] += G[:, a] * eps
        for _ in range(8):  # move the base until the stance foot is back where it was
            p, R = pose(q)
            dr = 0.5 * (np.cross(R[:, 0], R0[:, 0]) + np.cross(R[:, 1], R0[:, 1])
                        + np.cross(R[:, 2], R0[:, 2]))  # fmt: skip
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacSite(m, d, jp, jr, site)
            J = np.concatenate([jp, jr])[:, base]
            q[base] += np.linalg.solve(J, np.concatenate([p0 - p, dr]))
        change = q[ang] - q0[ang]  # roll, pitch
        assert change[a] == pytest.approx(eps, rel=1e-3)
        assert abs(change[1 - a]) < 1e-2 * eps  # one joint per angle: measured 0.5 %


def test_torso_feedback_sign(digit):
    """Torso feedback (ControlConfig.torso_gain): a torso roll e (left stance) offsets the
    outputs by -k G [e, 0]; in right stance the roll is seen mirrored; none at the reference."""
    from hzdjax.sim.control import ControlState, _torso_feedback, make_controller, torso_map

    k, e = 0.7, 0.03
    ctl = make_controller(digit, ControlConfig(torso_gain=k))
    G = torso_map(digit)
    nn = 3
    p = SimpleNamespace(tau_nodes=jnp.linspace(0, 1, nn), torso_nodes=jnp.zeros((nn, 3)))
    qpos = np.zeros(digit.sim_mj.nq)
    qpos[3:7] = [np.cos(e / 2), np.sin(e / 2), 0.0, 0.0]  # roll e about world x
    for stance, flip in ((0, 1.0), (1, -1.0)):
        st = ControlState(jnp.zeros(()), jnp.asarray(stance), jnp.asarray(0))
        off = _torso_feedback(ctl, p, st, SimpleNamespace(qpos=jnp.asarray(qpos)), 0.5)
        np.testing.assert_allclose(np.asarray(off), -k * G @ [flip * e, 0.0], atol=1e-12)
    at_ref = SimpleNamespace(tau_nodes=p.tau_nodes, torso_nodes=jnp.tile(jnp.array([e, 0.0, 0.0]),
                                                                          (nn, 1)))  # fmt: skip
    st = ControlState(jnp.zeros(()), jnp.asarray(0), jnp.asarray(0))
    off = _torso_feedback(ctl, at_ref, st, SimpleNamespace(qpos=jnp.asarray(qpos)), 0.5)
    assert np.abs(np.asarray(off)).max() < 1e-12


def test_torso_feedback_needs_a_free_base(fivelink):
    from hzdjax.errors import ConfigError
    from hzdjax.sim.control import make_controller

    with pytest.raises(ConfigError, match="free-floating"):
        make_controller(fivelink, ControlConfig(torso_gain=0.5))
