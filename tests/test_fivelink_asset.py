"""Checks of the planar five-link (RABBIT-like) asset: MuJoCo, MJX and yaml only."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

ASSET = Path(__file__).resolve().parents[1] / "assets" / "fivelink"
XML = ASSET / "fivelink.xml"
ACTUATED = ["left_hip", "left_knee", "right_hip", "right_knee"]


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(XML))


def stand_data(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    return data


def test_sizes_and_joint_order(model):
    assert model.nq == model.nv == 7
    assert model.nu == 4
    names = [model.joint(i).name for i in range(model.njnt)]
    assert names[:3] == ["base_x", "base_z", "base_pitch"]
    assert sorted(names[3:]) == sorted(ACTUATED)
    assert [model.actuator(i).name for i in range(model.nu)] == ACTUATED
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-150, 150]] * 4)
    np.testing.assert_allclose(model.dof_damping, 0.0)
    np.testing.assert_allclose(model.jnt_stiffness, 0.0)


def test_total_mass(model):
    assert model.body_mass.sum() == pytest.approx(12 + 2 * (6.8 + 3.2))


def test_keyframe_feet_on_ground(model):
    data = stand_data(model)
    for side in ("left", "right"):
        site = model.site(f"{side}_foot").id
        assert abs(data.site_xpos[site, 2]) < 1e-6
        # identity in the tibia frame; a point foot needs only the position
        np.testing.assert_allclose(model.site_quat[site], [1, 0, 0, 0])
        assert data.site_xmat[site].reshape(3, 3)[2, 2] > 0.9  # z roughly up
    torso = model.site("torso").id
    assert data.site_xpos[torso, 2] > 0.9
    assert data.qpos[2] == 0.0  # torso upright
    assert np.all(data.qpos[[4, 6]] > 0.1)  # knees bent


def test_planar(model):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        data.qpos[:] = rng.uniform(-1.0, 1.0, model.nq)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        np.testing.assert_allclose(data.xipos[:, 1], 0.0, atol=1e-12)
        np.testing.assert_allclose(data.site_xpos[:, 1], 0.0, atol=1e-12)


def test_yaml_names_exist(model):
    cfg = yaml.safe_load((ASSET / "robot.yaml").read_text())
    assert cfg["name"] == "fivelink"
    assert (ASSET / cfg["mjcf"]).resolve() == XML
    assert cfg["base"] == "planar"
    model.site(cfg["torso_site"])
    model.key(cfg["nominal_keyframe"])
    for side in ("left", "right"):
        assert cfg["contacts"][side]["type"] == "point"
        model.site(cfg["contacts"][side]["site"])
    for left, right, sign in cfg["mirror"]["joints"]:
        model.joint(left), model.joint(right)
        assert sign in (-1, 1)
    assert set(cfg["limits"]["velocity"]) == set(ACTUATED)


def test_mjx_step_finite(model):
    import jax
    from mujoco import mjx

    mx = mjx.put_model(model)
    dx = mjx.put_data(model, stand_data(model))
    step = jax.jit(mjx.step)
    for _ in range(20):
        dx = step(mx, dx)
    assert np.all(np.isfinite(np.asarray(dx.qpos)))
    assert np.all(np.isfinite(np.asarray(dx.qvel)))


def test_falls_without_torque(model):
    data = stand_data(model)
    z0 = data.qpos[1]
    for _ in range(1000):
        mujoco.mj_step(model, data)
    assert data.qpos[1] < z0 - 0.1


def test_pd_holds_stance(model):
    data = stand_data(model)
    qref = model.key("stand").qpos.copy()
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in ACTUATED]
    vadr = [model.jnt_dofadr[model.joint(n).id] for n in ACTUATED]
    z0 = data.qpos[1]
    heights = []
    for _ in range(2000):
        tau = 800.0 * (qref[qadr] - data.qpos[qadr]) - 40.0 * data.qvel[vadr]
        data.ctrl[:] = np.clip(tau, -150.0, 150.0)
        mujoco.mj_step(model, data)
        heights.append(data.qpos[1])
    assert np.all(np.isfinite(data.qpos))
    assert np.max(np.abs(np.array(heights) - z0)) < 0.05
    assert abs(data.qpos[2]) < 0.1
