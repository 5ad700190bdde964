"""The Rerun adapter (the one module that imports rerun): a gait library as one recording.

:func:`write_recording` writes ``DIR/grid.rrd`` headless: the selected gaits walking two
steps (:mod:`hzdjax.viz.motion`) side by side, each placed by its grid cell, with their
torques and contact wrenches, and the grid's metrics. Open it with ``rerun DIR/grid.rrd``
(:func:`spawn_viewer`).

Entities (world frame, z up, m):
  /grid/gNNNNN                          static offset of the gait's cell: y by its index on
                                        the first axis, x by its (row-major) index on the others
  /grid/gNNNNN/tile                     floor tile coloured by status (the heatmaps' colours),
                                        labelled: targets, status, cost, validation pass rate
  /grid/gNNNNN/bodies/BODY              the sim body's pose per frame
  /grid/gNNNNN/bodies/BODY/KIND         its MJCF geoms (static): boxes, capsules, cylinders,
                                        ellipsoids (spheres too), meshes as their bounding
                                        boxes; planes, height fields and SDFs are left out
  /grid/gNNNNN/grf                      stance-foot force at the CoP (point foot: at the
                                        site), GRF_LENGTH robot heights per robot weight
  /series/gNNNNN/torque                 joint-side torques (Nm), one series per actuated joint
  /series/gNNNNN/contact/{left,right}   the foot's wrench rows (N, Nm), world frame at its site
  /series/gNNNNN/cop                    CoP in the stance foot's site frame (m), flat feet only
  /metrics/{cost,T,peak_torque,cost_of_transport}  bar charts over the flat gait index, every
                                        gait of the library (NaN where not converged/acceptable)
  /metrics/pass_rate                    validation pass rate per gait (with validation.csv)
  /metrics/summary                      one row per gait (markdown table)
  /metrics/heatmaps/NAME                the folder's heatmap_*.png

Timelines: ``phase`` (sequence: frame k < nn is node k of the first step, frame nn - 1 + k
node k of the mirrored second step, so tau = frame / (nn - 1) in [0, 2]; the impact frame
nn - 1 holds the rows before and after it) and ``time`` (duration: s since the first step's
start, 2 T in all). ``hzdjax validate`` keeps no trajectories (validation.csv only), so no
rollouts are logged.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hzdjax.errors import HzdError
from hzdjax.viz import motion as mo

RRD = "grid.rrd"
APP_ID = "hzdjax"
GRF_LENGTH = 0.5  # arrow length, in robot heights, of a force equal to the robot's weight
TILE_ALPHA = 110  # floor tiles: translucent status colours
METRICS = ("cost", "T", "peak_torque", "cost_of_transport")
_G = mujoco.mjtGeom
_SKIPPED = (_G.mjGEOM_PLANE, _G.mjGEOM_HFIELD, _G.mjGEOM_SDF)


def write_recording(lib_dir, rrd_path=None, gaits=None) -> Path:
    """Write the recording of ``lib_dir``'s library (``gaits``: a selection, see
    :func:`hzdjax.viz.motion.select_gaits`) to ``rrd_path`` (default ``lib_dir/grid.rrd``),
    atomically (a temp file renamed at the end); returns the path."""
    lib = mo.load_library(lib_dir)
    idx = mo.select_gaits(lib, gaits)
    out = Path(rrd_path) if rrd_path is not None else Path(lib_dir) / RRD
    if out.is_dir():
        raise HzdError(out, "--rrd", "is a folder (give a file name)")
    if not out.parent.is_dir() or not os.access(out.parent, os.W_OK):
        raise HzdError(out, "--rrd", f"cannot write into {out.parent}")
    robot = mo.library_robot(lib)
    motions = mo.two_steps(robot, lib, idx)
    tmp = out.parent / f".{out.name}.tmp"
    rec = rr.RecordingStream(APP_ID)
    try:
        rec.save(tmp, default_blueprint=_blueprint(motions, _heatmaps(Path(lib_dir))))
        _log_all(rec, robot, lib, idx, motions, Path(lib_dir))
        rec.flush()
        rec.disconnect()
        os.replace(tmp, out)
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    return out


def spawn_viewer(rrd_path) -> subprocess.Popen:
    """Open a recording in the Rerun viewer (a detached process)."""
    cmd = [sys.executable, "-m", "rerun", str(rrd_path)]
    return subprocess.Popen(cmd, start_new_session=True)


def _log_all(rec, robot, lib, idx, motions, folder: Path) -> None:
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rates = _pass_rates(folder / "validation.csv", len(lib))
    layout = _layout(robot, motions)
    geoms = _body_geoms(robot.sim_mj)
    by_index = {m.index: m for m in motions}
    comps = mo.wrench_components(robot, lib)
    for i in idx:
        root = f"/grid/g{i:05d}"
        _log_cell(rec, root, lib, int(i), rates, layout)
        if int(i) in by_index:
            m = by_index[int(i)]
            _log_bodies(rec, root, robot.sim_mj, geoms, m)
            _log_grf(rec, root, robot, m, layout["height"])
            _log_series(rec, f"/series/g{i:05d}", robot, m, comps)
    _log_metrics(rec, lib, rates, folder)


def _layout(robot, motions) -> dict:
    """Cell pitch (dx, dy), the tile's centre and the robot height from the motions."""
    if motions:
        p = np.concatenate([np.concatenate([m.xpos, m.site_xpos], 1) for m in motions], 1)
        lo, hi = p.reshape(-1, 3).min(0), p.reshape(-1, 3).max(0)
    else:
        lo, hi = np.zeros(3), np.ones(3)
    height = max(float(hi[2]), 0.1)
    gap = 0.5 * height
    return {
        "dx": float(hi[0] - lo[0]) + gap,
        "dy": float(hi[1] - lo[1]) + gap,
        "centre": (0.5 * (lo[:2] + hi[:2])).tolist(),
        "height": height,
    }


def _log_cell(rec, root, lib, i, rates, layout) -> None:
    shape = lib.shape
    gi = np.unravel_index(i, shape)
    col = np.ravel_multi_index(gi[1:], shape[1:]) if len(shape) > 1 else 0
    rec.log(
        root,
        rr.Transform3D(translation=[col * layout["dx"], gi[0] * layout["dy"], 0.0]),
        static=True,
    )
    row = lib.table[i]
    label = f"g{i:05d} " + " ".join(f"{k} {row[k]:g}" for k in lib.axes)
    label += f"\n{row['status']}, cost {row['cost']:.4g}"
    if np.isfinite(rates[i]):
        label += f", validation {100 * rates[i]:.0f} % passed"
    half = [0.45 * layout["dx"], 0.45 * layout["dy"], 0.002]
    rec.log(
        f"{root}/tile",
        rr.Boxes3D(
            centers=[[*layout["centre"], -0.002]],
            half_sizes=[half],
            colors=[_status_rgba(str(row["status"]))],
            fill_mode="solid",
            labels=[label],
        ),
        static=True,
    )


def _status_rgba(word: str) -> list[int]:
    from hzdjax.library import _STATUS_COLORS  # the heatmaps' palette, in Status order
    from hzdjax.solver.results import Status

    h = _STATUS_COLORS[[s.word for s in Status].index(word)].lstrip("#")
    return [int(h[k : k + 2], 16) for k in (0, 2, 4)] + [TILE_ALPHA]


def _body_geoms(m) -> dict:
    """body id -> {kind: archetype} of its geoms in the body frame (static)."""
    out: dict = {}
    for g in range(m.ngeom):
        t = int(m.geom_type[g])
        rgba = m.mat_rgba[m.geom_matid[g]] if m.geom_matid[g] >= 0 else m.geom_rgba[g]
        if t in _SKIPPED or rgba[3] == 0:
            continue
        R = _mat(m.geom_quat[g])
        pos, size = m.geom_pos[g], m.geom_size[g]
        if t == _G.mjGEOM_MESH:  # its bounding box, centre and half sizes in the geom frame
            kind, item = "boxes", (pos + R @ m.geom_aabb[g, :3], m.geom_aabb[g, 3:])
        elif t == _G.mjGEOM_BOX:
            kind, item = "boxes", (pos, size)
        elif t in (_G.mjGEOM_SPHERE, _G.mjGEOM_ELLIPSOID):
            kind = "ellipsoids"
            item = (pos, size[[0, 0, 0]] if t == _G.mjGEOM_SPHERE else size)
        elif t == _G.mjGEOM_CAPSULE:  # Rerun's capsule starts at its translation, along +z
            kind, item = "capsules", (pos - R[:, 2] * size[1], size[:2])
        elif t == _G.mjGEOM_CYLINDER:
            kind, item = "cylinders", (pos, size[:2])
        else:
            continue
        body = out.setdefault(int(m.geom_bodyid[g]), {})
        body.setdefault(kind, []).append((*item, _xyzw(m.geom_quat[g]), _rgba(rgba)))
    return {b: {k: _archetype(k, v) for k, v in kinds.items()} for b, kinds in out.items()}


def _archetype(kind, items):
    pos, size, quat, rgba = (np.array(x) for x in zip(*items, strict=True))
    solid = rr.components.FillMode.Solid
    if kind == "boxes":
        return rr.Boxes3D(
            centers=pos, half_sizes=size, quaternions=quat, colors=rgba, fill_mode=solid
        )
    if kind == "ellipsoids":
        return rr.Ellipsoids3D(
            centers=pos, half_sizes=size, quaternions=quat, colors=rgba, fill_mode=solid
        )
    if kind == "capsules":
        return rr.Capsules3D(
            translations=pos,
            radii=size[:, 0],
            lengths=2 * size[:, 1],
            quaternions=quat,
            colors=rgba,
            fill_mode=solid,
        )
    return rr.Cylinders3D(
        centers=pos,
        radii=size[:, 0],
        lengths=2 * size[:, 1],
        quaternions=quat,
        colors=rgba,
        fill_mode=solid,
    )


def _mat(quat) -> np.ndarray:
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat, float))
    return R.reshape(3, 3)


def _xyzw(wxyz) -> np.ndarray:
    return np.asarray(wxyz)[..., [1, 2, 3, 0]]


def _rgba(c) -> list[int]:
    return [int(round(255 * float(x))) for x in c]


def _times(m) -> list:
    return [rr.TimeColumn("phase", sequence=m.frame), rr.TimeColumn("time", duration=m.time)]


def _log_bodies(rec, root, sim_mj, geoms, m) -> None:
    t = _times(m)
    for b in range(1, sim_mj.nbody):
        path = f"{root}/bodies/{rr.escape_entity_path_part(sim_mj.body(b).name)}"
        for kind, arch in geoms.get(b, {}).items():
            rec.log(f"{path}/{kind}", arch, static=True)
        cols = rr.Transform3D.columns(translation=m.xpos[:, b], quaternion=_xyzw(m.xquat[:, b]))
        rec.send_columns(path, indexes=t, columns=cols)


def _log_grf(rec, root, robot, m, height) -> None:
    """The stance foot's force as an arrow from the CoP (or the foot site)."""
    k = np.arange(len(m.stance))
    sites = np.array([robot.sim_mj.site(robot.contacts[f].site).id for f in mo.FEET])
    p = m.site_xpos[k, sites[m.stance]]
    cop = np.nan_to_num(m.cop)
    origin = p + np.einsum("kij,kj->ki", m.site_xmat[k, sites[m.stance], :, :2], cop)
    f = m.force[k, m.stance]
    mg = robot.sim.total_mass * float(np.linalg.norm(robot.sim_mj.opt.gravity))
    cols = rr.Arrows3D.columns(
        origins=origin,
        vectors=f * (GRF_LENGTH * height / mg),
        colors=np.tile([230, 120, 20, 255], (len(k), 1)),
    )
    rec.send_columns(f"{root}/grf", indexes=_times(m), columns=cols)


def _log_series(rec, base, robot, m, comps) -> None:
    t = _times(m)
    series = {"torque": (m.torque, list(robot.actuators))}
    for f, foot in enumerate(mo.FEET):
        series[f"contact/{foot}"] = (m.wrench[:, f], list(comps))
    if np.isfinite(m.cop).any():
        series["cop"] = (m.cop, ["x (forward)", "y (left)"])
    for name, (vals, names) in series.items():
        rec.log(f"{base}/{name}", rr.SeriesLines(names=names), static=True)
        rec.send_columns(f"{base}/{name}", indexes=t, columns=rr.Scalars.columns(scalars=vals))


def _pass_rates(path: Path, n: int) -> np.ndarray:
    """(N,) fraction of a gait's validation.csv rows that passed; NaN where it has none."""
    rate = np.full(n, np.nan)
    if not path.is_file():
        return rate
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    by_gait: dict = {}
    for r in rows:
        if r.get("gait", "").startswith("g") and "passed" in r:
            by_gait.setdefault(int(r["gait"][1:]), []).append(r["passed"].strip() == "True")
    for i, ok in by_gait.items():
        if 0 <= i < n:
            rate[i] = np.mean(ok)
    return rate


def _log_metrics(rec, lib, rates, folder: Path) -> None:
    from hzdjax.library import USABLE

    usable = np.isin(lib.table["status"], USABLE)
    for k in METRICS:
        vals = np.where(usable, lib.table[k], np.nan)
        rec.log(f"/metrics/{k}", rr.BarChart(vals), static=True)
    if np.isfinite(rates).any():
        rec.log("/metrics/pass_rate", rr.BarChart(rates), static=True)
    rec.log(
        "/metrics/summary",
        rr.TextDocument(_summary(lib, rates), media_type="text/markdown"),
        static=True,
    )
    for name, p in _heatmaps(folder).items():
        rec.log(f"/metrics/heatmaps/{name}", rr.EncodedImage(path=p), static=True)


def _heatmaps(folder: Path) -> dict:
    return {p.stem[len("heatmap_") :]: p for p in sorted(folder.glob("heatmap_*.png"))}


def _summary(lib, rates) -> str:
    cols = ["gait", *lib.axes, "status", "cost", "T", "peak_torque", "pass rate"]
    lines = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    for i, r in enumerate(lib.table):
        vals = [
            f"g{i:05d}",
            *(f"{r[k]:g}" for k in lib.axes),
            str(r["status"]),
            f"{r['cost']:.4g}",
            f"{r['T']:.4g}",
            f"{r['peak_torque']:.4g}",
            f"{100 * rates[i]:.0f} %" if np.isfinite(rates[i]) else "",
        ]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _blueprint(motions, heatmaps) -> rrb.Blueprint:
    """3D grid view; the first gait's torques and contact wrenches; the metrics and the
    heatmaps as tabs."""
    views = [rrb.Spatial3DView(name="gait grid", origin="/grid")]
    side = []
    if motions:
        g = f"/series/g{motions[0].index:05d}"
        side += [
            rrb.TimeSeriesView(name=f"{g[8:]} torques (Nm)", origin=f"{g}/torque"),
            rrb.TimeSeriesView(name=f"{g[8:]} contact (N, Nm)", origin=f"{g}/contact"),
        ]
    tabs = [rrb.BarChartView(name=k, origin=f"/metrics/{k}") for k in METRICS]
    tabs.append(rrb.TextDocumentView(name="summary", origin="/metrics/summary"))
    tabs += [rrb.Spatial2DView(name=k, origin=f"/metrics/heatmaps/{k}") for k in heatmaps]
    side.append(rrb.Tabs(*tabs))
    views.append(rrb.Vertical(*side))
    fps = None
    if motions:
        nn = (len(motions[0].frame)) // 2
        fps = (nn - 1) / float(np.median([m.time[-1] / 2 for m in motions]))  # real time
    return rrb.Blueprint(
        rrb.Horizontal(*views, column_shares=[2, 1]), rrb.TimePanel(timeline="phase", fps=fps)
    )
