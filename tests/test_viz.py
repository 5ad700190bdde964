"""hzdjax view and the report figures on a 2 x 2 five-link library: the recording read back
with Rerun's own reader (entities, frames, series, metrics), the two-step motion's
invariants, figures written, bad input (exit 2, one line)."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import h5py
import mujoco
import numpy as np
import pytest
import yaml

from hzdjax import cli

REPO = Path(__file__).resolve().parents[1]
INTERVALS = 10  # as tests/test_sweep.py and the quickstart: shared compiled programs
NN = 2 * INTERVALS + 1  # Hermite-Simpson nodes per step
CFG = {
    "robot": "fivelink",
    "grid": {"step_length": {"values": [0.35, 0.45]}, "speed": {"values": [0.6, 0.8]}},
    "collocation": {"intervals": INTERVALS},
    "solver": {"backend": "ipopt", "max_iter": 300},
    "chunk": 1,
}
STATUS = ["converged", "converged", "converged", "max_iterations"]
POSE_TOL = 1e-6  # m: the NLP's periodicity and impact constraints hold to ~1e-8
F32_TOL = 1e-5  # m: Rerun stores translations as float32 (~1e-7 relative at 1 m)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """A 2 x 2 library written by the sweep's library writer, every point holding one IPOPT
    gait (0.35 m at 0.6 m/s, solved once: the viewers need trajectories, not four solves);
    the last point's status set to max_iterations."""
    if importlib.util.find_spec("cyipopt") is None:
        pytest.skip("cyipopt (the ipopt backend) missing")
    from hzdjax.collocation import generic_guess
    from hzdjax.library import write_outputs
    from hzdjax.solver.results import Status
    from hzdjax.sweep.backends import SolveOptions, solve_chunk
    from hzdjax.sweep.config import load_config
    from hzdjax.sweep.runner import Results, prepare

    tmp = tmp_path_factory.mktemp("viz")
    path = tmp / "grid.yaml"
    path.write_text(yaml.safe_dump(CFG, sort_keys=False))
    s = prepare(load_config(path, out=str(tmp / "lib")))
    p = s.grid.targets()[0]
    (sol,) = solve_chunk(
        s.problem, p[None], generic_guess(s.problem, p)[None], "ipopt", SolveOptions(max_iter=300)
    )
    assert sol.status == Status.CONVERGED, sol.message
    res = Results.empty(4, sol.z.size, 0)
    res.z[:] = sol.z
    res.status[:] = [Status[w.upper()] for w in STATUS]
    for k in ("iterations", "objective", "max_violation", "solve_time", "message"):
        getattr(res, k)[:] = getattr(sol, k)
    out = tmp / "lib"
    out.mkdir()
    write_outputs(out, s, res)
    return out


@pytest.fixture(scope="module")
def motions(library, fivelink):
    from hzdjax.viz import motion as mo

    lib = mo.load_library(library)
    return lib, mo.two_steps(fivelink, lib, np.arange(len(lib)))


@pytest.fixture(scope="module")
def recording(library, tmp_path_factory):
    """The recording of a copy of the library with a validation.csv, read back."""
    from rerun.chunk import RrdReader

    d = tmp_path_factory.mktemp("viz_val") / "lib"
    shutil.copytree(library, d)
    (d / "validation.csv").write_text(
        "gait,step_length,speed,perturbation,passed\ng00000,0.35,0.6,none,True\n"
        "g00000,0.35,0.6,mass:1.1,False\ng00001,0.35,0.8,none,True\n"
    )
    assert cli.main(["view", str(d)]) == 0
    chunks = list(RrdReader(d / "grid.rrd").stream().collect().stream())
    by_entity: dict = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path, []).append(c)
    return d, by_entity


def _temporal(by_entity, path):
    cs = [c for c in by_entity.get(path, []) if not c.is_static]
    assert len(cs) == 1, (path, len(cs))
    return cs[0].to_record_batch()


def _static_columns(by_entity, path) -> set:
    return {
        n for c in by_entity.get(path, []) if c.is_static for n in c.to_record_batch().schema.names
    }


def test_recording_has_every_gaits_bodies_and_frames(recording, fivelink, motions):
    d, ents = recording
    m = fivelink.sim_mj
    _, mots = motions
    for g in range(4):
        root = f"/grid/g{g:05d}"
        assert "Transform3D:translation" in _static_columns(ents, root)
        assert "Boxes3D:labels" in _static_columns(ents, f"{root}/tile")
        for b in range(1, m.nbody):
            path = f"{root}/bodies/{m.body(b).name}"
            rb = _temporal(ents, path)
            phase = rb.column("phase").to_numpy()
            assert rb.num_rows == 2 * NN and len(np.unique(phase)) == 2 * NN - 1
            assert phase.min() == 0 and phase.max() == 2 * NN - 2
            assert {"time", "Transform3D:translation", "Transform3D:quaternion"} <= set(
                rb.schema.names
            )
            xyz = np.array(rb.column("Transform3D:translation").to_pylist())[:, 0]  # 1 per row
            np.testing.assert_allclose(xyz, mots[g].xpos[:, b], atol=F32_TOL)
        assert "Capsules3D:radii" in _static_columns(ents, f"{root}/bodies/left_femur/capsules")
        assert "Ellipsoids3D:half_sizes" in _static_columns(
            ents, f"{root}/bodies/left_tibia/ellipsoids"
        )
    # frame 0 is the stored qpos of gait 0, through mj_kinematics
    with h5py.File(d / "library.h5") as f:
        qpos0 = f["gaits/g00000/qpos"][0]
    data = mujoco.MjData(m)
    data.qpos[:] = qpos0
    mujoco.mj_kinematics(m, data)
    np.testing.assert_allclose(mots[0].xpos[0], data.xpos, atol=1e-12)


def test_recording_series_and_metrics(recording, fivelink):
    _, ents = recording
    for g in range(4):
        base = f"/series/g{g:05d}"
        for name, width in (("torque", fivelink.nu), ("contact/left", 2), ("contact/right", 2)):
            rb = _temporal(ents, f"{base}/{name}")
            assert rb.num_rows == 2 * NN
            vals = rb.column("Scalars:scalars").to_pylist()
            assert all(len(v) == width and np.all(np.isfinite(v)) for v in vals)
            assert "SeriesLines:names" in _static_columns(ents, f"{base}/{name}")
        assert f"{base}/cop" not in ents  # point feet: no CoP
        assert _temporal(ents, f"/grid/g{g:05d}/grf").num_rows == 2 * NN
    for k in ("cost", "T", "peak_torque", "cost_of_transport", "pass_rate"):
        assert "BarChart:values" in _static_columns(ents, f"/metrics/{k}"), k
    (doc,) = [c for c in ents["/metrics/summary"] if c.is_static]
    text = doc.to_record_batch().column("TextDocument:text").to_pylist()[0][0]
    assert "max_iterations" in text and "50 %" in text and "100 %" in text
    for what in ("status", "cost", "peak_torque"):
        assert f"/metrics/heatmaps/{what}" in ents
    label = _static(ents, "/grid/g00000/tile", "Boxes3D:labels")
    assert "validation 50 % passed" in label and "converged" in label


def _static(ents, path, col):
    (c,) = [c for c in ents[path] if c.is_static]
    return c.to_record_batch().column(col).to_pylist()[0][0]


def test_two_steps_mirrored_and_periodic(motions, fivelink):
    lib, mots = motions
    j = {n: i for i, n in enumerate(fivelink.actuators)}
    for m in mots:
        L = m.xpos[NN - 1, 1, 0] - m.xpos[0, 1, 0]  # torso x over one step
        np.testing.assert_allclose(L, lib.table["step_length"][0], atol=POSE_TOL)
        # continuous at the impact; after two steps the first pose, 2 L ahead
        np.testing.assert_allclose(m.xpos[NN], m.xpos[NN - 1], atol=POSE_TOL)
        shifted = m.xpos[0, 1:] + [2 * L, 0, 0]  # the world body stays
        np.testing.assert_allclose(m.xpos[-1, 1:], shifted, atol=POSE_TOL)
        # the second step is the first with left and right swapped
        np.testing.assert_allclose(m.torque[NN:, j["right_hip"]], m.torque[:NN, j["left_hip"]])
        np.testing.assert_array_equal(m.wrench[NN:, 1], m.wrench[:NN, 0])
        assert not m.wrench[:NN, 1].any() and not m.wrench[NN:, 0].any()
        assert list(m.stance[[0, NN - 1, NN, -1]]) == [0, 0, 1, 1]
        np.testing.assert_allclose(m.time[[NN - 1, NN]], lib.T[0])


def test_select_gaits(motions):
    from hzdjax.viz.motion import select_gaits

    lib, _ = motions
    assert list(select_gaits(lib)) == list(select_gaits(lib, "all")) == [0, 1, 2, 3]
    assert list(select_gaits(lib, "0, 2-3")) == [0, 2, 3]
    assert list(select_gaits(lib, "status=converged")) == [0, 1, 2]
    assert list(select_gaits(lib, "status=max_iterations,acceptable")) == [3]
    assert list(select_gaits(lib, [3, 1])) == [3, 1]


def test_view_selection_and_rrd_path(library, tmp_path, capsys):
    from rerun.chunk import RrdReader

    out = tmp_path / "two.rrd"
    assert cli.main(["view", str(library), "--rrd", str(out), "--gaits", "1,3"]) == 0
    assert "wrote" in capsys.readouterr().out
    ents = {c.entity_path for c in RrdReader(out).stream().collect().stream()}
    assert "/grid/g00001/bodies/torso" in ents and "/grid/g00003/bodies/torso" in ents
    assert not any(e.startswith(("/grid/g00000", "/grid/g00002")) for e in ents)
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize(
    "sel, why",
    [
        ("x", "not a selection"),
        ("9", "0 .. 3"),
        ("2-1", "empty"),
        ("status=bogus", "unknown"),
        ("status=infeasible", "no gait"),
    ],
)
def test_bad_gaits_exit_2(library, sel, why, capsys):
    assert cli.main(["view", str(library), "--gaits", sel]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith("hzdjax: error: command line: --gaits: ") and repr(sel) in err
    assert why in err
    assert not (library / "grid.rrd").exists()


def test_missing_folder_or_library_exits_2(tmp_path, capsys):
    assert cli.main(["view", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{tmp_path / 'nope'}: view: folder not found" in err
    assert cli.main(["view", str(tmp_path)]) == 2  # a folder without library.h5
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "library.h5: library: file not found" in err
    assert not (tmp_path / "grid.rrd").exists()


def test_bad_rrd_path_exits_2(library, tmp_path, capsys):
    assert cli.main(["view", str(library), "--rrd", str(tmp_path / "no" / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--rrd: cannot write into" in err


def test_figures(library, tmp_path):
    from hzdjax.viz.figures import write_figures

    d = tmp_path / "lib"
    shutil.copytree(library, d)
    paths = write_figures(d, gaits="2")
    names = sorted(p.name for p in paths)
    assert names == [f"gait_g00002_{k}.png" for k in ("contact", "snapshots", "torques")]
    for p in paths:
        assert p.parent == d and p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 10_000
    default = write_figures(d, limit=2)  # two of the converged gaits, spread over the grid
    assert sorted({p.name[:11] for p in default}) == ["gait_g00000", "gait_g00002"]


DIGIT_GAIT = REPO / "benchmarks/results/gait_ipopt-digit.npy"  # 0.3 m at 0.6 m/s, 10 intervals


@pytest.mark.slow
def test_digit_recording_mirror_and_cop(tmp_path, digit):
    """Digit (free base, flat feet, rods on ball joints): a one-gait library holding the
    stored IPOPT gait of bench_gait_ipopt.py; the mirrored step lands the right foot one step
    width to the right, two steps later the robot is back 2 L ahead; CoP inside the foot."""
    from rerun.chunk import RrdReader

    from hzdjax.library import write_outputs
    from hzdjax.sweep.config import load_config
    from hzdjax.sweep.runner import Results, prepare
    from hzdjax.viz import motion as mo
    from hzdjax.viz.rerun_log import write_recording

    cfg = {
        "robot": "digit",
        "grid": {"step_length": {"values": [0.3]}, "speed": {"values": [0.6]}},
        "collocation": {"intervals": 10},
    }
    (tmp_path / "d.yaml").write_text(yaml.safe_dump(cfg))
    s = prepare(load_config(tmp_path / "d.yaml", out=str(tmp_path / "lib")))
    res = Results.empty(1, s.problem.nlp.n, 0)
    res.z[0], res.status[0], res.message[0] = np.load(DIGIT_GAIT), 0, "stored"
    (tmp_path / "lib").mkdir()
    write_outputs(tmp_path / "lib", s, res)
    lib = mo.load_library(tmp_path / "lib")
    (m,) = mo.two_steps(digit, lib, [0])
    nn, sim = len(m.frame) // 2, digit.sim_mj
    foot = {f: sim.body(f"{f}_toe_roll").id for f in mo.FEET}
    np.testing.assert_allclose(m.xpos[nn], m.xpos[nn - 1], atol=POSE_TOL)
    np.testing.assert_allclose(m.xpos[-1, 1:], m.xpos[0, 1:] + [0.6, 0, 0], atol=POSE_TOL)
    width = m.xpos[0, foot["left"], 1] - m.xpos[nn, foot["right"], 1]
    np.testing.assert_allclose(
        m.xpos[nn, foot["right"]], m.xpos[0, foot["left"]] + [0.3, -width, 0], atol=POSE_TOL
    )
    assert width > 0.1
    c = digit.contacts["left"]
    assert np.all(np.abs(m.cop[:, 0]) <= c.half_length) and np.all(
        np.abs(m.cop[:, 1]) <= c.half_width
    )
    np.testing.assert_allclose(m.cop[nn:], m.cop[:nn] * [1, -1], atol=1e-9)  # mirrored foot
    ents = {
        c.entity_path
        for c in RrdReader(write_recording(tmp_path / "lib")).stream().collect().stream()
    }
    for b in range(1, sim.nbody):
        assert f"/grid/g00000/bodies/{sim.body(b).name}" in ents
    assert "/series/g00000/cop" in ents and "/grid/g00000/bodies/left_achilles_rod/capsules" in ents


def test_quickstart_library_recording(tmp_path, fivelink):
    """The quickstart config itself (3 x 3 five-link gaits, solved here with the ipopt
    backend, which shares the compiled derivatives of the other tests), its recording read
    back: every gait's bodies over the 2 NN - 1 phase frames, its torque series."""
    if importlib.util.find_spec("cyipopt") is None:
        pytest.skip("cyipopt (the ipopt backend) missing")
    from rerun.chunk import RrdReader

    from hzdjax.sweep.runner import run_sweep

    cfg = Path(__file__).resolve().parents[1] / "sweeps" / "quickstart.yaml"
    res = run_sweep(cfg, out=tmp_path / "qs", backend="ipopt", progress=False)
    assert res.counts.get("converged") == 9, res.counts
    assert cli.main(["view", str(res.out)]) == 0
    chunks = list(RrdReader(res.out / "grid.rrd").stream().collect().stream())
    ents: dict = {}
    for c in chunks:
        ents.setdefault(c.entity_path, []).append(c)
    m = fivelink.sim_mj
    for g in range(9):
        for b in range(1, m.nbody):
            rb = _temporal(ents, f"/grid/g{g:05d}/bodies/{m.body(b).name}")
            assert len(np.unique(rb.column("phase").to_numpy())) == 2 * NN - 1
        assert _temporal(ents, f"/series/g{g:05d}/torque").num_rows == 2 * NN
