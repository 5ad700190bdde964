"""A library's gaits over two steps, as the viewers draw them.

The library stores one step (stance leg ``attrs["stance"]``, left by default). The second
step is its mirror image: the opt coordinates relabelled with the robot's mirror map
(``Robot.mirror``, robot.yaml ``mirror``), the base moved forward (and sideways) so that the
configuration is continuous at the impact, then mapped to the sim model by ``Robot.to_sim``
(loops closed). Body and site poses come from MuJoCo's ``mj_kinematics`` on the sim model.

Notation: N gaits, nn nodes per step, nf = 2 nn frames (step 1's nodes, then step 2's;
frames nn - 1 and nn are one configuration, before and after the impact), nb bodies, ns sites,
nu actuators, nc contact-wrench rows.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hzdjax.errors import HzdError

FEET = ("left", "right")
MIN_NORMAL_FORCE = 1e-6  # N: below this the CoP is undefined (NaN)
SELECTION_HELP = "all, flat indices and ranges like 0,3,5-8, or status=WORD[,WORD...]"


class Motion(NamedTuple):
    """One gait over two steps (world frame, the library's origin: stance foot at x = 0)."""

    index: int  # flat grid index (gNNNNN)
    frame: np.ndarray  # (nf,) phase-timeline frame: node k of step s -> s (nn - 1) + k
    time: np.ndarray  # (nf,) s since the first step's start
    xpos: np.ndarray  # (nf, nb, 3) body positions
    xquat: np.ndarray  # (nf, nb, 4) body orientations, MuJoCo's w x y z
    site_xpos: np.ndarray  # (nf, ns, 3)
    site_xmat: np.ndarray  # (nf, ns, 3, 3)
    com: np.ndarray  # (nf, 3) centre of mass
    torque: np.ndarray  # (nf, nu) joint-side torques (Nm), actuator order
    wrench: np.ndarray  # (nf, 2, nc) per foot (left, right): world frame at the foot site
    force: np.ndarray  # (nf, 2, 3) per foot: the wrench's force, world frame (N)
    stance: np.ndarray  # (nf,) stance foot: 0 left, 1 right
    cop: np.ndarray  # (nf, 2) CoP in the stance foot site's frame (m); NaN for point feet


def load_library(folder):
    """The :class:`~hzdjax.library.GaitLibrary` of a sweep folder (errors name the path)."""
    from hzdjax.library import GaitLibrary

    d = Path(folder)
    if not d.is_dir():
        raise HzdError(d, "view", "not a folder" if d.exists() else "folder not found")
    return GaitLibrary.load(d)


def library_robot(lib):
    """The robot of a library (its stored config's ``robot``)."""
    import yaml

    import hzdjax

    return hzdjax.load_robot(yaml.safe_load(lib.attrs["config"])["robot"])


def select_gaits(lib, selection=None) -> np.ndarray:
    """Flat indices of ``selection``: None or ``"all"`` (every gait), a list of indices, or a
    string ``"0,3,5-8"`` (indices, inclusive ranges) or ``"status=converged[,acceptable]"``."""
    n = len(lib)
    if selection is None or (isinstance(selection, str) and selection.strip() == "all"):
        return np.arange(n)
    if not isinstance(selection, str):
        return _check_indices(np.asarray(selection, int).ravel(), n, repr(selection))
    s = selection.replace(" ", "")
    if s.startswith("status="):
        from hzdjax.solver.results import Status

        words = s[len("status=") :].split(",")
        known = [st.word for st in Status]
        bad = [w for w in words if w not in known]
        if bad:
            raise _bad(selection, f"unknown status {bad[0]!r} (statuses: {', '.join(known)})")
        idx = np.flatnonzero(np.isin(lib.table["status"], words))
        if not len(idx):
            raise _bad(selection, f"no gait of {lib.path} has that status")
        return idx
    if not re.fullmatch(r"\d+(-\d+)?(,\d+(-\d+)?)*", s):
        raise _bad(selection, f"not a selection ({SELECTION_HELP})")
    out = []
    for part in s.split(","):
        a, _, b = part.partition("-")
        lo, hi = int(a), int(b or a)
        if hi < lo:
            raise _bad(selection, f"range {part} is empty")
        out.extend(range(lo, hi + 1))
    return _check_indices(np.array(sorted(set(out))), n, repr(selection))


def _check_indices(idx, n, text) -> np.ndarray:
    if not len(idx):
        raise HzdError("command line", "--gaits", f"{text}: no gait selected")
    if idx.min() < 0 or idx.max() >= n:
        raise HzdError("command line", "--gaits", f"{text}: gait indices are 0 .. {n - 1}")
    return idx


def _bad(selection, why) -> HzdError:
    return HzdError("command line", "--gaits", f"{selection!r}: {why}")


def two_steps(robot, lib, idx) -> list[Motion]:
    """The gaits ``idx`` over two steps; gaits with non-finite trajectories are left out."""
    raw = _read(lib.path, idx)
    ok = np.array([all(np.isfinite(v[i]).all() for v in raw.values()) for i in range(len(idx))])
    raw, idx = {k: v[ok] for k, v in raw.items()}, np.asarray(idx)[ok]
    if not len(idx):
        return []
    N, nn = raw["qpos"].shape[:2]
    qpos = np.concatenate([raw["qpos"], _mirrored_qpos(robot, raw["q"], raw["v"])], axis=1)
    kin = _kinematics(robot.sim_mj, qpos.reshape(N * 2 * nn, -1))
    per_gait = {k: v.reshape(N, 2 * nn, *v.shape[1:]) for k, v in kin.items()}
    Mu = robot.B.T @ robot.mirror @ robot.B  # actuated-joint relabelling (signed permutation)
    per_gait["torque"] = np.concatenate([raw["u"], raw["u"] @ Mu.T], axis=1)
    first = FEET.index(lib.attrs.get("stance", "left"))
    stance = np.repeat([first, 1 - first], nn)
    per_gait["wrench"], per_gait["force"] = _two_step_wrench(robot, raw["wrench"], first)
    per_gait["time"] = np.concatenate([raw["time"], raw["time"][:, -1:] + raw["time"]], axis=1)
    sites = [robot.sim_mj.site(robot.contacts[f].site).id for f in FEET]
    flat = robot.contacts[FEET[first]].type == "flat"
    per_gait["cop"] = _cop(per_gait["wrench"], stance, per_gait["site_xmat"], sites, flat)
    frame = np.concatenate([np.arange(nn), nn - 1 + np.arange(nn)])
    return [
        Motion(index=int(g), frame=frame, stance=stance, **{k: v[i] for k, v in per_gait.items()})
        for i, g in enumerate(idx)
    ]


def wrench_components(robot, lib) -> tuple[str, ...]:
    """Names of the stored contact-wrench rows (fx fz for a planar point foot, ...)."""
    from hzdjax.library import COMPONENTS

    first = FEET.index(lib.attrs.get("stance", "left"))
    return tuple(COMPONENTS[r] for r in _contact_rows(robot, first))


def _contact_rows(robot, first) -> np.ndarray:
    from hzdjax.hybrid.contact import contact_rows

    return contact_rows(robot, robot.contacts[FEET[first]])


def _read(path: Path, idx) -> dict:
    """Stacked (N, nn, ...) arrays of the gaits ``idx`` from library.h5."""
    import h5py

    keys = {
        "time": "time",
        "qpos": "qpos",
        "q": "opt/q",
        "v": "opt/v",
        "u": "opt/u",
        "wrench": "contact_wrench",
    }
    with h5py.File(path, "r") as f:
        gs = [f["gaits"][f"g{i:05d}"] for i in idx]
        return {k: np.stack([np.asarray(g[h5], float) for g in gs]) for k, h5 in keys.items()}


def _mirrored_qpos(robot, q, v) -> np.ndarray:
    """(N, nn, nq_sim) sim qpos of the mirrored step: q' = mirror q, the base translation
    shifted by q(T) - q'(0) (x, and y for a free base; the step length for a periodic gait)."""
    from hzdjax.library import _to_sim_batch

    N, nn, n = q.shape
    q2, v2 = q @ robot.mirror.T, v @ robot.mirror.T
    tr = [0, 1] if robot.base == "free" else [0]  # opt base: x y z yaw pitch roll / x z pitch
    q2[:, :, tr] += (q[:, -1, tr] - q2[:, 0, tr])[:, None]
    qpos, _ = _to_sim_batch(robot, q2.reshape(N * nn, n), v2.reshape(N * nn, n))
    return qpos.reshape(N, nn, -1)


def _kinematics(m, qpos) -> dict:
    """Body and site poses and the centre of mass of (rows, nq) sim configurations."""
    import mujoco

    d = mujoco.MjData(m)
    rows = len(qpos)
    out = {
        "xpos": np.empty((rows, m.nbody, 3)),
        "xquat": np.empty((rows, m.nbody, 4)),
        "site_xpos": np.empty((rows, m.nsite, 3)),
        "site_xmat": np.empty((rows, m.nsite, 3, 3)),
        "com": np.empty((rows, 3)),
    }
    for r in range(rows):
        d.qpos[:] = qpos[r]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        out["xpos"][r], out["xquat"][r] = d.xpos, d.xquat
        out["site_xpos"][r], out["site_xmat"][r] = d.site_xpos, d.site_xmat.reshape(-1, 3, 3)
        out["com"][r] = d.subtree_com[0]
    return out


def _two_step_wrench(robot, w, first):
    """(N, nf, 2, nc) wrench and (N, nf, 2, 3) force per foot: the stored stance wrench on
    the first stance foot, then mirrored on the other; zero on the swing foot. Under the
    mirror y -> sy y a force maps as (1, sy, 1), a moment (an axial vector) as (sy, 1, sy)."""
    N, nn, nc = w.shape
    rows = _contact_rows(robot, first)
    sy = robot.mirror[1, 1] if robot.base == "free" else 1.0
    signs = np.array([1.0, sy, 1.0, sy, 1.0, sy])[rows]
    wrench = np.zeros((N, 2 * nn, 2, nc))
    wrench[:, :nn, first] = w
    wrench[:, nn:, 1 - first] = w * signs
    force = np.zeros((N, 2 * nn, 2, 3))
    for j, r in enumerate(rows):
        if r < 3:  # rows 0..2 of [f; tau]
            force[..., r] = wrench[..., j]
    return wrench, force


def _cop(wrench, stance, site_xmat, sites, flat) -> np.ndarray:
    """(N, nf, 2) centre of pressure of a flat stance foot in its site frame: on the
    horizontal plane through the site p, c = p + (-tau_y, tau_x, 0) / f_z (wrench [f; tau]
    at p); NaN for point feet and where f_z vanishes."""
    N, nf = wrench.shape[:2]
    if not flat:
        return np.full((N, nf, 2), np.nan)
    k = np.arange(nf)
    w = wrench[:, k, stance]  # (N, nf, 6)
    fz = np.where(w[..., 2] > MIN_NORMAL_FORCE, w[..., 2], np.nan)
    d = np.stack([-w[..., 4] / fz, w[..., 3] / fz, np.zeros_like(fz)], axis=-1)  # c - p, world
    R = site_xmat[:, k, np.asarray(sites)[stance]]  # (N, nf, 3, 3)
    return np.einsum("nkji,nkj->nki", R, d)[..., :2]  # R^T (c - p)
