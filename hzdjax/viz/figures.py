"""Report figures of a library's gaits (matplotlib, Agg canvas: no display needed).

Per gait, into the library folder: ``gait_gNNNNN_snapshots.png`` (side view x-z of the robot
at evenly spaced nodes of one step: the sim model's geoms and body tree, foot sites, centre of
mass, stance force at the CoP, ground line), ``gait_gNNNNN_torques.png`` (joint-side torque
of every actuated joint over two steps, with its limits) and ``gait_gNNNNN_contact.png``
(per-foot contact forces, moments and CoP for flat feet, friction use). The grid heatmaps
are the sweep's and validation's own (``hzdjax.library.write_heatmaps``,
``hzdjax.sim.validate.write_heatmaps``).
"""

from __future__ import annotations

import io
from pathlib import Path

import mujoco
import numpy as np
import yaml

from hzdjax.viz import motion as mo

SNAPSHOTS = 6  # nodes drawn of the step, first and last included
LIMIT = 4  # gaits drawn by default (evenly spread over the converged ones)
GRF_LENGTH = 0.4  # arrow length, in robot heights, of a force equal to the robot's weight
SIDE_COLORS = {"left": "#1f5fbf", "right": "#c8352b", "": "#404040"}
_G = mujoco.mjtGeom


def write_figures(lib_dir, gaits=None, limit: int = LIMIT) -> list[Path]:
    """The three figures of each of ``gaits`` (a selection, see
    :func:`hzdjax.viz.motion.select_gaits`; default: ``limit`` converged gaits spread over the
    grid), at most ``limit`` gaits; returns the paths written."""
    lib = mo.load_library(lib_dir)
    if gaits is None:
        conv = np.flatnonzero(lib.table["status"] == "converged")
        pick = np.linspace(0, len(conv) - 1, min(limit, len(conv))).round().astype(int)
        idx = conv[np.unique(pick)]
    else:
        idx = mo.select_gaits(lib, gaits)[:limit]
    robot = mo.library_robot(lib)
    paths = []
    for m in mo.two_steps(robot, lib, idx):
        paths += gait_figures(robot, lib, m, Path(lib_dir))
    return paths


def gait_figures(robot, lib, m: mo.Motion, folder: Path) -> list[Path]:
    """Snapshots, torques and contact figures of one gait's :class:`Motion`."""
    stem = f"gait_g{m.index:05d}"
    title = _title(lib, m.index)
    return [
        _save(snapshots(robot, m, title), folder / f"{stem}_snapshots.png"),
        _save(torques(robot, m, title), folder / f"{stem}_torques.png"),
        _save(contact(robot, lib, m, title), folder / f"{stem}_contact.png"),
    ]


def _title(lib, i: int) -> str:
    r = lib.table[i]
    axes = ", ".join(f"{k} {r[k]:g}" for k in lib.axes)
    return f"g{i:05d}: {axes}; {r['status']}, cost {r['cost']:.4g}, T {r['T']:.3g} s"


def _figure(**kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    from hzdjax.sweep.runner import write_atomic

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_atomic(path, lambda f: f.write(buf.getvalue()))
    return path


def _phase(m: mo.Motion) -> np.ndarray:
    return m.frame / (len(m.frame) // 2 - 1)


# ---- snapshots --------------------------------------------------------------------------


def snapshots(robot, m: mo.Motion, title: str, n: int = SNAPSHOTS):
    """Side view (x-z) of the first step at ``n`` evenly spaced nodes, one panel each."""
    nn = len(m.frame) // 2
    ks = np.unique(np.linspace(0, nn - 1, n).round().astype(int))
    sim = robot.sim_mj
    shapes = [_shapes(sim, m.xpos[k], m.xquat[k]) for k in ks]
    pts = np.concatenate([p for sh in shapes for _, p, _ in sh])
    height = float(pts[:, 1].max()) + 0.05
    width = (
        max(max(np.ptp(np.concatenate([p for _, p, _ in sh])[:, 0]) for sh in shapes), 0.5 * height)
        + 0.2
    )
    fig = _figure(figsize=(2.0 * len(ks) + 0.6, 2.0 * (height + 0.05) / width + 0.9))
    axs = fig.subplots(1, len(ks), sharey=True, squeeze=False)[0]
    mg = robot.sim.total_mass * float(np.linalg.norm(sim.opt.gravity))
    tau = _phase(m)
    for ax, k, sh in zip(axs, ks, shapes, strict=True):
        _draw(ax, sh)
        _draw_extras(ax, robot, m, k, GRF_LENGTH * height / mg)
        cx = float(m.com[k, 0])
        ax.set_xlim(cx - width / 2, cx + width / 2)
        ax.set_ylim(-0.05, height)
        ax.set_aspect("equal")
        ax.axhspan(-0.05, 0.0, color="#d9d9d9", zorder=0)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"tau {tau[k]:.2f} (t {m.time[k]:.2f} s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x (m)", fontsize=7)
    axs[0].set_ylabel("z (m)", fontsize=7)
    fig.suptitle(f"{title}\none step, side view; left blue, right red; x CoM", fontsize=8)
    fig.tight_layout()
    return fig


def _side(name: str) -> str:
    return next((s for s in ("left", "right") if s in name), "")


def _shapes(m, xpos, xquat) -> list:
    """(kind, (k, 2) x-z points, colour) of the geoms (capsules and cylinders: their axes;
    boxes and meshes' bounding boxes: their outline; spheres and ellipsoids: their centre)
    and of the body tree ("tree": parent to child body origins)."""
    R = np.empty((m.nbody, 9))
    for b in range(m.nbody):
        mujoco.mju_quat2Mat(R[b], xquat[b])
    R = R.reshape(-1, 3, 3)
    out = []
    for b in range(2, m.nbody):  # from the root body's children on
        if m.body_parentid[b] > 0:
            out.append(("tree", xpos[[m.body_parentid[b], b]][:, [0, 2]], "#9a9a9a"))
    for g in range(m.ngeom):
        b, t = int(m.geom_bodyid[g]), int(m.geom_type[g])
        if b == 0:
            continue
        Rg = np.empty(9)
        mujoco.mju_quat2Mat(Rg, m.geom_quat[g])
        Rw = R[b] @ Rg.reshape(3, 3)
        c = xpos[b] + R[b] @ m.geom_pos[g]
        size, color = m.geom_size[g], SIDE_COLORS[_side(m.body(b).name)]
        if t in (_G.mjGEOM_CAPSULE, _G.mjGEOM_CYLINDER):
            ends = c + np.outer([-1, 1], Rw[:, 2] * size[1])
            out.append(("rod", ends[:, [0, 2]], color))
        elif t in (_G.mjGEOM_BOX, _G.mjGEOM_MESH):
            half = size if t == _G.mjGEOM_BOX else m.geom_aabb[g, 3:]
            off = np.zeros(3) if t == _G.mjGEOM_BOX else m.geom_aabb[g, :3]
            corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * half + off
            out.append(("box", _hull((c + corners @ Rw.T)[:, [0, 2]]), color))
        elif t in (_G.mjGEOM_SPHERE, _G.mjGEOM_ELLIPSOID):
            out.append(("dot", c[None, [0, 2]], color))
    return out


def _draw(ax, shapes) -> None:
    from matplotlib.patches import Polygon

    for kind, p, color in shapes:
        if kind == "tree":
            ax.plot(*p.T, color=color, lw=0.6, zorder=2)
        elif kind == "rod":
            ax.plot(*p.T, color=color, lw=2.5, solid_capstyle="round", zorder=3)
        elif kind == "box":
            ax.add_patch(Polygon(p, closed=True, fc=color, ec=color, alpha=0.45, lw=0.8, zorder=3))
        else:
            ax.plot(*p.T, "o", color=color, ms=3, zorder=4)


def _hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points (Andrew's monotone chain), counter-clockwise."""
    P = sorted(map(tuple, np.round(pts, 12)))

    def half(seq):
        out = []
        for p in seq:
            while (
                len(out) >= 2
                and np.cross(np.subtract(out[-1], out[-2]), np.subtract(p, out[-2])) <= 0
            ):
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(P) + half(P[::-1]))


def _draw_extras(ax, robot, m: mo.Motion, k: int, scale: float) -> None:
    """Foot sites, centre of mass, the stance force at the CoP (point foot: at its site)."""
    sites = [robot.sim_mj.site(robot.contacts[f].site).id for f in mo.FEET]
    for f, s in enumerate(sites):
        ax.plot(
            m.site_xpos[k, s, 0],
            m.site_xpos[k, s, 2],
            "s",
            ms=3,
            color=SIDE_COLORS[mo.FEET[f]],
            zorder=5,
        )
    ax.plot(m.com[k, 0], m.com[k, 2], "x", color="k", ms=6, mew=1.5, zorder=6)
    st = int(m.stance[k])
    s = sites[st]
    origin = m.site_xpos[k, s] + m.site_xmat[k, s][:, :2] @ np.nan_to_num(m.cop[k])
    f = m.force[k, st]
    ax.annotate(
        "",
        xy=(origin[0] + scale * f[0], origin[2] + scale * f[2]),
        xytext=(origin[0], origin[2]),
        arrowprops={"arrowstyle": "->", "color": "#e07b14", "lw": 1.5},
        zorder=7,
    )


# ---- torques and contact ----------------------------------------------------------------


def torques(robot, m: mo.Motion, title: str):
    """Joint-side torque of each actuated joint over two steps, limits dashed."""
    nu = len(robot.actuators)
    cols = min(nu, 4)
    rows = -(-nu // cols)
    fig = _figure(figsize=(3.0 * cols, 2.1 * rows + 0.5))
    axs = fig.subplots(rows, cols, sharex=True, squeeze=False).ravel()
    tau = _phase(m)
    for j, ax in enumerate(axs):
        if j >= nu:
            ax.set_visible(False)
            continue
        ax.plot(tau, m.torque[:, j], color=SIDE_COLORS[_side(robot.actuators[j])], lw=1.2)
        if np.isfinite(robot.u_max[j]):
            for s in (-1, 1):
                ax.axhline(s * robot.u_max[j], color="k", ls="--", lw=0.7)
        ax.axvline(1.0, color="#888888", lw=0.7)
        ax.set_title(robot.actuators[j], fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axs[-cols:]:
        ax.set_xlabel("tau (two steps; impact at 1)", fontsize=7)
    fig.suptitle(f"{title}\njoint torques (Nm), limits dashed", fontsize=8)
    fig.tight_layout()
    return fig


def contact(robot, lib, m: mo.Motion, title: str):
    """Per-foot forces (N), moments (Nm), friction use |f_t| / f_z against mu, and for flat
    feet the CoP in the stance foot's frame against the foot's half sizes."""
    comps = mo.wrench_components(robot, lib)
    flat = robot.contacts[mo.FEET[0]].type == "flat"
    panels = ["forces", "friction"] + (["moments", "cop"] if flat else [])
    fig = _figure(figsize=(3.4 * len(panels), 3.0))
    axs = fig.subplots(1, len(panels), sharex=True, squeeze=False)[0]
    tau = _phase(m)
    for f, foot in enumerate(mo.FEET):
        ls = "-" if foot == "left" else "--"
        for j, c in enumerate(comps):
            ax = axs[0] if c.startswith("f") else axs[2]
            ax.plot(tau, m.wrench[:, f, j], ls=ls, lw=1.1, color=f"C{j % 3}", label=f"{c} {foot}")
    st = m.force[np.arange(len(tau)), m.stance]
    with np.errstate(invalid="ignore", divide="ignore"):
        use = np.linalg.norm(st[:, :2], axis=1) / st[:, 2]
    mu = yaml.safe_load(lib.attrs["config"]).get("friction") or robot.friction
    axs[1].plot(tau, use, color="C3", lw=1.2, label="stance |f_t| / f_z")
    axs[1].axhline(mu, color="k", ls="--", lw=0.7, label=f"mu {mu:g}")
    if flat:
        c = robot.contacts[mo.FEET[0]]
        for j, (name, half) in enumerate((("x", c.half_length), ("y", c.half_width))):
            axs[3].plot(tau, m.cop[:, j], color=f"C{j}", lw=1.2, label=f"CoP {name}")
            for s in (-1, 1):
                axs[3].axhline(s * half, color=f"C{j}", ls="--", lw=0.7)
    units = {"forces": "N", "friction": "", "moments": "Nm", "cop": "m, stance foot frame"}
    for ax, name in zip(axs, panels, strict=True):
        ax.axvline(1.0, color="#888888", lw=0.7)
        ax.set_title(f"{name} ({units[name]})" if units[name] else name, fontsize=8)
        ax.set_xlabel("tau (two steps; impact at 1)", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, ncol=2)
    fig.suptitle(
        f"{title}\ncontact wrench, world frame at the foot site (left solid, right dashed)",
        fontsize=8,
    )
    fig.tight_layout()
    return fig
