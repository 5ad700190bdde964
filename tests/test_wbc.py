"""The whole-body QP controller (hzdjax.sim.wbc) on Digit: its Jacobians and Jdot qd against
MuJoCo's mj_jac / mj_jacDot, its loop rows against MuJoCo's connect constraint rows, the QP at
a standing state (solved, its constraints met, recomputed here from the QP data), a short
batched MJX standing rollout (every QP solved, the torso upright), unsupported robots."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import hzdjax.sim.rollout as ro
import hzdjax.sim.stand as S
import hzdjax.sim.wbc as W
from hzdjax.errors import ModelError
from hzdjax.solver import Status

JAC_TOL = 1e-12  # MJX and MuJoCo C evaluate the same float64 formulas (measured 2e-15)
# The QP's own tolerance is relative (1e-8 x (1 + the largest term)); its terms here are
# O(1e3) (N, Nm), so absolute residuals stay below ~1e-5 (measured over 10 s of standing: eq
# 5e-13, dual 3e-9, compl 1e-7)
QP_ABS_TOL = 1e-5
# MJX's WBC rollout against MuJoCo C's loop with the same QP over most of a step (rad, m;
# qvel 100x that): the QP is solved to its tolerance, and the physics' constraint solver to
# its own, so the two drift apart a little (qpos: 3.0e-6 on the loop and spring joints)
WBC_PARITY_TOL = 1e-5
DURATION = 0.3  # s of MJX standing (300 WBC steps at 1 kHz)
MAX_TORSO_ERROR = np.radians(1.0)
PUSH = [0.0, 30.0, 0.0]  # N lateral for 0.1 s from 0.1 s: the second rollout of the batch


@pytest.fixture(scope="module")
def wbc(digit):
    return W.make_wbc(digit)


@pytest.fixture(scope="module")
def stand(wbc):
    return S.standing(wbc)


@pytest.fixture(scope="module")
def random_state(digit):
    """A generic state: the keyframe with the base tilted and random velocities."""
    rng = np.random.default_rng(0)
    qpos = np.array(digit.qpos_nominal_sim)
    quat = np.array([0.95, 0.1, -0.2, 0.2])
    qpos[3:7] = quat / np.linalg.norm(quat)
    return qpos, rng.standard_normal(digit.sim_mj.nv)


@pytest.fixture(scope="module")
def probe(wbc, stand, random_state):
    """One compiled program: the point Jacobians and the loop rows at the random state, the
    QP and the controller at the standing state."""
    mx = wbc.sim.mx
    b_test = np.array([1, 5, 9, 15, 33])  # torso, a hip, an Achilles rod (ball), both feet
    offset = jnp.array([0.1, -0.05, 0.02])

    def fwd(qpos, qvel):
        d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)
        return mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))

    @jax.jit
    def run(qpos, qvel, qpos_s, qvel_s, target):
        d = fwd(qpos, qvel)
        k = W.kinematics(wbc, mx, d)
        pts = d.xpos[b_test] + jnp.einsum("bij,j->bi", d.xmat[b_test], offset)
        pj = jax.vmap(lambda p, b: W.point_jac(wbc, k, p, b))(pts, jnp.asarray(b_test))
        loops, r = W.loop_rows(wbc, k, d)
        ds = fwd(qpos_s, qvel_s)
        terms = W.build_qp(wbc, wbc.config, mx, ds, target)
        ctrl, info = W.control(wbc, mx, ds, target)
        return pj, pts, loops, r, terms, ctrl, info

    qpos, qvel = random_state
    out = run(jnp.asarray(qpos), jnp.asarray(qvel), jnp.asarray(stand.qpos),
              jnp.asarray(stand.qvel), stand.target)  # fmt: skip
    return b_test, jax.tree.map(np.asarray, out)


def test_point_jacobians_match_mujoco(digit, random_state, probe):
    m = digit.sim_mj
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = random_state
    mujoco.mj_forward(m, d)
    bodies, (pj, pts, *_) = probe
    for i, b in enumerate(bodies):
        jp, jr, jpd, jrd = (np.zeros((3, m.nv)) for _ in range(4))
        mujoco.mj_jac(m, d, jp, jr, pts[i], int(b))
        mujoco.mj_jacDot(m, d, jpd, jrd, pts[i], int(b))
        np.testing.assert_allclose(pj.Jp[i], jp, atol=JAC_TOL)
        np.testing.assert_allclose(pj.Jr[i], jr, atol=JAC_TOL)
        np.testing.assert_allclose(pj.ap[i], jpd @ d.qvel, atol=JAC_TOL * 10)
        np.testing.assert_allclose(pj.ar[i], jrd @ d.qvel, atol=JAC_TOL * 10)


def test_loop_rows_are_mujocos_connect_rows(digit, random_state, probe):
    """J and the residual of the connect loops are MuJoCo's first 3 neq efc rows."""
    m = digit.sim_mj
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = random_state
    mujoco.mj_forward(m, d)
    n = 3 * m.neq
    assert np.all(d.efc_type[:n] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
    efc_J = d.efc_J.reshape(d.nefc, m.nv)[:n]
    _, (_, _, loops, r, *_) = probe
    np.testing.assert_allclose(loops.J, efc_J, atol=JAC_TOL)
    np.testing.assert_allclose(r, d.efc_pos[:n], atol=JAC_TOL)


def test_qp_at_standing(digit, wbc, probe):
    """Solved; A x = b and the bounds hold when recomputed from the QP data; the corner
    forces carry the robot; ctrl = tau / gear within range."""
    _, (*_, terms, ctrl, info) = probe
    qp = terms.qp
    assert info.status == Status.CONVERGED
    lay = W._layout(wbc)
    x = np.concatenate([info.qdd, info.tau, info.force.reshape(-1), info.lam])
    assert x.shape == (lay.n,)
    assert np.abs(qp.A @ x - qp.b).max() <= QP_ABS_TOL
    Cx = qp.C @ x
    assert np.all(Cx >= qp.l - QP_ABS_TOL) and np.all(Cx <= qp.u + QP_ABS_TOL)
    assert max(float(r) for r in info.residuals) <= QP_ABS_TOL
    weight = digit.sim_mj.body_mass.sum() * -digit.sim_mj.opt.gravity[2]
    assert abs(info.force[..., 2].sum() / weight - 1.0) < 0.1
    np.testing.assert_allclose(ctrl, info.tau / wbc.gear, rtol=1e-12)
    assert not info.saturated.any()
    assert np.all(np.abs(info.tau) <= wbc.tau_max + 1e-9)


@pytest.fixture(scope="module")
def stand_rollout(digit, wbc, stand):
    f = S.make_stand_rollout(wbc, DURATION, log_dt=0.01)
    perts = ro.stack([
        ro.nominal(digit),
        ro.nominal(digit, push=PUSH, push_start=0.1, push_duration=0.1),
    ])  # fmt: skip
    out = f(stand.target, jnp.asarray(stand.qpos), jnp.asarray(stand.qvel), perts)
    return jax.tree.map(np.asarray, out)


@pytest.mark.slow
def test_stand_rollout_qp_solved(stand_rollout):
    """Every QP of both rollouts (pushed or not) solved, its residuals below tolerance."""
    log = stand_rollout.log
    assert log.t.shape == (2, round(DURATION / 0.01))
    assert np.all(log.qp_unsolved == 0)
    assert log.qp_residual.max() <= QP_ABS_TOL
    assert np.all(log.saturated == 0)


@pytest.mark.slow
def test_stand_rollout_upright(stand_rollout, stand):
    log = stand_rollout.log
    assert not stand_rollout.fell.any()
    assert np.all(np.isinf(stand_rollout.t_fall))
    assert log.torso_error[0].max() < MAX_TORSO_ERROR
    assert np.abs(log.base_height[0] - log.base_height[0, 0]).max() < 0.01  # m


def test_leg_masks(digit, wbc):
    """Each leg's actuators: those whose joint moves that foot (its site Jacobian, loops
    ignored, has a column there) or drives its closed chain (the toe motors); mirror images
    of each other; the arms in neither."""
    m = digit.sim_mj
    d = mujoco.MjData(m)
    d.qpos[:] = digit.qpos_nominal_sim
    mujoco.mj_forward(m, d)
    names = [m.joint(int(j)).name for j in m.actuator_trnid[:, 0]]
    for side, site in enumerate(wbc.foot_site):
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        moves = np.abs(np.vstack([jp, jr])[:, wbc.act_dof]).max(0) > 1e-9
        assert np.all(wbc.leg[side][moves] == 1)  # every joint on the foot's chain
        prefix = ("left_", "right_")[side]
        assert [n for n, x in zip(names, wbc.leg[side], strict=True) if x] == [
            n for n in names if n.startswith(prefix) and not n.startswith(prefix + "shoulder")
            and not n.startswith(prefix + "elbow")]  # fmt: skip
    assert wbc.leg.sum() == 12 and np.all(wbc.leg.sum(0) <= 1)


def test_rejects_unsupported_robots(fivelink):
    with pytest.raises(ModelError, match="free-floating base"):
        W.make_wbc(fivelink)


@pytest.mark.slow
def test_physics_step_is_mjx_step(digit, wbc, stand):
    """The controller between fwd_velocity and fwd_actuation leaves the physics exactly
    mjx.step's with the same ctrl and push (one more compile of mjx.step: slow)."""
    m = wbc.sim.mx
    xfrc = jnp.zeros((digit.sim_mj.nbody, 6)).at[wbc.sim.torso_body, :3].set(jnp.array(PUSH))

    @jax.jit
    def both(qpos, qvel):
        d0 = mjx.make_data(m).replace(qpos=qpos, qvel=qvel)
        d1, info = W.physics_step(wbc, m, d0, stand.target, xfrc)
        ctrl = jnp.clip(info.tau / wbc.gear, wbc.ctrl_lo, wbc.ctrl_hi)
        d2 = mjx.step(m, d0.replace(ctrl=ctrl, xfrc_applied=xfrc))
        return d1.qpos, d1.qvel, d2.qpos, d2.qvel

    qvel = stand.qvel + 0.1 * np.random.default_rng(1).standard_normal(digit.sim_mj.nv)
    q1, v1, q2, v2 = map(np.asarray, both(jnp.asarray(stand.qpos), jnp.asarray(qvel)))
    np.testing.assert_array_equal(q1, q2)  # measured: identical
    np.testing.assert_array_equal(v1, v2)


@pytest.mark.slow
def test_simulate_stand_cli(tmp_path, stand_rollout, capsys):
    """``hzdjax simulate --scenario stand``: the fixture's two rollouts (same duration, push
    and batch: the persistent cache serves the compile), one csv row each."""
    import csv

    from hzdjax.cli import main

    push = ",".join(f"{x:g}" for x in PUSH) + "@0.1:0.1"
    rc = main(["simulate", "--scenario", "stand", "--seconds", str(DURATION), "--push", push,
               "--out", str(tmp_path)])  # fmt: skip
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / S.STAND_CSV)))
    assert [r["perturbation"] for r in rows] == ["none", push]
    for k, r in enumerate(rows):
        assert r["fell"] == "False"
        err = np.degrees(stand_rollout.log.torso_error[k].max())
        assert float(r["max_torso_error_deg"]) == pytest.approx(err, rel=1e-6)
        assert int(r["qp_unsolved_steps"]) == 0
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--push", "1,2@3:0.2"], ["--push", "'1,2@3:0.2'", "FX,FY,FZ@T:DURATION"]),
        (["--push", "0,50,0@3:0.2", "--seconds", "2"], ["--push", "starts at 3 s"]),
        (["--push", "0,50,0@1:0"], ["--push", "duration > 0"]),
        (["--seconds", "-1"], ["--seconds", "-1"]),
        (["--push", "0,5,0@1:1", "0,5,0@1:1"], ["given twice"]),
        (["runs/x"], ["DIR", "no library folder"]),
    ],
)
def test_simulate_stand_bad_input(argv, words, capsys):
    """Bad input: exit 2, one line naming the option and the value, nothing written."""
    from hzdjax.cli import main

    assert main(["simulate", "--scenario", "stand", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    for w in words:
        assert w in err


def test_simulate_schedule_needs_dir(capsys):
    from hzdjax.cli import main

    assert main(["simulate"]) == 2
    assert "DIR" in capsys.readouterr().err


@pytest.fixture(scope="module")
def digit_gait(digit):
    """The IPOPT Digit gait (benchmarks/results/gait_ipopt-digit.npy), its problem."""
    from pathlib import Path

    from hzdjax.collocation import GaitConfig, GaitProblem

    path = Path(__file__).resolve().parents[1] / "benchmarks/results/gait_ipopt-digit.npy"
    prob = GaitProblem(digit, GaitConfig(n_intervals=10))
    z = np.load(path)
    if z.shape[0] != prob.nlp.n:
        pytest.skip(f"{path.name} has {z.shape[0]} variables, the NLP {prob.nlp.n}")
    return prob, prob.unpack(z)


@pytest.mark.slow
def test_walking_qp_at_the_gait_start(digit, wbc, digit_gait):
    """The single-support QP at the gait's first node (sim state, springs at rest): solved,
    residuals below tolerance, torques inside their limits, the stance foot's acceleration
    rows hold, all the weight on the stance (left) corners."""
    from hzdjax.sim.control import ControlConfig, control_params
    from hzdjax.sim.initial import initial_state
    from hzdjax.sim.wbc_walk import walk_qp, walk_target

    prob, g = digit_gait
    sx = ro.setup(digit, ControlConfig(phase="time"))
    p = control_params(sx.ctl, digit, prob, g)
    st = initial_state(digit, g)
    mx = wbc.sim.mx

    @jax.jit
    def solve(qpos, qvel):
        d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)
        d = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
        t = walk_target(sx.ctl, p, jnp.asarray(0), 0.0, 1.0 / p.T)
        terms = walk_qp(wbc, wbc.config, mx, d, t)
        return terms, W.solve_terms(wbc, terms, W._layout(wbc, feet=1))

    terms, (ctrl, info) = solve(jnp.asarray(st.qpos), jnp.asarray(st.qvel))
    assert int(info.status) == int(Status.CONVERGED)
    assert max(float(r) for r in info.residuals) < QP_ABS_TOL
    assert info.force.shape == (1, 4, 3)
    assert np.all(np.abs(info.tau) <= wbc.tau_max + 1e-9)
    x = np.concatenate([info.qdd, info.tau, np.ravel(info.force), info.lam])
    np.testing.assert_allclose(np.asarray(terms.qp.A) @ x, terms.qp.b, atol=QP_ABS_TOL)
    assert float(info.force[..., 2].sum()) > 0.5 * digit.sim_mj.body_mass.sum() * 9.81


@pytest.mark.slow
def test_walking_qp_torques_towards_the_gait(digit, wbc, digit_gait):
    """WbcConfig.w_tau_ff: the walking QP's torques are regularised towards the gait's at
    the phase (WalkTarget.tau_ff: the gait's torques on the outputs, 0 on the held arms);
    the larger the weight, the nearer the solution's torques to them, with the equality
    rows still holding."""
    from hzdjax.sim.control import ControlConfig, control_params
    from hzdjax.sim.initial import initial_state
    from hzdjax.sim.wbc_walk import walk_qp, walk_target

    prob, g = digit_gait
    sx = ro.setup(digit, ControlConfig(phase="time"))
    p = control_params(sx.ctl, digit, prob, g)
    st = initial_state(digit, g)
    mx = wbc.sim.mx
    t = walk_target(sx.ctl, p, jnp.asarray(0), 0.0, 1.0 / p.T)
    held = sx.ctl.out_of_act < 0
    u0 = np.asarray(p.u_nodes)[0]  # left stance at tau = 0: the gait's first node
    np.testing.assert_allclose(np.asarray(t.tau_ff)[~held], u0[sx.ctl.out_of_act[~held]])
    assert np.all(np.asarray(t.tau_ff)[held] == 0.0)

    @jax.jit
    def solve(cfg, qpos, qvel):
        d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)
        d = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
        terms = walk_qp(wbc, cfg, mx, d, t)
        return terms, W.solve_terms(wbc, terms, W._layout(wbc, feet=1))

    dist = []
    for w_ff in (0.0, 0.1, 10.0):
        cfg = jax.tree.map(jnp.asarray, wbc.config._replace(w_tau_ff=w_ff))
        terms, (_, info) = solve(cfg, jnp.asarray(st.qpos), jnp.asarray(st.qvel))
        assert int(info.status) == int(Status.CONVERGED)
        x = np.concatenate([info.qdd, info.tau, np.ravel(info.force), info.lam])
        np.testing.assert_allclose(np.asarray(terms.qp.A) @ x, terms.qp.b, atol=QP_ABS_TOL)
        dist.append(float(np.linalg.norm(np.asarray(info.tau) - np.asarray(t.tau_ff))))
    assert dist[0] > dist[1] > dist[2] and dist[2] < 0.2 * dist[0]


@pytest.mark.slow
def test_wbc_walks_two_steps(digit, wbc, digit_gait):
    """The walking WBC as the rollout step (time phase): 1.1 s in MJX, two touchdowns near
    T and 2T, no fall, the torso within 3 degrees of upright-as-the-gait."""
    import hzdjax.sim.metrics as mt
    from hzdjax.sim.control import ControlConfig, control_params
    from hzdjax.sim.initial import initial_state
    from hzdjax.sim.wbc_walk import make_walk_step

    prob, g = digit_gait
    sx = ro.setup(digit, ControlConfig(phase="time"))
    p = control_params(sx.ctl, digit, prob, g)
    st = initial_state(digit, g)
    f = ro.make_rollout(sx, 1.1, step=make_walk_step(wbc, sx.ctl))
    out = f(ro.stack([p]), jnp.asarray(st.qpos)[None], jnp.asarray(st.qvel)[None],
            ro.stack([ro.nominal(digit)]))  # fmt: skip
    log = jax.tree.map(lambda a: np.asarray(a)[0, 0], out.log)
    t_ev = np.asarray(out.events.t[0, 0])
    assert int(out.steps[0, 0]) == 2
    assert 0.8 * g.T < t_ev[1] < 1.2 * g.T and 1.7 * g.T < t_ev[2] < 2.3 * g.T
    assert not bool(mt.fall_flags(jax.tree.map(jnp.asarray, log), log.torso_pos[0, 2]).any())
    assert np.degrees(mt.tilt(log.torso_quat)).max() < np.degrees(np.abs(g.q[:, 4]).max()) + 3


@pytest.mark.slow
def test_wbc_mujoco_c_matches_mjx(digit, wbc, digit_gait):
    """The walking QP on MuJoCo C (make_walk_controller: it computes its own model
    quantities from the sensed qpos and qvel) and as MJX's rollout step (it shares the
    physics step's) follow the same trajectory over the first step (time phase)."""
    from hzdjax.sim.control import ControlConfig, control_params
    from hzdjax.sim.initial import initial_state
    from hzdjax.sim.wbc_walk import make_walk_controller, make_walk_step

    prob, g = digit_gait
    sx = ro.setup(digit, ControlConfig(phase="time"))
    p = control_params(sx.ctl, digit, prob, g)
    st = initial_state(digit, g)
    dur = 0.8 * float(g.T)  # before the first touchdown
    f = ro.make_rollout(sx, dur, step=make_walk_step(wbc, sx.ctl))
    out = f(ro.stack([p]), jnp.asarray(st.qpos)[None], jnp.asarray(st.qvel)[None],
            ro.stack([ro.nominal(digit)]))  # fmt: skip
    ctl_c = jax.jit(make_walk_controller(wbc, sx.ctl))
    c = ro.rollout_c(sx, p, st.qpos, st.qvel, ro.nominal(digit), dur, ctl_fn=ctl_c)
    n = len(c.log.t)
    log = jax.tree.map(lambda a: np.asarray(a)[0, 0, :n], out.log)
    np.testing.assert_allclose(log.t, c.log.t, atol=1e-12)
    np.testing.assert_allclose(log.tau, c.log.tau, atol=1e-12)
    dq = np.abs(log.qpos - c.log.qpos).max()
    dv = np.abs(log.qvel - c.log.qvel).max()
    assert dq < WBC_PARITY_TOL and dv < WBC_PARITY_TOL * 1e2, (dq, dv)
    assert np.ptp(log.qpos[:, 0]) > 0.05  # it walked (m)


def test_walking_xy_task_reference(digit):
    """wbc_walk.base_xy_accel: the gait's horizontal acceleration at the phase plus PD on the
    torso's position relative to the stance foot and on its velocity, right stance seen in
    the mirrored world (y flipped in and out); on the gait's state, the gait's acceleration."""
    from types import SimpleNamespace

    from hzdjax.sim import control as C
    from hzdjax.sim.wbc_walk import base_xy_accel

    ctl = C.make_controller(digit, C.ControlConfig())
    cfg = W.WbcConfig(kp_walk_xy=10.0, kd_walk_xy=4.0)
    nn = 3
    p = SimpleNamespace(tau_nodes=jnp.linspace(0, 1, nn),
                        p_nodes=jnp.tile(jnp.array([0.02, -0.09]), (nn, 1)),
                        v_nodes=jnp.tile(jnp.array([0.6, 0.1]), (nn, 1)),
                        a_nodes=jnp.tile(jnp.array([0.3, -0.5]), (nn, 1)))  # fmt: skip
    feet = dict(foot_x=jnp.array([0.3, 0.5]), foot_y=jnp.array([0.1, -0.1]))
    for stance, flip in ((C.LEFT, 1.0), (C.RIGHT, -1.0)):
        st = C.ControlState(jnp.zeros(()), jnp.asarray(stance), jnp.asarray(0))
        foot = np.array([[0.3, 0.1], [0.5, -0.1]])[stance]
        qpos, qvel = np.zeros(digit.sim_mj.nq), np.zeros(digit.sim_mj.nv)
        qpos[:2] = foot + [0.05, flip * -0.12]  # 0.03 ahead of the gait, 0.03 further out
        qvel[:2] = [0.5, flip * 0.2]
        s = SimpleNamespace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), **feet)
        a = np.asarray(base_xy_accel(ctl, cfg, p, st, s, 0.4))
        want = np.array([0.3 + 10 * -0.03 + 4 * 0.1, -0.5 + 10 * 0.03 + 4 * -0.1])
        np.testing.assert_allclose(a, want * [1.0, flip], atol=1e-12)
        qpos[:2], qvel[:2] = foot + [0.02, flip * -0.09], [0.6, flip * 0.1]  # on the gait
        s = SimpleNamespace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel), **feet)
        a = np.asarray(base_xy_accel(ctl, cfg, p, st, s, 0.4))
        np.testing.assert_allclose(a, [0.3, flip * -0.5], atol=1e-12)


@pytest.mark.slow
def test_walking_qp_xy_task(digit, wbc, digit_gait):
    """WbcConfig.w_walk_xy: the heavier the horizontal torso task, the nearer the QP's
    torso acceleration (Jp qdd + Jdot qd) to the task's target; the equalities hold."""
    from hzdjax.sim.control import ControlConfig, control_params
    from hzdjax.sim.initial import initial_state
    from hzdjax.sim.wbc_walk import walk_qp, walk_target

    prob, g = digit_gait
    sx = ro.setup(digit, ControlConfig(phase="time"))
    p = control_params(sx.ctl, digit, prob, g)
    st = initial_state(digit, g)
    mx = wbc.sim.mx
    target = jnp.array([-0.8, 0.6])  # m/s^2, world: away from the gait's
    t = walk_target(sx.ctl, p, jnp.asarray(0), 0.0, 1.0 / p.T)._replace(a_xy=target)
    tb = wbc.sim.torso_body

    @jax.jit
    def solve(cfg, qpos, qvel):
        d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)
        d = mjx.fwd_velocity(mx, mjx.fwd_position(mx, d))
        terms = walk_qp(wbc, cfg, mx, d, t)
        k = W.kinematics(wbc, mx, d)
        torso = W.point_jac(wbc, k, d.xpos[tb], tb)
        return terms, W.solve_terms(wbc, terms, W._layout(wbc, feet=1)), torso

    dist = []
    for w_xy in (0.0, 10.0, 1000.0):
        cfg = jax.tree.map(jnp.asarray, wbc.config._replace(w_walk_xy=w_xy))
        terms, (_, info), torso = solve(cfg, jnp.asarray(st.qpos), jnp.asarray(st.qvel))
        assert int(info.status) == int(Status.CONVERGED)
        x = np.concatenate([info.qdd, info.tau, np.ravel(info.force), info.lam])
        np.testing.assert_allclose(np.asarray(terms.qp.A) @ x, terms.qp.b, atol=QP_ABS_TOL)
        acc = np.asarray(torso.Jp[:2] @ info.qdd + torso.ap[:2])
        dist.append(float(np.linalg.norm(acc - np.asarray(target))))
    assert dist[0] > dist[1] > dist[2] and dist[2] < 0.2 * dist[0]
