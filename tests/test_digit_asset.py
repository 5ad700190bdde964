"""Checks of assets/digit: the MJCF, its stand keyframe, robot.yaml and the reference figures."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
ASSET = ROOT / "assets" / "digit"
REFERENCE = ROOT / "../shared/reference/digit/digit-v3-fast.xml"

TOTAL_MASS = 47.9254
LEG_GAINS = (2000.0, 50.0)  # joint-space kp (Nm/rad), kd (Nm s/rad)
ARM_GAINS = (300.0, 10.0)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(ASSET / "digit.xml"))


@pytest.fixture(scope="module")
def config() -> dict:
    return yaml.safe_load((ASSET / "robot.yaml").read_text())


def stand_data(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    return data


def loop_residuals(model, data) -> dict[str, float]:
    """World distance between the two anchors of each connect equality."""
    out = {}
    for i in range(model.neq):
        b1, b2 = model.eq_obj1id[i], model.eq_obj2id[i]
        a1 = data.xpos[b1] + data.xmat[b1].reshape(3, 3) @ model.eq_data[i, :3]
        a2 = data.xpos[b2] + data.xmat[b2].reshape(3, 3) @ model.eq_data[i, 3:6]
        out[model.eq(i).name] = float(np.linalg.norm(a1 - a2))
    return out


def pd_ctrl(model, qpos, qvel, qstar):
    jnt = model.actuator_trnid[:, 0]
    qa, va = model.jnt_qposadr[jnt], model.jnt_dofadr[jnt]
    arm = np.array(["shoulder" in model.actuator(i).name or "elbow" in model.actuator(i).name
                    for i in range(model.nu)])  # fmt: skip
    kp = np.where(arm, ARM_GAINS[0], LEG_GAINS[0])
    kd = np.where(arm, ARM_GAINS[1], LEG_GAINS[1])
    tau = kp * (qstar - qpos[qa]) - kd * qvel[va]
    lo, hi = model.actuator_ctrlrange.T
    return np.clip(tau / model.actuator_gear[:, 0], lo, hi)


def test_counts_and_mass(model):
    assert (model.nq, model.nv, model.nu) == (61, 54, 20)
    assert model.neq == 6
    assert all(model.eq_type == mujoco.mjtEq.mjEQ_CONNECT)
    assert abs(model.body_mass.sum() - TOTAL_MASS) < 1e-4
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE and model.joint(0).name == "base"
    for name in ("left_achilles", "left_toe_a", "left_toe_b"):
        for side in ("left", "right"):
            assert model.eq(name.replace("left", side)).id >= 0


def test_keyframe_loops_and_feet(model):
    data = stand_data(model)
    res = loop_residuals(model, data)
    assert max(res.values()) < 1e-3, res
    for side in ("left", "right"):
        site = model.site(f"{side}_foot").id
        assert abs(data.site_xpos[site][2]) < 1e-3
        rot = data.site_xmat[site].reshape(3, 3)
        assert rot[:, 2] @ (0, 0, 1) > np.cos(np.radians(3))  # z up
        assert rot[:, 0] @ (1, 0, 0) > np.cos(np.radians(3))  # x forward


def test_stands_under_joint_pd(model):
    data = stand_data(model)
    jnt = model.actuator_trnid[:, 0]
    qstar = model.key("stand").qpos[model.jnt_qposadr[jnt]].copy()
    torso = model.body("torso").id
    for _ in range(5000):
        data.ctrl[:] = pd_ctrl(model, data.qpos, data.qvel, qstar)
        mujoco.mj_step(model, data)
        assert data.xpos[torso][2] > 0.9
    assert np.all(np.isfinite(data.qpos))
    tilt = np.degrees(np.arccos(data.xmat[torso][8]))
    assert tilt < 10, tilt


def test_mjx_step(model):
    jax = pytest.importorskip("jax")
    from mujoco import mjx

    mx = mjx.put_model(model)
    data = stand_data(model)
    dx = mjx.put_data(model, data)
    step = jax.jit(mjx.step)
    for _ in range(20):
        dx = step(mx, dx)
    for _ in range(20):
        mujoco.mj_step(model, data)
    qpos = np.asarray(dx.qpos)
    assert np.all(np.isfinite(qpos)) and np.all(np.isfinite(np.asarray(dx.qvel)))
    assert abs(qpos[2] - data.qpos[2]) < 1e-3


def test_mirror_map(model, config):
    assert config["name"] == "digit" and config["mjcf"] == "digit.xml"
    qpos = model.key(config["nominal_keyframe"]).qpos
    pairs = config["mirror"]["joints"]
    hinge_ball = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE]
    assert len(pairs) * 2 == len(hinge_ball) == 36
    for left, right, sign in pairs:
        jl, jr = model.joint(left), model.joint(right)
        assert jl.type[0] == jr.type[0]
        ql = qpos[jl.qposadr[0] : jl.qposadr[0] + (4 if jl.type[0] == 1 else 1)]
        qr = qpos[jr.qposadr[0] : jr.qposadr[0] + len(ql)]
        if len(ql) == 4:  # ball: (w, x, y, z) -> (w, sign x, y, sign z)
            want = ql * np.array([1, sign, 1, sign])
        else:
            want = sign * ql
        np.testing.assert_allclose(qr, want, atol=1e-6, err_msg=f"{left} -> {right}")
    names = set(config["springs"]) | set(config["locked"]) | set(config["limits"]["velocity"])
    for name in names:
        assert model.joint(name).id >= 0
    for loop in config["loops"]:
        eq = model.eq(loop["connect"])
        assert model.body(eq.obj2id[0]).name == loop["rod"] == model.joint(loop["rod"]).name
    for contact in config["contacts"].values():
        assert model.site(contact["site"]).id >= 0


def ref_name(name: str) -> str:
    if name == "torso":
        return "torso/base"
    side, part = name.split("_", 1)
    limb = "arm" if part.startswith(("shoulder", "elbow")) else "leg"
    return f"{side}-{limb}/{part.replace('_', '-')}"


def same_quat(a, b, atol=1e-9):
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < atol


@pytest.fixture(scope="module")
def reference() -> mujoco.MjModel:
    if not REFERENCE.exists():
        pytest.skip("reference MJCF not available")
    return mujoco.MjModel.from_xml_path(str(REFERENCE.resolve()))


def test_against_reference(model, reference):
    ref = reference
    for b in range(1, model.nbody):
        name = model.body(b).name
        rb = ref.body(ref_name(name)).id
        assert abs(model.body_mass[b] - ref.body_mass[rb]) <= 1e-9 * ref.body_mass[rb], name
        np.testing.assert_allclose(model.body_ipos[b], ref.body_ipos[rb], atol=1e-12, err_msg=name)
        np.testing.assert_allclose(model.body_inertia[b], ref.body_inertia[rb], rtol=1e-9)
        assert same_quat(model.body_iquat[b], ref.body_iquat[rb]), name
        if name != "torso":  # the reference base is 3 slides + ball at another height
            assert ref.body(ref.body_parentid[rb]).name == ref_name(
                model.body(model.body_parentid[b]).name
            )
            np.testing.assert_allclose(model.body_pos[b], ref.body_pos[rb], atol=1e-12)
            assert same_quat(model.body_quat[b], ref.body_quat[rb]), name
    for j in range(1, model.njnt):
        name = model.joint(j).name
        rj = ref.joint(ref_name(name)).id
        assert model.jnt_type[j] == ref.jnt_type[rj], name
        assert model.jnt_limited[j] == ref.jnt_limited[rj], name
        if ref.jnt_limited[rj]:
            np.testing.assert_allclose(model.jnt_range[j], ref.jnt_range[rj], atol=1e-12)
        assert model.jnt_stiffness[j] == ref.jnt_stiffness[rj], name
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            np.testing.assert_array_equal(model.jnt_axis[j], ref.jnt_axis[rj])
        d, rd = model.jnt_dofadr[j], ref.jnt_dofadr[rj]
        n = 3 if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL else 1
        for field in ("dof_damping", "dof_armature", "dof_frictionloss"):
            np.testing.assert_allclose(
                getattr(model, field)[d : d + n], getattr(ref, field)[rd : rd + n], rtol=1e-12,
                err_msg=f"{name} {field}",
            )  # fmt: skip
    for a in range(model.nu):
        ra = ref.actuator(ref_name(model.actuator(a).name)).id
        assert ref.actuator_trnid[ra, 0] == ref.joint(ref_name(model.joint(
            model.actuator_trnid[a, 0]).name)).id  # fmt: skip
        np.testing.assert_allclose(model.actuator_gear[a], ref.actuator_gear[ra], rtol=1e-12)
        np.testing.assert_allclose(model.actuator_ctrlrange[a], ref.actuator_ctrlrange[ra],
                                   rtol=1e-12)  # fmt: skip
    for e in range(model.neq):
        ours = model.eq(e)
        re_ = ref.eq(ref_name(model.body(ours.obj2id[0]).name)).id
        assert ref.body(ref.eq_obj1id[re_]).name == ref_name(model.body(ours.obj1id[0]).name)
        np.testing.assert_allclose(model.eq_data[e, :6], ref.eq_data[re_, :6], atol=1e-9)
