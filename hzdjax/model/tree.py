"""MJCF -> kinematic tree: the static structure and constants hzdjax's JAX dynamics use.

The tree is read from MuJoCo's *compiled* model (``mujoco.MjModel``), so every convention
(body frames, inertial frames, joint anchors, qpos0, armature, connect anchors) is MuJoCo's
own. Static structure (parents, joint types, addresses, ancestry masks) is stored as tuples /
numpy arrays in the pytree's metadata; everything one may differentiate or perturb (masses,
inertias, frames, gravity) is a pytree leaf.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import jax
import mujoco
import numpy as np

from hzdjax.errors import ModelError

FREE, BALL, SLIDE, HINGE = 0, 1, 2, 3
JOINT_NQ = {FREE: 7, BALL: 4, SLIDE: 1, HINGE: 1}
JOINT_NV = {FREE: 6, BALL: 3, SLIDE: 1, HINGE: 1}
JOINT_NAMES = {FREE: "free", BALL: "ball", SLIDE: "slide", HINGE: "hinge"}


class Loop(NamedTuple):
    """A loop closure between a point on body1 and a point on body2 (body frames).

    kind "connect": residual p1 - p2 (3 rows, MuJoCo's connect equality);
    kind "distance": residual |p1 - p2| - length (1 row, a rod of that length).
    """

    name: str
    kind: str
    body1: int
    body2: int
    anchor1: tuple[float, float, float]
    anchor2: tuple[float, float, float]
    length: float


@dataclasses.dataclass(frozen=True)
class Model:
    """Kinematic tree and inertial constants, MuJoCo conventions (qpos / qvel layouts).

    Leaves (jax arrays or numpy, float): body_pos (nbody, 3) and body_quat (nbody, 4) frame of
    each body in its parent; body_ipos / body_iquat inertial frame in the body frame;
    body_mass (nbody,); body_inertia (nbody, 3) principal inertia; jnt_pos / jnt_axis (njnt, 3)
    anchor and axis in the body frame; qpos0 (nq,); qpos_spring (nq,); jnt_stiffness (njnt,);
    dof_armature / dof_damping (nv,); site_pos (nsite, 3) / site_quat (nsite, 4); gravity (3,).
    """

    body_pos: np.ndarray
    body_quat: np.ndarray
    body_ipos: np.ndarray
    body_iquat: np.ndarray
    body_mass: np.ndarray
    body_inertia: np.ndarray
    jnt_pos: np.ndarray
    jnt_axis: np.ndarray
    jnt_stiffness: np.ndarray
    qpos0: np.ndarray
    qpos_spring: np.ndarray
    dof_armature: np.ndarray
    dof_damping: np.ndarray
    site_pos: np.ndarray
    site_quat: np.ndarray
    gravity: np.ndarray
    # static structure
    nq: int = dataclasses.field(metadata={"static": True})
    nv: int = dataclasses.field(metadata={"static": True})
    nbody: int = dataclasses.field(metadata={"static": True})
    body_parent: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    body_jnts: tuple[tuple[int, ...], ...] = dataclasses.field(metadata={"static": True})
    jnt_type: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    jnt_qposadr: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    jnt_dofadr: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    jnt_body: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    dof_body: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    dof_parent: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    dof_jnt: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    site_body: tuple[int, ...] = dataclasses.field(metadata={"static": True})
    loops: tuple[Loop, ...] = dataclasses.field(metadata={"static": True})
    body_names: tuple[str, ...] = dataclasses.field(metadata={"static": True})
    jnt_names: tuple[str, ...] = dataclasses.field(metadata={"static": True})
    site_names: tuple[str, ...] = dataclasses.field(metadata={"static": True})
    source: str = dataclasses.field(default="<mjcf>", metadata={"static": True})

    # ---- names -> indices -------------------------------------------------------------
    def body_id(self, name: str) -> int:
        return _lookup(self.body_names, name, "body", self.source)

    def joint_id(self, name: str) -> int:
        return _lookup(self.jnt_names, name, "joint", self.source)

    def site_id(self, name: str) -> int:
        return _lookup(self.site_names, name, "site", self.source)

    @property
    def njnt(self) -> int:
        return len(self.jnt_type)

    @property
    def total_mass(self) -> float:
        return float(np.sum(np.asarray(self.body_mass)))

    def astype(self, dtype) -> Model:
        """The same model with every float leaf cast to ``dtype`` (float32 or float64)."""
        leaves = {
            f.name: jax.numpy.asarray(getattr(self, f.name), dtype)
            for f in dataclasses.fields(self)
            if not f.metadata.get("static")
        }
        return dataclasses.replace(self, **leaves)

    # ---- static masks (numpy, built on demand, cached) --------------------------------
    @property
    def masks(self) -> TreeMasks:
        rot_group = tuple(
            j
            if self.jnt_type[j] == BALL
            or (self.jnt_type[j] == FREE and d - self.jnt_dofadr[j] >= 3)
            else -1
            for d, j in enumerate(self.dof_jnt)
        )
        return _masks(self.body_parent, self.dof_body, self.dof_parent, rot_group)


class TreeMasks(NamedTuple):
    """Ancestry masks of the tree (numpy, static).

    subtree[b, c] = 1 if body c is in the subtree of b (c == b included);
    body_dof[b, d] = 1 if dof d moves body b (d belongs to b or one of its ancestors);
    dof_anc[d, e] = 1 if dof e is d or an ancestor of d along the dof chain;
    dof_frame[d, e] = 1 if dof e moves the frame dof d's axis rides on: strict ancestors,
    less the other rotational dofs of d's own ball (or free) joint, as in MuJoCo's mj_comVel.
    """

    subtree: np.ndarray
    body_dof: np.ndarray
    dof_anc: np.ndarray
    dof_frame: np.ndarray


_MASK_CACHE: dict = {}


def _masks(body_parent, dof_body, dof_parent, rot_group) -> TreeMasks:
    key = (body_parent, dof_body, dof_parent, rot_group)
    if key in _MASK_CACHE:
        return _MASK_CACHE[key]
    nbody, nv = len(body_parent), len(dof_body)
    subtree = np.zeros((nbody, nbody))
    for c in range(nbody):
        b = c
        while b >= 0:
            subtree[b, c] = 1.0
            b = body_parent[b] if b > 0 else -1
    dof_anc = np.zeros((nv, nv))
    for d in range(nv):
        e = d
        while e >= 0:
            dof_anc[d, e] = 1.0
            e = dof_parent[e]
    body_dof = np.zeros((nbody, nv))
    for d in range(nv):
        body_dof[:, d] = subtree[dof_body[d], :]
    g = np.asarray(rot_group)
    same_group = (g[:, None] == g[None, :]) & (g[:, None] >= 0)
    out = TreeMasks(subtree, body_dof, dof_anc, np.where(same_group, 0.0, dof_anc - np.eye(nv)))
    _MASK_CACHE[key] = out
    return out


jax.tree_util.register_dataclass(
    Model,
    data_fields=[f.name for f in dataclasses.fields(Model) if not f.metadata.get("static")],
    meta_fields=[f.name for f in dataclasses.fields(Model) if f.metadata.get("static")],
)


def _lookup(names: tuple[str, ...], name: str, kind: str, source: str) -> int:
    try:
        return names.index(name)
    except ValueError:
        raise ModelError(source, kind, f"no {kind} named {name!r}") from None


def load_mjmodel(path: str | Path) -> mujoco.MjModel:
    """Compile an MJCF file with MuJoCo; a parse error names the file and MuJoCo's reason."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(path, "mjcf", "file not found")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:  # MuJoCo's XML errors are ValueErrors with the element and line
        msg = " ".join(str(e).split())
        raise ModelError(path, "mjcf", msg) from None


def from_mjcf(path: str | Path) -> Model:
    """Build a :class:`Model` from an MJCF file."""
    return from_mjmodel(load_mjmodel(path), source=str(path))


def from_mjmodel(m: mujoco.MjModel, source: str = "<mjmodel>", loops=None) -> Model:
    """Build a :class:`Model` from a compiled MuJoCo model.

    ``loops``: loop closures to use instead of the model's ``connect`` equalities.
    """
    _check_supported(m, source)
    names = lambda objtype, n: tuple(mujoco.mj_id2name(m, objtype, i) or "" for i in range(n))
    body_jnts = tuple(
        tuple(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])) for b in range(m.nbody)
    )
    body_names = names(mujoco.mjtObj.mjOBJ_BODY, m.nbody)
    if loops is None:
        loops = _connect_loops(m, body_names)
    f64 = lambda a: np.array(a, dtype=np.float64)
    return Model(
        body_pos=f64(m.body_pos),
        body_quat=f64(m.body_quat),
        body_ipos=f64(m.body_ipos),
        body_iquat=f64(m.body_iquat),
        body_mass=f64(m.body_mass),
        body_inertia=f64(m.body_inertia),
        jnt_pos=f64(m.jnt_pos),
        jnt_axis=f64(m.jnt_axis),
        jnt_stiffness=f64(m.jnt_stiffness),
        qpos0=f64(m.qpos0),
        qpos_spring=f64(m.qpos_spring),
        dof_armature=f64(m.dof_armature),
        dof_damping=f64(m.dof_damping),
        site_pos=f64(m.site_pos).reshape(m.nsite, 3),
        site_quat=f64(m.site_quat).reshape(m.nsite, 4),
        gravity=f64(m.opt.gravity),
        nq=int(m.nq),
        nv=int(m.nv),
        nbody=int(m.nbody),
        body_parent=tuple(int(p) for p in m.body_parentid),
        body_jnts=body_jnts,
        jnt_type=tuple(int(t) for t in m.jnt_type),
        jnt_qposadr=tuple(int(a) for a in m.jnt_qposadr),
        jnt_dofadr=tuple(int(a) for a in m.jnt_dofadr),
        jnt_body=tuple(int(b) for b in m.jnt_bodyid),
        dof_body=tuple(int(b) for b in m.dof_bodyid),
        dof_parent=tuple(int(p) for p in m.dof_parentid),
        dof_jnt=tuple(int(j) for j in m.dof_jntid),
        site_body=tuple(int(b) for b in m.site_bodyid),
        loops=tuple(loops),
        body_names=body_names,
        jnt_names=names(mujoco.mjtObj.mjOBJ_JOINT, m.njnt),
        site_names=names(mujoco.mjtObj.mjOBJ_SITE, m.nsite),
        source=source,
    )


def _connect_loops(m: mujoco.MjModel, body_names) -> list[Loop]:
    loops = []
    for i in range(m.neq):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, i) or f"equality {i}"
        b1, b2 = int(m.eq_obj1id[i]), int(m.eq_obj2id[i])
        d = m.eq_data[i]
        loops.append(
            Loop(name, "connect", b1, b2, tuple(map(float, d[0:3])), tuple(map(float, d[3:6])), 0.0)
        )
    return loops


def _check_supported(m: mujoco.MjModel, source: str) -> None:
    """Reject MJCF features the JAX dynamics do not model, naming element and problem."""
    name = lambda t, i: mujoco.mj_id2name(m, t, i) or f"#{i}"
    for i in range(m.neq):
        if m.eq_type[i] != mujoco.mjtEq.mjEQ_CONNECT:
            kind = mujoco.mjtEq(m.eq_type[i]).name.removeprefix("mjEQ_").lower()
            raise ModelError(
                source,
                f"equality {name(mujoco.mjtObj.mjOBJ_EQUALITY, i)!r}",
                f"unsupported equality type {kind!r} (hzdjax models 'connect' loop closures only)",
            )
        if m.eq_objtype[i] != mujoco.mjtObj.mjOBJ_BODY:
            raise ModelError(
                source,
                f"equality {name(mujoco.mjtObj.mjOBJ_EQUALITY, i)!r}",
                "connect must name body1/body2 (site-based connects are not supported)",
            )
    for b in range(m.nbody):
        if m.body_mocapid[b] >= 0:
            raise ModelError(
                source,
                f"body {name(mujoco.mjtObj.mjOBJ_BODY, b)!r}",
                "mocap bodies are unsupported",
            )
    for j in range(m.njnt):
        if m.jnt_type[j] == FREE and m.jnt_bodyid[j] != 0 and m.body_parentid[m.jnt_bodyid[j]] != 0:
            raise ModelError(
                source,
                f"joint {name(mujoco.mjtObj.mjOBJ_JOINT, j)!r}",
                "free joint not at top level",
            )
    if m.ntendon:
        tendon = f"tendon {name(mujoco.mjtObj.mjOBJ_TENDON, 0)!r}"
        raise ModelError(source, tendon, "tendons are unsupported by hzdjax's dynamics")
    for a in range(m.nu):
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            raise ModelError(
                source,
                f"actuator {name(mujoco.mjtObj.mjOBJ_ACTUATOR, a)!r}",
                "only joint-transmission actuators (motor on a joint) are supported",
            )
