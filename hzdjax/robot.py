"""robot.yaml -> Robot: the sim model (the MJCF as MuJoCo/MJX load it) and the opt model
(springs and chosen joints locked, rods removed with their loops kept as rod-length
constraints, floating base as six Euclidean coordinates).

Opt-model choices (see assets/README.md):
  * base: a free joint becomes slide x, y, z + hinge z (yaw), y (pitch), x (roll) on the
    torso, so q and v are Euclidean (v = dq/dt) and collocation needs no quaternions;
    a planar base is kept as it is;
  * springs are welded at their rest angle, `locked` joints at their nominal-pose angle;
  * each loop rod (a body on a ball joint closing a `connect`) is removed: its mass is lumped
    half at each end (into the two bodies it joins, exact parallel-axis sums) and the loop
    becomes |p_ball - p_anchor| = L, one row per rod. The rod's spin about its own axis is
    physically meaningless and its mass is small (Digit: 0.35 kg per leg, 0.7 % of the
    robot), so this keeps the NLP small (Digit: nv 24, 6 loop rows) at a tiny modelling cost.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import yaml

from hzdjax import model as hm
from hzdjax.errors import RobotError
from hzdjax.model import spatial as sp
from hzdjax.model.tree import BALL, FREE, HINGE, SLIDE, Loop, Model

ASSETS = Path(__file__).resolve().parent.parent / "assets"
BASE_JOINTS = ("base_x", "base_y", "base_z", "base_yaw", "base_pitch", "base_roll")
_TOP_KEYS = {
    "name", "mjcf", "base", "torso_site", "nominal_keyframe", "springs", "locked", "loops",
    "contacts", "mirror", "limits", "friction",
}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Contact:
    """A foot: its site (in both models), contact type and support rectangle half-sizes."""

    side: str
    site: str
    type: str  # "flat" (6 rows) or "point" (3 rows; 2 for a planar robot)
    half_length: float = 0.0
    half_width: float = 0.0


@dataclasses.dataclass(frozen=True)
class Robot:
    """A robot: its sim and opt models and what gait optimisation needs to know of it.

    Opt-model arrays are in opt coordinates (nq_opt == nv_opt): ``q_lower`` / ``q_upper``
    joint limits (inf for the base), ``v_max`` speed limits, ``B`` (nv, nu) actuation matrix
    (joint-side torque u), ``u_max`` (nu,) joint torque limits, ``mirror`` (nv, nv) the
    relabelling matrix (q' = mirror @ q), ``q_nominal`` the nominal pose.
    """

    name: str
    path: Path
    mjcf_path: Path
    sim_mj: mujoco.MjModel
    sim: Model
    opt_mj: mujoco.MjModel
    opt: Model
    opt_xml: str
    base: str
    torso_site: str
    actuators: tuple[str, ...]  # actuated joint names, in sim actuator order
    gear: np.ndarray  # (nu,) motor gear ratios of the opt actuators (torque = gear * ctrl)
    u_max: np.ndarray  # (nu,) joint-side torque limits of the opt actuators
    B: np.ndarray  # (nv_opt, nu)
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    mirror: np.ndarray
    q_nominal: np.ndarray
    qpos_nominal_sim: np.ndarray
    contacts: dict
    friction: float
    sim_map: SimMap

    @property
    def nq(self) -> int:
        return self.opt.nq

    @property
    def nu(self) -> int:
        return len(self.actuators)

    def to_sim(self, q: jnp.ndarray, v: jnp.ndarray):
        """Opt coordinates -> sim (qpos, qvel), loops closed; jit/vmap-able."""
        return to_sim(self, q, v)


@dataclasses.dataclass(frozen=True)
class SimMap:
    """Static recipe of the opt -> sim map (indices and rod geometry)."""

    copy_opt: tuple[int, ...]  # opt q indices copied ...
    copy_sim: tuple[int, ...]  # ... to these sim qpos indices (and dofs, ``copy_simv``)
    copy_simv: tuple[int, ...]
    fixed_qpos: np.ndarray  # sim qpos values of locked joints / springs (rest of qpos)
    rods: tuple  # (ball qposadr, ball dofadr, rod body in sim, Loop in opt model, anchor2 rod)
    base_free: int  # sim qpos address of the free joint (-1 if planar)


# ---------------------------------------------------------------------------------------
# loading and validation


def resolve(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise RobotError(p, "robot", "file not found")
        return p
    if p.is_dir() and (p / "robot.yaml").is_file():
        return p / "robot.yaml"
    cand = ASSETS / str(name_or_path) / "robot.yaml"
    if cand.is_file():
        return cand
    known = sorted(d.name for d in ASSETS.iterdir() if (d / "robot.yaml").is_file())
    raise RobotError(
        name_or_path, "robot", f"unknown robot (known: {', '.join(known)}; or a robot.yaml path)"
    )


def _need(cfg: dict, key: str, path: Path, types, where: str = ""):
    field = f"{where}{key}"
    if key not in cfg:
        raise RobotError(path, field, "missing field")
    val = cfg[key]
    if not isinstance(val, types):
        tn = types.__name__ if isinstance(types, type) else "/".join(t.__name__ for t in types)
        raise RobotError(path, field, f"expected {tn}, got {val!r}")
    return val


def _list(cfg: dict, key: str, path: Path) -> list:
    """An optional list field (absent or empty: [])."""
    val = cfg.get(key) or []
    if not isinstance(val, list):
        raise RobotError(path, key, f"expected a list, got {val!r}")
    return val


def load_robot(name_or_path: str | Path) -> Robot:
    """Read robot.yaml (by asset name or path) and build the sim and opt models."""
    path = resolve(name_or_path)
    try:
        cfg = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise RobotError(path, "yaml", " ".join(str(e).split())) from None
    if not isinstance(cfg, dict):
        raise RobotError(path, "robot.yaml", "expected a mapping at the top level")
    unknown = set(cfg) - _TOP_KEYS
    if unknown:
        raise RobotError(path, sorted(unknown)[0], "unknown field")
    mjcf_path = path.parent / _need(cfg, "mjcf", path, str)
    if not mjcf_path.is_file():
        raise RobotError(path, "mjcf", f"file not found: {mjcf_path}")
    sim_mj = hm.load_mjmodel(mjcf_path)
    sim = hm.from_mjmodel(sim_mj, source=str(mjcf_path))
    names = _Names(sim_mj, path)
    base = _need(cfg, "base", path, str)
    if base not in ("free", "planar"):
        raise RobotError(path, "base", f"expected 'free' or 'planar', got {base!r}")
    _check_base(sim, base, path)
    torso_site = names.site(_need(cfg, "torso_site", path, str), "torso_site")
    springs = [names.joint(j, f"springs[{i}]") for i, j in enumerate(_list(cfg, "springs", path))]
    locked = [names.joint(j, f"locked[{i}]") for i, j in enumerate(_list(cfg, "locked", path))]
    loops = _parse_loops(_list(cfg, "loops", path), names, sim_mj, path)
    key = _need(cfg, "nominal_keyframe", path, str)
    kid = mujoco.mj_name2id(sim_mj, mujoco.mjtObj.mjOBJ_KEY, key)
    if kid < 0:
        raise RobotError(path, "nominal_keyframe", f"no keyframe named {key!r} in {mjcf_path}")
    qpos_nom = np.array(sim_mj.key_qpos[kid])
    contacts = _parse_contacts(cfg, names, path)
    friction = float(_need(cfg, "friction", path, (int, float)))
    if friction <= 0:
        raise RobotError(path, "friction", f"must be positive, got {friction}")

    opt_spec = _opt_spec(mjcf_path, sim_mj, base, springs, locked, loops, qpos_nom)
    opt_mj = opt_spec.compile()
    opt_loops = _opt_loops(sim_mj, opt_mj, loops)
    opt = hm.from_mjmodel(opt_mj, source=f"{mjcf_path} (opt model)", loops=opt_loops)
    actuators = _actuators(sim_mj, opt_mj, path)
    sim_map = _sim_map(sim_mj, opt_mj, opt, loops, opt_loops, qpos_nom, base)
    q_nom = _opt_from_sim_qpos(sim_mj, opt_mj, qpos_nom, base)
    mirror = _mirror(cfg, names, opt_mj, base, path)
    lo, hi, vmax = _limits(cfg, opt_mj, names, path)
    _base_limits(cfg, opt_mj, mirror, lo, hi, path)
    # the opt model's actuators (locked joints' motors dropped), in sim actuator order
    act_ids = [a for a in range(sim_mj.nu)
               if sim_mj.joint(int(sim_mj.actuator_trnid[a, 0])).name in actuators]  # fmt: skip
    gear = np.array([sim_mj.actuator_gear[a, 0] for a in act_ids])
    u_max = np.abs(gear) * np.abs(sim_mj.actuator_ctrlrange[act_ids, 1])
    u_max = np.where(sim_mj.actuator_ctrllimited[act_ids] > 0, u_max, np.inf)
    B = np.zeros((opt_mj.nv, len(actuators)))
    for i, jn in enumerate(actuators):
        B[opt_mj.jnt_dofadr[opt_mj.joint(jn).id], i] = 1.0
    robot = Robot(
        name=_need(cfg, "name", path, str),
        path=path,
        mjcf_path=mjcf_path,
        sim_mj=sim_mj,
        sim=sim,
        opt_mj=opt_mj,
        opt=opt,
        opt_xml=_precise_xml(opt_spec.to_xml(), opt_mj),
        base=base,
        torso_site=torso_site,
        actuators=actuators,
        gear=gear,
        u_max=u_max,
        B=B,
        q_lower=lo,
        q_upper=hi,
        v_max=vmax,
        mirror=mirror,
        q_nominal=q_nom,
        qpos_nominal_sim=qpos_nom,
        contacts=contacts,
        friction=friction,
        sim_map=sim_map,
    )
    # the nominal pose with its loops closed in the opt model (springs at rest)
    q_nom = np.asarray(project_loops(robot, jnp.asarray(q_nom, jnp.float64)))
    return dataclasses.replace(robot, q_nominal=q_nom)


class _Names:
    """Name checks against the sim MJCF, raising errors that name robot.yaml's field."""

    def __init__(self, m: mujoco.MjModel, path: Path):
        self.m, self.path = m, path

    def _get(self, objtype, name, field, kind):
        if not isinstance(name, str):
            raise RobotError(self.path, field, f"expected a {kind} name, got {name!r}")
        if mujoco.mj_name2id(self.m, objtype, name) < 0:
            raise RobotError(self.path, field, f"unknown {kind} {name!r} (not in the MJCF)")
        return name

    def joint(self, name, field):
        return self._get(mujoco.mjtObj.mjOBJ_JOINT, name, field, "joint")

    def site(self, name, field):
        return self._get(mujoco.mjtObj.mjOBJ_SITE, name, field, "site")

    def body(self, name, field):
        return self._get(mujoco.mjtObj.mjOBJ_BODY, name, field, "body")

    def equality(self, name, field):
        return self._get(mujoco.mjtObj.mjOBJ_EQUALITY, name, field, "equality")


def _check_base(sim: Model, base: str, path: Path) -> None:
    if base == "free":
        if not sim.jnt_type or sim.jnt_type[0] != FREE:
            raise RobotError(path, "base", "base 'free' needs a free joint as the first joint")
        return
    t = sim.jnt_type[:3]
    ax = np.asarray(sim.jnt_axis[:3])
    ok = t == (SLIDE, SLIDE, HINGE) and np.allclose(np.abs(ax), [[1, 0, 0], [0, 0, 1], [0, 1, 0]])
    if not ok:
        raise RobotError(
            path, "base", "base 'planar' needs slide x, slide z, hinge y as the first joints"
        )


def _parse_loops(items, names: _Names, m: mujoco.MjModel, path: Path):
    out = []
    for i, it in enumerate(items):
        where = f"loops[{i}]."
        if not isinstance(it, dict):
            raise RobotError(path, f"loops[{i}]", f"expected a mapping, got {it!r}")
        eq = names.equality(_need(it, "connect", path, str, where), where + "connect")
        rod = names.body(_need(it, "rod", path, str, where), where + "rod")
        e = m.equality(eq)
        if int(m.eq_obj2id[e.id]) != m.body(rod).id:
            raise RobotError(path, where + "rod", f"{rod!r} is not body2 of connect {eq!r}")
        b = m.body(rod)
        if b.jntnum[0] != 1 or m.jnt_type[b.jntadr[0]] != BALL:
            raise RobotError(path, where + "rod", f"rod {rod!r} must hang on one ball joint")
        if m.body_parentid[b.id] == m.eq_obj1id[e.id]:
            raise RobotError(path, where + "rod", f"rod {rod!r} closes no loop")
        out.append((eq, rod))
    return out


def _parse_contacts(cfg, names: _Names, path: Path) -> dict:
    raw = _need(cfg, "contacts", path, dict)
    out = {}
    for side in ("left", "right"):
        if side not in raw:
            raise RobotError(path, f"contacts.{side}", "missing field")
        c = raw[side]
        where = f"contacts.{side}."
        if not isinstance(c, dict):
            raise RobotError(path, f"contacts.{side}", f"expected a mapping, got {c!r}")
        site = names.site(_need(c, "site", path, str, where), where + "site")
        typ = _need(c, "type", path, str, where)
        if typ not in ("flat", "point"):
            raise RobotError(path, where + "type", f"expected 'flat' or 'point', got {typ!r}")
        hl = hw = 0.0
        if typ == "flat":
            hl = float(_need(c, "half_length", path, (int, float), where))
            hw = float(_need(c, "half_width", path, (int, float), where))
            if hl <= 0 or hw <= 0:
                raise RobotError(path, where + "half_length", "foot half-sizes must be positive")
        out[side] = Contact(side, site, typ, hl, hw)
    return out


# ---------------------------------------------------------------------------------------
# the opt model


def _opt_spec(mjcf_path, sim_mj, base, springs, locked, loops, qpos_nom) -> mujoco.MjSpec:
    """Edit the sim MJCF's spec into the opt model's (see the module docstring)."""
    spec = mujoco.MjSpec.from_file(str(mjcf_path))
    for k in list(spec.keys):  # keyframes do not fit the new qpos size
        spec.delete(k)
    _freeze_frames(spec, sim_mj)
    lock_val = {j: float(sim_mj.qpos_spring[sim_mj.joint(j).qposadr[0]]) for j in springs}
    lock_val |= {j: float(qpos_nom[sim_mj.joint(j).qposadr[0]]) for j in locked}
    for jn, val in lock_val.items():
        _weld_joint(spec, sim_mj, jn, val)
    rod_names = {rod for _, rod in loops}
    for eq, rod in loops:
        _lump_rod(spec, sim_mj, eq, rod)
    dead_geoms = set()
    for rod in rod_names:
        dead_geoms |= {g.name for g in spec.body(rod).geoms if g.name}
        spec.delete(spec.body(rod))
    for p in list(spec.pairs):
        if p.geomname1 in dead_geoms or p.geomname2 in dead_geoms:
            spec.delete(p)
    for e in list(spec.equalities):
        spec.delete(e)
    for a in list(spec.actuators):
        if a.target in lock_val:
            spec.delete(a)
    for s in list(spec.sensors):
        spec.delete(s)
    if base == "free":
        torso = spec.body(sim_mj.body(sim_mj.jnt_bodyid[0]).name)
        spec.delete(torso.joints[0])
        torso.pos = [0.0, 0.0, 0.0]
        torso.quat = [1.0, 0.0, 0.0, 0.0]
        axes = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (1, 0, 0)]
        # MuJoCo applies a body's joints in order: R = Rz(yaw) Ry(pitch) Rx(roll)
        for jn, ax in zip(BASE_JOINTS, axes, strict=True):
            t = (
                mujoco.mjtJoint.mjJNT_SLIDE
                if jn in BASE_JOINTS[:3]
                else mujoco.mjtJoint.mjJNT_HINGE
            )
            torso.add_joint(name=jn, type=t, axis=list(ax), limited=0)
    spec.modelname = f"{spec.modelname}_opt"
    return spec


def _precise_xml(xml: str, m: mujoco.MjModel) -> str:
    """MuJoCo's XML writer keeps 6 significant digits; rewrite every number the dynamics
    depend on (frames, inertials, joints, sites) from the compiled model at full precision."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    fmt = lambda a: " ".join(repr(float(x)) for x in np.atleast_1d(a))
    obj = mujoco.mjtObj
    for el in root.iter("body"):
        b = m.body(el.get("name"))
        el.set("pos", fmt(m.body_pos[b.id]))
        el.set("quat", fmt(m.body_quat[b.id]))
        for k in ("euler", "axisangle", "xyaxes", "zaxis"):
            el.attrib.pop(k, None)
        inert = el.find("inertial")
        if inert is not None:
            inert.attrib.clear()
            inert.set("pos", fmt(m.body_ipos[b.id]))
            inert.set("quat", fmt(m.body_iquat[b.id]))
            inert.set("mass", fmt(m.body_mass[b.id]))
            inert.set("diaginertia", fmt(m.body_inertia[b.id]))
        for j_el in el.findall("joint"):
            j = mujoco.mj_name2id(m, obj.mjOBJ_JOINT, j_el.get("name"))
            j_el.set("pos", fmt(m.jnt_pos[j]))
            j_el.set("axis", fmt(m.jnt_axis[j]))
            if m.jnt_limited[j]:
                j_el.set("range", fmt(m.jnt_range[j]))
            d = m.jnt_dofadr[j]
            for key, val in (("armature", m.dof_armature[d]), ("damping", m.dof_damping[d]),
                             ("stiffness", m.jnt_stiffness[j])):  # fmt: skip
                j_el.set(key, fmt(val))
        for s_el in el.findall("site"):
            sid = mujoco.mj_name2id(m, obj.mjOBJ_SITE, s_el.get("name"))
            if sid >= 0:
                s_el.set("pos", fmt(m.site_pos[sid]))
                s_el.set("quat", fmt(m.site_quat[sid]))
                for k in ("euler", "axisangle", "xyaxes", "zaxis"):
                    s_el.attrib.pop(k, None)
    return ET.tostring(root, encoding="unicode")


def _freeze_frames(spec: mujoco.MjSpec, m: mujoco.MjModel) -> None:
    """Give every body its compiled frame and inertial as plain pos/quat values."""
    for b in range(1, m.nbody):
        sb = spec.body(m.body(b).name)
        sb.pos = m.body_pos[b].tolist()
        sb.quat = m.body_quat[b].tolist()
        sb.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
        _set_inertial(sb, m.body_mass[b], m.body_ipos[b], m.body_iquat[b], m.body_inertia[b])


def _set_inertial(sb, mass, ipos, iquat, diag) -> None:
    sb.explicitinertial = True
    sb.mass = float(mass)
    sb.ipos = list(map(float, ipos))
    sb.iquat = list(map(float, iquat))
    sb.inertia = list(map(float, diag))
    sb.fullinertia = [np.nan] * 6
    sb.ialt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT


def _weld_joint(spec, m: mujoco.MjModel, jname: str, value: float) -> None:
    """Remove a hinge/slide, baking its displacement ``value`` into the body frame."""
    j = m.joint(jname)
    t = int(j.type[0])
    if t not in (HINGE, SLIDE):
        raise RobotError("robot.yaml", f"springs/locked: {jname!r}",
                         "only hinge/slide joints can be locked")  # fmt: skip
    b = int(j.bodyid[0])
    sb = spec.body(m.body(b).name)
    delta = value - float(m.qpos0[j.qposadr[0]])
    R = np.asarray(sp.quat_to_mat(jnp.asarray(sb.quat)))
    axis, jpos = np.array(j.axis), np.array(j.pos)
    if t == HINGE:
        q_loc = np.asarray(sp.axis_angle_quat(jnp.asarray(axis), jnp.asarray(delta)))
        R_loc = np.asarray(sp.quat_to_mat(jnp.asarray(q_loc)))
        sb.pos = (np.array(sb.pos) + R @ (jpos - R_loc @ jpos)).tolist()
        sb.quat = np.asarray(sp.quat_mul(jnp.asarray(sb.quat), jnp.asarray(q_loc))).tolist()
    else:
        sb.pos = (np.array(sb.pos) + R @ axis * delta).tolist()
    spec.delete(spec.joint(jname))


def _lump_rod(spec, m: mujoco.MjModel, eq: str, rod: str) -> None:
    """Half the rod's mass at its ball centre (on the rod's parent), half at the connect's
    anchor on body1 (point masses; parallel-axis sums)."""
    e, b = m.equality(eq), m.body(rod)
    half = 0.5 * float(b.mass[0])
    parent = int(m.body_parentid[b.id])
    ball_c = m.body_pos[b.id] + _rot(m.body_quat[b.id]) @ m.jnt_pos[b.jntadr[0]]
    _add_point_mass(spec.body(m.body(parent).name), half, ball_c)
    _add_point_mass(spec.body(m.body(int(e.obj1id[0])).name), half, np.array(m.eq_data[e.id, :3]))


def _rot(q) -> np.ndarray:
    return np.asarray(sp.quat_to_mat(jnp.asarray(np.asarray(q, float))))


def _add_point_mass(sb, mass: float, p: np.ndarray) -> None:
    m0, c0 = sb.mass, np.array(sb.ipos)
    R = _rot(sb.iquat)
    I0 = R @ np.diag(sb.inertia) @ R.T  # about c0, body frame
    mt = m0 + mass
    c = (m0 * c0 + mass * p) / mt

    def shift(mm, x):  # parallel axis: inertia of a point mass mm at x about c
        d = x - c
        return mm * (d @ d * np.eye(3) - np.outer(d, d))

    I = I0 + shift(m0, c0) + shift(mass, p)
    w, V = np.linalg.eigh(I)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, V.flatten())
    _set_inertial(sb, mt, c, quat, w)


def _opt_loops(sim_mj, opt_mj, loops) -> list[Loop]:
    out = []
    for eq, rod in loops:
        e, b = sim_mj.equality(eq), sim_mj.body(rod)
        parent = sim_mj.body(int(sim_mj.body_parentid[b.id])).name
        ball_c = sim_mj.body_pos[b.id] + _rot(sim_mj.body_quat[b.id]) @ sim_mj.jnt_pos[b.jntadr[0]]
        a2_rod = np.array(sim_mj.eq_data[e.id, 3:6]) - sim_mj.jnt_pos[b.jntadr[0]]
        out.append(
            Loop(
                name=eq,
                kind="distance",
                body1=opt_mj.body(parent).id,
                body2=opt_mj.body(sim_mj.body(int(e.obj1id[0])).name).id,
                anchor1=tuple(map(float, ball_c)),
                anchor2=tuple(map(float, sim_mj.eq_data[e.id, :3])),
                length=float(np.linalg.norm(a2_rod)),
            )
        )
    return out


def _actuators(sim_mj, opt_mj, path) -> tuple[str, ...]:
    out = []
    for a in range(sim_mj.nu):
        jn = sim_mj.joint(int(sim_mj.actuator_trnid[a, 0])).name
        out.append(jn)
    return tuple(j for j in out if mujoco.mj_name2id(opt_mj, mujoco.mjtObj.mjOBJ_JOINT, j) >= 0)


def _opt_from_sim_qpos(sim_mj, opt_mj, qpos, base) -> np.ndarray:
    """Opt coordinates of a sim configuration (joints copied; free base -> xyz + ypr)."""
    q = np.zeros(opt_mj.nq)
    for j in range(opt_mj.njnt):
        name = opt_mj.joint(j).name
        if base == "free" and name in BASE_JOINTS:
            continue
        q[opt_mj.jnt_qposadr[j]] = qpos[sim_mj.joint(name).qposadr[0]]
    if base == "free":
        q[:3] = qpos[:3]
        q[3:6] = quat_to_ypr(np.asarray(qpos[3:7]))
    return q


def quat_to_ypr(quat: np.ndarray) -> np.ndarray:
    """(yaw, pitch, roll) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    R = _rot(quat)
    yaw = np.arctan2(R[1, 0], R[0, 0])
    pitch = np.arcsin(-np.clip(R[2, 0], -1, 1))
    roll = np.arctan2(R[2, 1], R[2, 2])
    return np.array([yaw, pitch, roll])


def _mirror(cfg, names: _Names, opt_mj, base, path) -> np.ndarray:
    mir = _need(cfg, "mirror", path, dict)
    n = opt_mj.nv
    S = np.zeros((n, n))
    done = set()
    if base == "free":
        flip_y = bool(mir.get("base_sign_y", True))
        signs = [1, -1, 1, -1, 1, -1] if flip_y else [1] * 6  # x y z yaw pitch roll
        for i, s in enumerate(signs):
            S[i, i] = s
    else:
        for i in range(3):
            S[i, i] = 1
    done |= set(range(6 if base == "free" else 3))
    for i, pair in enumerate(_need(mir, "joints", path, list, "mirror.")):
        field = f"mirror.joints[{i}]"
        if not (isinstance(pair, list) and len(pair) == 3 and pair[2] in (1, -1)):
            raise RobotError(path, field, f"expected [left, right, 1 or -1], got {pair!r}")
        a, b = names.joint(pair[0], field), names.joint(pair[1], field)
        ia = mujoco.mj_name2id(opt_mj, mujoco.mjtObj.mjOBJ_JOINT, a)
        ib = mujoco.mj_name2id(opt_mj, mujoco.mjtObj.mjOBJ_JOINT, b)
        if ia < 0 and ib < 0:
            continue  # rods / springs / locked joints: not in the opt model
        if ia < 0 or ib < 0:
            raise RobotError(path, field, f"only one of {a!r}, {b!r} is in the opt model")
        da, db = opt_mj.jnt_dofadr[ia], opt_mj.jnt_dofadr[ib]
        S[db, da] = S[da, db] = pair[2]
        done |= {da, db}
    missing = [opt_mj.joint(opt_mj.dof_jntid[d]).name for d in range(n) if d not in done]
    if missing:
        raise RobotError(path, "mirror.joints", f"opt-model joints without a mirror: {missing}")
    return S


def _limits(cfg, opt_mj, names: _Names, path):
    n = opt_mj.nv
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    for j in range(opt_mj.njnt):
        if opt_mj.jnt_limited[j]:
            d = opt_mj.jnt_dofadr[j]
            lo[d], hi[d] = opt_mj.jnt_range[j]
    vmax = np.full(n, np.inf)
    lim = cfg.get("limits") or {}
    if not isinstance(lim, dict):
        raise RobotError(path, "limits", f"expected a mapping, got {lim!r}")
    unknown = set(lim) - {"velocity", "base"}
    if unknown:
        raise RobotError(path, f"limits.{sorted(unknown)[0]}", "unknown field")
    vel = lim.get("velocity") or {}
    if not isinstance(vel, dict):
        raise RobotError(path, "limits.velocity", f"expected a mapping, got {vel!r}")
    for jn, val in vel.items():
        field = f"limits.velocity.{jn}"
        names.joint(jn, field)
        if not isinstance(val, (int, float)) or val <= 0:
            raise RobotError(path, field, f"expected a positive speed (rad/s), got {val!r}")
        jid = mujoco.mj_name2id(opt_mj, mujoco.mjtObj.mjOBJ_JOINT, jn)
        if jid >= 0:
            vmax[opt_mj.jnt_dofadr[jid]] = float(val)
    return lo, hi, vmax


def _base_limits(cfg, opt_mj, mirror, lo, hi, path) -> None:
    """``limits.base``: bounds (rad) on the opt model's base orientation (``yaw``, ``pitch``,
    ``roll`` of a free base, ``pitch`` of a planar one): a number b for [-b, b] or a pair
    [lo, hi]. Coordinates the mirror flips need symmetric bounds (a periodic gait visits q
    and its mirror image). Written into ``lo`` / ``hi`` in place."""
    base = (cfg.get("limits") or {}).get("base")
    if base is None:
        return
    if not isinstance(base, dict):
        raise RobotError(path, "limits.base", f"expected a mapping, got {base!r}")
    for key, val in base.items():
        field = f"limits.base.{key}"
        jid = mujoco.mj_name2id(opt_mj, mujoco.mjtObj.mjOBJ_JOINT, f"base_{key}")
        if key not in ("yaw", "pitch", "roll") or jid < 0:
            have = [n[5:] for n in BASE_JOINTS[3:]
                    if mujoco.mj_name2id(opt_mj, mujoco.mjtObj.mjOBJ_JOINT, n) >= 0]  # fmt: skip
            raise RobotError(path, field, f"unknown base angle (this base has {have})")
        num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)
        if num(val) and val > 0:
            b = (-float(val), float(val))
        elif isinstance(val, list) and len(val) == 2 and all(map(num, val)) and val[0] < val[1]:
            b = (float(val[0]), float(val[1]))
        else:
            raise RobotError(path, field, f"expected a positive number or [lo, hi] with "
                             f"lo < hi (rad), got {val!r}")  # fmt: skip
        d = int(opt_mj.jnt_dofadr[jid])
        if mirror[d, d] < 0 and b[0] != -b[1]:
            raise RobotError(path, field, f"the mirror flips base {key}: its bounds must be "
                             f"symmetric, got {list(b)}")  # fmt: skip
        lo[d], hi[d] = b


# ---------------------------------------------------------------------------------------
# opt -> sim


def _sim_map(sim_mj, opt_mj, opt: Model, loops, opt_loops, qpos_nom, base) -> SimMap:
    copy_opt, copy_sim, copy_simv = [], [], []
    for j in range(opt_mj.njnt):
        name = opt_mj.joint(j).name
        if base == "free" and name in BASE_JOINTS:
            continue
        sj = sim_mj.joint(name)
        copy_opt.append(int(opt_mj.jnt_qposadr[j]))
        copy_sim.append(int(sj.qposadr[0]))
        copy_simv.append(int(sj.dofadr[0]))
    fixed = np.array(sim_mj.qpos0, dtype=float)
    for j in range(sim_mj.njnt):  # locked joints at their opt-model weld values
        name = sim_mj.joint(j).name
        if mujoco.mj_name2id(opt_mj, mujoco.mjtObj.mjOBJ_JOINT, name) < 0 and j > 0:
            a = sim_mj.jnt_qposadr[j]
            if sim_mj.jnt_type[j] in (HINGE, SLIDE):
                fixed[a] = sim_mj.qpos_spring[a] if sim_mj.jnt_stiffness[j] > 0 else qpos_nom[a]
    rods = []
    for (eq, rod), lp in zip(loops, opt_loops, strict=True):
        b = sim_mj.body(rod)
        ja = int(b.jntadr[0])
        a2 = np.array(sim_mj.eq_data[sim_mj.equality(eq).id, 3:6]) - sim_mj.jnt_pos[ja]
        rods.append(
            (int(sim_mj.jnt_qposadr[ja]), int(sim_mj.jnt_dofadr[ja]), tuple(sim_mj.body_quat[b.id]),
             lp, tuple(a2))
        )  # fmt: skip
    return SimMap(
        tuple(copy_opt), tuple(copy_sim), tuple(copy_simv), fixed, tuple(rods),
        0 if base == "free" else -1,
    )  # fmt: skip


def _quat_between(u: jnp.ndarray, w: jnp.ndarray) -> jnp.ndarray:
    """Shortest-arc unit quaternion rotating unit vector u onto unit vector w."""
    c = jnp.dot(u, w)
    axis = jnp.cross(u, w)
    q = jnp.concatenate([jnp.array([1.0 + c], u.dtype), axis])
    return q / jnp.linalg.norm(q)


def to_sim(robot: Robot, q: jnp.ndarray, v: jnp.ndarray):
    """(qpos, qvel) of the sim model for opt coordinates (q, v).

    Joints present in both models are copied; locked joints take their weld values with
    zero speed; a free base gets the torso's position, quaternion, world linear and local
    angular velocity; each rod's ball joint is set so that the rod points from its ball
    centre to its anchor (exact where the opt loop constraint holds), with the rod's spin
    and spin rate zero.
    """
    mp, opt = robot.sim_map, robot.opt.astype(q.dtype)
    qpos = jnp.asarray(mp.fixed_qpos, q.dtype)
    qvel = jnp.zeros(robot.sim_mj.nv, q.dtype)
    qpos = qpos.at[jnp.asarray(mp.copy_sim, int)].set(q[jnp.asarray(mp.copy_opt, int)])
    qvel = qvel.at[jnp.asarray(mp.copy_simv, int)].set(v[jnp.asarray(mp.copy_opt, int)])
    kin = hm.forward_kinematics(opt, q)
    if mp.base_free >= 0:
        torso = opt.jnt_body[opt.joint_id(BASE_JOINTS[0])]
        Jb = hm.point_jacobian(opt, kin, torso, kin.x_pos[torso])
        w_local = kin.x_mat[torso].T @ (Jb[3:] @ v)
        qpos = qpos.at[0:3].set(kin.x_pos[torso]).at[3:7].set(sp.mat_to_quat(kin.x_mat[torso]))
        qvel = qvel.at[0:3].set(Jb[:3] @ v).at[3:6].set(w_local)
    for qadr, dadr, rod_quat, lp, a2 in mp.rods:
        c = kin.x_pos[lp.body1] + kin.x_mat[lp.body1] @ jnp.asarray(lp.anchor1, q.dtype)
        t = kin.x_pos[lp.body2] + kin.x_mat[lp.body2] @ jnp.asarray(lp.anchor2, q.dtype)
        Jc = hm.point_jacobian(opt, kin, lp.body1, c)
        Jt = hm.point_jacobian(opt, kin, lp.body2, t)
        R0 = kin.x_mat[lp.body1] @ sp.quat_to_mat(jnp.asarray(rod_quat, q.dtype))  # rod at zero
        a2 = jnp.asarray(a2, q.dtype)
        d = t - c
        L = jnp.linalg.norm(d)
        u = a2 / jnp.linalg.norm(a2)
        q_ball = _quat_between(u, R0.T @ d / L)
        qpos = qpos.at[qadr : qadr + 4].set(q_ball)
        # rod angular velocity without spin: w = n x n_dot; ball qvel is relative, rod frame
        n, n_dot = d / L, (Jt[:3] @ v - Jc[:3] @ v) / L
        w_rel = jnp.cross(n, n_dot) - Jc[3:] @ v
        R_rod = R0 @ sp.quat_to_mat(q_ball)
        qvel = qvel.at[dadr : dadr + 3].set(R_rod.T @ w_rel)
    return qpos, qvel


def passive_dofs(robot: Robot) -> np.ndarray:
    """(nv,) mask of the opt model's unactuated joints other than the base (the joints the
    loop closures determine, e.g. Digit's tarsus and toe pitch/roll)."""
    mask = np.ones(robot.opt.nv, bool)
    mask[: 6 if robot.base == "free" else 3] = False
    mask[np.flatnonzero(robot.B.any(axis=1))] = False
    return mask


def project_loops(robot: Robot, q: jnp.ndarray, free: np.ndarray | None = None, iters: int = 30):
    """Close the opt model's loops by Gauss-Newton on the ``free`` dofs (default: the passive
    joints), the others held fixed; jit/vmap-able, returns q with residual ~ 1e-14."""
    import jax

    free = passive_dofs(robot) if free is None else np.asarray(free, bool)
    idx = jnp.asarray(np.flatnonzero(free))
    opt = robot.opt

    def step(_, q):
        ls = hm.loop_closures(opt, q)
        J = ls.jac[:, idx]
        dq = jnp.linalg.lstsq(J, ls.residual)[0]
        return q.at[idx].add(-dq)

    if not opt.loops:
        return q
    return jax.lax.fori_loop(0, iters, step, q)
