"""robot.yaml loading: user errors, the opt -> sim map, the mirror matrix, the opt model."""

from __future__ import annotations

import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import hzdjax
import hzdjax.model as hm
from hzdjax import cli
from hzdjax.errors import HzdError, ModelError, RobotError
from hzdjax.robot import ASSETS, project_loops

N_STATES = 50
NOISE = 0.05  # rad (and m) on the base and the actuated joints
FEET = ("left_foot", "right_foot")
FLIP_Y = np.diag([1.0, -1.0, 1.0])


# ---------------------------------------------------------------------------------------
# malformed inputs


def _copy(tmp_path: Path, robot: str) -> Path:
    """A copy of an asset folder in tmp_path; returns its robot.yaml."""
    dst = tmp_path / robot
    shutil.copytree(ASSETS / robot, dst, ignore=shutil.ignore_patterns("*.py"))
    return dst / "robot.yaml"


def _edit(path: Path, old: str, new: str, count: int = 1) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, count))


def _error(yaml_path: Path, cls=HzdError) -> HzdError:
    with pytest.raises(cls) as info:
        hzdjax.load_robot(yaml_path)
    err = info.value
    assert str(err) == f"{err.file}: {err.field}: {err.problem}"  # the one line the CLI prints
    assert "\n" not in str(err)
    return err


def _assert_error(err: HzdError, file: Path, field: str, *words: str) -> None:
    assert Path(err.file) == file, err
    assert err.field == field, err
    for w in words:
        assert w.lower() in err.problem.lower(), (w, err)


# (asset, old text, new text, field, words of the problem); the file is the robot.yaml
YAML_CASES = {
    "unknown top-level key": ("fivelink", "friction: 0.8", "friction: 0.8\nfrictoin: 1", "frictoin",
                              ["unknown field"]),
    "missing mjcf": ("fivelink", "mjcf: fivelink.xml\n", "", "mjcf", ["missing"]),
    "mjcf file missing": ("fivelink", "mjcf: fivelink.xml", "mjcf: nosuch.xml", "mjcf",
                          ["not found", "nosuch.xml"]),
    "springs: unknown joint": ("fivelink", "springs: []", "springs: [left_hip, left_shin]",
                               "springs[1]", ["unknown joint", "left_shin"]),
    "locked: unknown joint": ("fivelink", "locked: []", "locked: [left_elbow]", "locked[0]",
                              ["unknown joint", "left_elbow"]),
    "mirror.joints: unknown joint": ("fivelink", "[left_knee, right_knee, 1]",
                                     "[left_knee, right_kne, 1]", "mirror.joints[1]",
                                     ["unknown joint", "right_kne"]),
    "limits.velocity: unknown joint": ("fivelink", "left_knee: 10.0", "left_ankle: 10.0",
                                       "limits.velocity.left_ankle", ["unknown joint"]),
    "contacts: unknown site": ("fivelink", "{site: left_foot,", "{site: left_toe,",
                               "contacts.left.site", ["unknown site", "left_toe"]),
    "torso_site: unknown site": ("fivelink", "torso_site: torso ", "torso_site: chest ",
                                 "torso_site", ["unknown site", "chest"]),
    "contact type": ("fivelink", "{site: right_foot, type: point}",
                     "{site: right_foot, type: line}", "contacts.right.type",
                     ["flat", "point", "line"]),
    "flat contact without half_length": ("fivelink", "{site: left_foot, type: point}",
                                         "{site: left_foot, type: flat, half_width: 0.04}",
                                         "contacts.left.half_length", ["missing"]),
    "negative friction": ("fivelink", "friction: 0.8", "friction: -0.8", "friction",
                          ["positive", "-0.8"]),
    "bad base": ("fivelink", "base: planar", "base: floating", "base",
                 ["free", "planar", "floating"]),
    "base free without a free joint": ("fivelink", "base: planar", "base: free", "base",
                                       ["free joint"]),
    "loop rod not body2 of its connect": ("digit", "rod: left_toe_a_rod", "rod: left_toe_b_rod",
                                          "loops[1].rod", ["left_toe_b_rod", "body2",
                                                           "left_toe_a"]),
    "springs not a list": ("fivelink", "springs: []", "springs: left_hip", "springs",
                           ["expected a list", "left_hip"]),
    "limits.velocity not a mapping": ("fivelink", "    left_hip: 10.0\n    left_knee: 10.0\n"
                                      "    right_hip: 10.0\n    right_knee: 10.0\n",
                                      "    - 10.0\n",
                                      "limits.velocity", ["expected a mapping"]),
    "limits.base: unknown angle": ("fivelink", "limits:\n", "limits:\n  base: {yaw: 0.1}\n",
                                   "limits.base.yaw", ["unknown base angle", "pitch"]),
    "limits.base: reversed range": ("fivelink", "limits:\n",
                                    "limits:\n  base: {pitch: [0.3, 0.1]}\n",
                                    "limits.base.pitch", ["lo < hi", "0.3"]),
    "limits.base: asymmetric roll": ("digit", "roll: 0.05", "roll: [-0.05, 0.1]",
                                     "limits.base.roll", ["symmetric", "mirror"]),
    "unknown keyframe": ("fivelink", "nominal_keyframe: stand", "nominal_keyframe: crouch",
                         "nominal_keyframe", ["keyframe", "crouch"]),
    "yaml syntax": ("fivelink", "springs: []", "springs: [left_hip", "yaml", ["line"]),
}  # fmt: skip


@pytest.mark.parametrize("case", YAML_CASES)
def test_robot_yaml_errors(tmp_path, case):
    asset, old, new, field, words = YAML_CASES[case]
    yml = _copy(tmp_path, asset)
    _edit(yml, old, new)
    err = _error(yml, RobotError)
    _assert_error(err, yml, field, *words)


def test_top_level_not_a_mapping(tmp_path):
    yml = _copy(tmp_path, "fivelink")
    yml.write_text("- name: fivelink\n- mjcf: fivelink.xml\n")
    _assert_error(_error(yml, RobotError), yml, "robot.yaml", "mapping")


def test_unknown_robot_lists_the_known_ones():
    with pytest.raises(RobotError) as info:
        hzdjax.load_robot("nosuchrobot")
    err = info.value
    assert err.file == "nosuchrobot"
    assert "unknown robot" in err.problem
    for name in ("digit", "fivelink"):
        assert name in err.problem


# MJCF edits of fivelink.xml: (old text, new text, field, words of the problem)
_ACT = "<actuator>"
MJCF_CASES = {
    "weld equality": (_ACT, '<equality><weld name="glue" body1="left_tibia" body2="right_tibia"/>'
                      "</equality>\n" + _ACT, "equality 'glue'", ["unsupported", "weld"]),
    "tendon": (_ACT, '<tendon><fixed name="tie"><joint joint="left_hip" coef="1"/>'
               '<joint joint="right_hip" coef="1"/></fixed></tendon>\n' + _ACT, "tendon 'tie'",
               ["tendon", "unsupported"]),
    "site transmission": (_ACT, _ACT + '\n<general name="thruster" site="torso" '
                          'gear="0 0 1 0 0 0"/>', "actuator 'thruster'", ["joint-transmission"]),
}  # fmt: skip


@pytest.mark.parametrize("case", MJCF_CASES)
def test_mjcf_unsupported(tmp_path, case):
    old, new, field, words = MJCF_CASES[case]
    yml = _copy(tmp_path, "fivelink")
    xml = yml.parent / "fivelink.xml"
    _edit(xml, old, new)
    err = _error(yml, ModelError)
    assert Path(err.file) == xml
    assert err.field == field, err
    for w in words:
        assert w in err.problem, err
    # the same check when the MJCF is read on its own
    with pytest.raises(ModelError) as info:
        hm.from_mjcf(xml)
    assert info.value.field == err.field and info.value.problem == err.problem


def test_mjcf_syntax_error(tmp_path):
    yml = _copy(tmp_path, "fivelink")
    xml = yml.parent / "fivelink.xml"
    _edit(xml, "</worldbody>", "</worldbod>")
    err = _error(yml, ModelError)
    _assert_error(err, xml, "mjcf", "XML_ERROR_MISMATCHED_ELEMENT", "line number")
    assert str(xml) in str(err)


def test_cli_reports_one_line(tmp_path, capsys):
    yml = _copy(tmp_path, "fivelink")
    _edit(yml, "friction: 0.8", "friction: -1")
    assert cli.main(["check", str(yml)]) == 2
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert len(lines) == 1, out.err
    assert lines[0].startswith("hzdjax: error:")
    assert str(yml) in lines[0] and "friction" in lines[0]
    assert "Traceback" not in out.err + out.out


# ---------------------------------------------------------------------------------------
# opt -> sim and the mirror (Digit: one compiled program makes the states, one checks them)


@pytest.fixture(scope="module")
def digit_states(digit):
    """The nominal pose (row 0) and N_STATES random loop-closed opt states near it, with
    random velocities tangent to the loops; also the opt loop residuals and J v."""
    rng = np.random.default_rng(0)
    nv = digit.opt.nv
    noisy = np.zeros(nv, bool)
    noisy[:6] = True
    noisy |= digit.B.any(axis=1)
    q0 = digit.q_nominal + NOISE * rng.standard_normal((N_STATES + 1, nv)) * noisy
    q0[0] = digit.q_nominal
    v0 = rng.standard_normal((N_STATES + 1, nv))

    def make(q, v):
        q = project_loops(digit, q)
        ls = hm.loop_closures(digit.opt, q)
        v = v - jnp.linalg.pinv(ls.jac) @ (ls.jac @ v)
        return q, v, ls.residual, ls.jac @ v

    return jax.jit(jax.vmap(make))(jnp.asarray(q0), jnp.asarray(v0))


@pytest.fixture(scope="module")
def digit_check(digit):
    """(q, v) -> sim qpos, qvel, sim loop residuals and velocities, sim and opt foot sites."""

    def f(q, v):
        qpos, qvel = digit.to_sim(q, v)
        ls = hm.loop_closures(digit.sim, qpos)
        sim = hm.all_sites(digit.sim, hm.forward_kinematics(digit.sim, qpos))
        opt = hm.all_sites(digit.opt, hm.forward_kinematics(digit.opt, q))
        feet = lambda model, sites: [(sites.pos[i], sites.mat[i]) for i in map(model.site_id, FEET)]
        return qpos, qvel, ls.residual, ls.jac @ qvel, feet(digit.sim, sim), feet(digit.opt, opt)

    return jax.jit(jax.vmap(f))


@pytest.fixture(scope="module")
def digit_sim_states(digit_states, digit_check):
    return digit_check(*digit_states[:2])


def test_random_states_are_loop_closed(digit, digit_states):
    q, v, res, loop_vel = digit_states
    assert q.shape == (N_STATES + 1, digit.opt.nv) == (51, 24)
    assert res.shape[1] == len(digit.opt.loops) == 6
    assert np.abs(res).max() < 1e-12
    assert np.abs(loop_vel).max() < 1e-10
    # the projection moved the passive joints, not the others
    moved = np.abs(np.asarray(q) - digit.q_nominal).max(axis=0) > 1e-3
    assert moved[:6].all() and moved[digit.B.any(axis=1)].all()
    assert moved[hzdjax.robot.passive_dofs(digit)].any()
    np.testing.assert_allclose(q[0], digit.q_nominal, atol=1e-12)


def test_to_sim_closes_the_sim_loops(digit, digit_sim_states):
    qpos, qvel, res, loop_vel, feet_sim, feet_opt = digit_sim_states
    assert qpos.shape == (N_STATES + 1, digit.sim.nq) and qvel.shape == (N_STATES + 1, digit.sim.nv)
    assert res.shape[1] == 3 * len(digit.sim.loops) == 18
    assert np.abs(res).max() < 1e-10
    assert np.abs(loop_vel).max() < 1e-9
    for (p_sim, R_sim), (p_opt, R_opt) in zip(feet_sim, feet_opt, strict=True):
        np.testing.assert_allclose(p_sim, p_opt, rtol=0, atol=1e-10)
        np.testing.assert_allclose(R_sim, R_opt, rtol=0, atol=1e-10)
    # free-base and rod-ball quaternions are unit; locked joints sit at their opt weld values
    for a in [3] + [qadr for qadr, *_ in digit.sim_map.rods]:
        np.testing.assert_allclose(np.linalg.norm(qpos[:, a : a + 4], axis=1), 1.0, atol=1e-12)
    sim = digit.sim
    welded = [j for j, n in enumerate(sim.jnt_names) if sim.jnt_type[j] in (2, 3)]
    welded = [j for j in welded if sim.jnt_names[j] not in digit.opt.jnt_names]
    assert len(welded) == 12  # 4 springs, 8 arm joints
    qa = [sim.jnt_qposadr[j] for j in welded]
    np.testing.assert_array_equal(
        qpos[:, qa], np.broadcast_to(digit.sim_map.fixed_qpos[qa], (len(qpos), 12))
    )
    np.testing.assert_array_equal(qvel[:, [sim.jnt_dofadr[j] for j in welded]], 0.0)


def test_to_sim_float32(digit, digit_states, digit_sim_states):
    q, v = digit_states[:2]
    qpos64, qvel64 = digit_sim_states[:2]
    qpos32, qvel32 = jax.jit(jax.vmap(digit.to_sim))(q.astype(jnp.float32), v.astype(jnp.float32))
    assert qpos32.dtype == jnp.float32 and qvel32.dtype == jnp.float32
    np.testing.assert_allclose(qpos32, qpos64, rtol=0, atol=1e-4)
    scale = max(1.0, float(np.abs(qvel64).max()))
    np.testing.assert_allclose(qvel32, qvel64, rtol=0, atol=1e-4 * scale)


def test_fivelink_to_sim_is_a_copy(fivelink):
    rng = np.random.default_rng(1)
    q = fivelink.q_nominal + 0.1 * rng.standard_normal(fivelink.opt.nq)
    v = rng.standard_normal(fivelink.opt.nv)
    qpos, qvel = jax.jit(fivelink.to_sim)(jnp.asarray(q), jnp.asarray(v))
    np.testing.assert_array_equal(qpos, q)
    np.testing.assert_array_equal(qvel, v)


@pytest.mark.parametrize("name", ["digit", "fivelink"])
def test_mirror_is_an_involution(request, name):
    robot = request.getfixturevalue(name)
    M = robot.mirror
    assert M.shape == (robot.opt.nv, robot.opt.nv)
    np.testing.assert_array_equal(M @ M, np.eye(robot.opt.nv))
    np.testing.assert_array_equal(M, M.T)
    assert set(np.unique(M)) <= {-1.0, 0.0, 1.0}


def test_digit_nominal_pose_is_symmetric(digit):
    q = digit.q_nominal
    np.testing.assert_allclose((digit.mirror @ q)[6:], q[6:], rtol=0, atol=1e-6)


def test_digit_mirror_swaps_the_feet(digit, digit_states, digit_sim_states, digit_check):
    """Mirrored states: feet swapped and reflected (y -> -y); loops still closed."""
    q, v = digit_states[:2]
    M = jnp.asarray(digit.mirror)
    _, _, res, loop_vel, _, feet_m = digit_check(q @ M.T, v @ M.T)
    (p_left, R_left), (p_right, R_right) = digit_sim_states[5]
    (p_left_m, R_left_m), (p_right_m, R_right_m) = feet_m
    np.testing.assert_allclose(p_left_m, p_right @ FLIP_Y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(p_right_m, p_left @ FLIP_Y, rtol=0, atol=1e-9)
    # the frames mirror too (x forward, z along the sole normal): R' = F R F
    np.testing.assert_allclose(R_left_m, FLIP_Y @ R_right @ FLIP_Y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(R_right_m, FLIP_Y @ R_left @ FLIP_Y, rtol=0, atol=1e-9)
    # a symmetric robot: the mirror of a loop-closed state is loop-closed
    assert np.abs(res).max() < 1e-10
    assert np.abs(loop_vel).max() < 1e-9


# ---------------------------------------------------------------------------------------
# the opt model


@pytest.mark.parametrize("name", ["digit", "fivelink"])
def test_opt_model_keeps_the_mass(request, name):
    robot = request.getfixturevalue(name)
    assert abs(robot.opt.total_mass - robot.sim.total_mass) < 1e-9
    assert abs(robot.opt.total_mass - float(robot.sim_mj.body_mass.sum())) < 1e-9


def test_rod_lengths_are_the_connect_anchor_distances(digit):
    """Each opt rod length is the sim distance from the rod's ball centre to its connect
    anchor, at qpos0 (MuJoCo's own kinematics)."""
    m = digit.sim_mj
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    opt_loops = {lp.name: lp for lp in digit.opt.loops}
    assert len(opt_loops) == m.neq == 6
    for e in range(m.neq):
        name = m.equality(e).name
        rod = int(m.eq_obj2id[e])
        ball = d.xanchor[m.body_jntadr[rod]]
        anchor = d.xpos[rod] + d.xmat[rod].reshape(3, 3) @ m.eq_data[e, 3:6]
        lp = opt_loops[name]
        assert lp.kind == "distance"
        assert abs(np.linalg.norm(anchor - ball) - lp.length) < 1e-12, name
        assert 0.05 < lp.length < 1.0
