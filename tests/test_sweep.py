"""The sweep job on the five-link walker: config errors, the library file, infeasible
points, interrupt and resume (in process, and SIGKILLed subprocesses), library queries."""

from __future__ import annotations

import copy
import csv
import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from hzdjax import cli
from hzdjax.errors import HzdError

needs_ipopt = pytest.mark.skipif(
    importlib.util.find_spec("cyipopt") is None, reason="cyipopt (the ipopt backend) missing"
)

REPO = Path(__file__).resolve().parents[1]
INTERVALS = 10  # as the quickstart: both share compiled programs in the persistent cache
BASE = {
    "robot": "fivelink",
    "grid": {"step_length": {"values": [0.35, 0.45]}, "speed": {"values": [0.6, 0.8]}},
    "collocation": {"intervals": INTERVALS},
    "solver": {"backend": "ipopt", "max_iter": 300},
    "chunk": 1,
}
MAX_ITER_B = 80  # the 0.4 m step converges in ~20 iterations; the 1.5 m one never
SKIP_ATTRS = {"solve_time"}  # wall clock: the only thing a rerun may change
KILL_SEED = 0
N_KILLS = 5
STARTUP_S = 20.0  # a kill "during start-up" lands 0.5 .. 20 s after the process starts


def _write(path: Path, cfg) -> Path:
    path.write_text(cfg if isinstance(cfg, str) else yaml.safe_dump(cfg, sort_keys=False))
    return path


def _cfg(_base=BASE, **changes) -> dict:
    """``_base`` (BASE) with dotted-path changes (value None deletes the key)."""
    cfg = copy.deepcopy(_base)
    for key, val in changes.items():
        *parents, last = key.split("__")
        d = cfg
        for p in parents:
            d = d.setdefault(p, {})
        if val is None:
            d.pop(last, None)
        else:
            d[last] = val
    return cfg


def _sweep(tmp: Path, cfg: dict, name: str, *flags) -> tuple[int, Path]:
    out = tmp / name
    path = _write(tmp / f"{name}.yaml", cfg)
    return cli.main(["sweep", str(path), "--out", str(out), *flags]), out


@pytest.fixture(scope="module")
def sweep_a(tmp_path_factory):
    """2 x 2 gaits, all feasible, generic warm starts, one gait per chunk."""
    pytest.importorskip("cyipopt")
    tmp = tmp_path_factory.mktemp("sweep_a")
    rc, out = _sweep(tmp, BASE, "a")
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def sweep_b(tmp_path_factory):
    """A feasible step and a 1.5 m step (0.8 m legs) at one speed."""
    pytest.importorskip("cyipopt")
    tmp = tmp_path_factory.mktemp("sweep_b")
    cfg = _cfg(
        grid={"step_length": {"values": [0.4, 1.5]}, "speed": {"values": [0.7]}},
        limits={"step_time": [0.1, 3.0]},  # the 1.5 m step takes 2.14 s
        solver={"backend": "ipopt", "max_iter": MAX_ITER_B},
    )
    rc, out = _sweep(tmp, cfg, "b")
    assert rc == 0
    return out


# ---- bad input: exit 2, one line naming file and field, nothing written -------------------

DUPLICATE_AXIS = """robot: fivelink
grid:
  speed: {values: [0.5]}
  step_length: {values: [0.4]}
  speed: {values: [0.6]}
"""
BAD = {
    "unknown_key": (_cfg(bogus=1), "bogus"),
    "unknown_nested_key": (_cfg(collocation__nodes=3), "collocation.nodes"),
    "wrong_type": (_cfg(chunk="three"), "chunk"),
    "wrong_type_nested": (_cfg(solver__tol="small"), "solver.tol"),
    "missing_robot": (_cfg(robot=None), "robot"),
    "empty_linspace": (_cfg(grid__speed={"linspace": []}), "grid.speed.linspace"),
    "reversed_linspace": (_cfg(grid__speed={"linspace": [0.8, 0.5, 3]}), "grid.speed.linspace"),
    "num_below_1": (_cfg(grid__speed={"linspace": [0.5, 0.8, 0]}), "grid.speed.linspace"),
    "num_not_int": (_cfg(grid__speed={"linspace": [0.5, 0.8, 2.5]}), "grid.speed.linspace"),
    "both_linspace_values": (
        _cfg(grid__speed={"linspace": [0.5, 0.8, 2], "values": [0.5]}),
        "grid.speed",
    ),
    "values_not_increasing": (_cfg(grid__speed={"values": [0.8, 0.5]}), "grid.speed.values"),
    "unknown_robot": (_cfg(robot="no_such_robot"), "robot"),
    "unknown_target": (_cfg(grid__stride={"values": [1.0]}), "grid.stride"),
    "negative_speed": (_cfg(grid__speed={"values": [-0.5, 0.5]}), "grid.speed.values"),
    "negative_step_length": (
        _cfg(grid__step_length={"linspace": [-0.1, 0.3, 2]}),
        "grid.step_length.linspace",
    ),
    "clearance_zero": (_cfg(grid__clearance={"values": [0.0, 0.03]}), "grid.clearance.values"),
    "clearance_target_zero": (_cfg(targets__clearance=0.0), "targets.clearance"),
    "speed_missing": (_cfg(grid={"step_length": {"values": [0.4]}}), "targets.speed"),
    "intervals_below_2": (_cfg(collocation__intervals=1), "collocation.intervals"),
    "unknown_scheme": (_cfg(collocation__scheme="euler"), "collocation.scheme"),
    "unknown_backend": (_cfg(solver__backend="cuda"), "solver.backend"),
    "polish_not_bool": (_cfg(solver__polish="maybe"), "solver.polish"),
    "objective_scale_zero": (_cfg(solver__objective_scale=0.0), "solver.objective_scale"),
    "hessian_chunk_negative": (_cfg(collocation__hessian_chunk=-1), "collocation.hessian_chunk"),
    "unknown_warm_start": (_cfg(warm_start="magic"), "warm_start.mode"),
    "bad_seed": (_cfg(warm_start={"mode": "continuation", "seed": [5, 0]}), "warm_start.seed"),
    "stream_not_bool": (_cfg(solver__stream="yes"), "solver.stream"),
    "unknown_elimination": (_cfg(solver__elimination="backward"), "solver.elimination"),
    "stream_continuation": (_cfg(solver__stream=True, warm_start="continuation"), "solver.stream"),
    "step_width_planar": (_cfg(grid__step_width={"values": [0.1, 0.2]}), "grid.step_width"),
    "foot_gap_planar": (_cfg(limits__foot_gap=0.1), "limits.foot_gap"),
    "foot_gap_negative": (_cfg(limits__foot_gap=-0.1), "limits.foot_gap"),
    "step_time_reversed": (_cfg(limits__step_time=[2.0, 0.1]), "limits.step_time"),
    "step_time_one_value": (_cfg(limits__step_time=[0.1]), "limits.step_time[1]"),
    # 0.35 m at 3.5 m/s: T = 0.1 s, on the bound; 0.45 m at 0.2 m/s: 2.25 s, above it
    "step_time_on_bound": (_cfg(grid__speed={"values": [0.6, 3.5]}), "grid.speed"),
    "step_time_too_long": (_cfg(grid__speed={"values": [0.2, 0.6]}), "grid.speed"),
    "yaml_syntax": ("robot: fivelink\ngrid: [\n", "yaml"),
    "not_a_mapping": ("- robot\n", "config"),
    "duplicate_axis": (DUPLICATE_AXIS, "grid.speed"),
}


def _run_bad(tmp: Path, capsys, cfg, *extra, out=None):
    path = _write(tmp / "bad.yaml", cfg) if cfg is not None else tmp / "missing.yaml"
    out = out or tmp / "out"
    rc = cli.main(["sweep", str(path), "--out", str(out), *extra])
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2, cap.err + cap.out
    assert len(lines) == 1, cap.err
    assert lines[0].startswith("hzdjax: error: ") and "Traceback" not in cap.err + cap.out
    assert not out.exists()
    return path, lines[0]


@pytest.mark.parametrize("case", list(BAD))
def test_bad_config_exits_2(case, tmp_path, capsys):
    cfg, field = BAD[case]
    path, line = _run_bad(tmp_path, capsys, cfg)
    assert f"{path}: {field}: " in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml"]  # no probe left over


def test_missing_file(tmp_path, capsys):
    path, line = _run_bad(tmp_path, capsys, None)
    assert f"{path}: config: file not found" in line


def test_unwritable_output(tmp_path, capsys):
    (tmp_path / "a_file").write_text("")
    _, line = _run_bad(tmp_path, capsys, BASE, out=tmp_path / "a_file" / "out")
    assert ": output: " in line and "not a folder" in line
    _, line = _run_bad(tmp_path, capsys, BASE, out=Path("/proc/hzdjax-test-out"))
    assert ": output: cannot write" in line


def test_bad_command_line_value(tmp_path, capsys):
    _, line = _run_bad(tmp_path, capsys, BASE, "--chunk", "0")
    assert "command line: --chunk: " in line


def test_bad_environment_value(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("HZDJAX_DETERMINISTIC", "maybe")
    _, line = _run_bad(tmp_path, capsys, BASE)
    assert "environment: HZDJAX_DETERMINISTIC: 'maybe': expected 1" in line, line


DIGIT_W = {"robot": "digit", "grid": {"step_length": {"values": [0.3]}, "speed": {"values": [0.6]}}}
WIDTH_CASES = {  # config changes, the field named (None: accepted); the least gap is 0.1 m
    "axis_on_gap": ({"grid__step_width": {"linspace": [0.1, 0.2, 3]}}, "grid.step_width.linspace"),
    "axis_above": ({"grid__step_width": {"values": [0.11, 0.2]}}, None),
    "target_below": ({"targets__step_width": 0.05}, "targets.step_width"),
    "nominal_below_gap": ({}, "limits.foot_gap"),  # with a least gap of 0.25 m, below
}


@pytest.mark.parametrize("case", list(WIDTH_CASES))
def test_step_width_above_foot_gap(case, tmp_path):
    """The sweep refuses (before any file is written: it runs in prepare) step widths on or
    below the feet's least gap, naming the field; on Digit without loading the robot."""
    from hzdjax.sweep.config import check_step_widths, load_config

    changes, field = WIDTH_CASES[case]
    path = _write(tmp_path / "w.yaml", _cfg(DIGIT_W, **changes))
    gap = 0.25 if case == "nominal_below_gap" else 0.1
    loaded = load_config(path)
    if field is None:
        check_step_widths(loaded, gap, nominal=0.2)
        return
    with pytest.raises(HzdError) as e:
        check_step_widths(loaded, gap, nominal=0.2)
    assert str(e.value).startswith(f"{path}: {field}: "), str(e.value)
    assert f"limits.foot_gap = {gap:g} m" in str(e.value)


# ---- the library file ---------------------------------------------------------------------


def test_library_schema_with_h5py_alone(sweep_a, fivelink):
    from hzdjax.collocation import TARGETS

    with h5py.File(sweep_a / "library.h5", "r") as f:
        a = f.attrs
        assert a["schema_version"] == 1 and a["robot"] == "fivelink"
        assert a["sim_model"] == str(fivelink.mjcf_path) and a["hzdjax_version"]
        assert yaml.safe_load(a["config"]) == yaml.safe_load(
            (sweep_a / "config.resolved.yaml").read_text()
        )
        assert list(a["axes"]) == ["step_length", "speed"]
        np.testing.assert_array_equal(f["axes/step_length"], [0.35, 0.45])
        np.testing.assert_array_equal(f["axes/speed"], [0.6, 0.8])
        assert sorted(f["gaits"]) == [f"g{i:05d}" for i in range(4)]
        g = f["gaits/g00003"]  # last point: step 0.45 m at 0.8 m/s
        assert [g.attrs[t] for t in TARGETS[:2]] == [0.45, 0.8]
        assert set(TARGETS) <= set(g.attrs)
        assert list(g.attrs["grid_index"]) == [1, 1]
        for k in ("message", "cost", "max_violation", "iterations", "solve_time", "T",
                  "cost_of_transport", "peak_torque"):  # fmt: skip
            assert k in g.attrs, k
        nn = 2 * INTERVALS + 1
        assert g["alpha"].shape == (4, 6)
        assert list(g["alpha"].attrs["outputs"]) == list(fivelink.actuators)
        assert g["time"].shape == (nn,)
        assert g["qpos"].shape == (nn, fivelink.sim_mj.nq)
        assert g["qvel"].shape == g["qacc"].shape == (nn, fivelink.sim_mj.nv)
        assert g["ctrl"].shape == (nn, fivelink.nu)
        assert (
            g["contact_wrench"].shape == (nn, 2) and "world" in g["contact_wrench"].attrs["frame"]
        )
        for k in ("q", "v", "a"):
            assert g[f"opt/{k}"].shape == (nn, fivelink.opt.nv)
        assert g["opt/u"].shape == (nn, fivelink.nu)
        assert g["impulse"].shape == (2,) and g["z"].ndim == 1
        # derived quantities from the opt arrays
        t, u, v = g["time"][()], g["opt/u"][()], g["opt/v"][()]
        np.testing.assert_allclose(g["ctrl"][()] * fivelink.gear, u, rtol=1e-12)
        assert g.attrs["peak_torque"] == np.abs(u).max()
        power = np.maximum(u * (v @ fivelink.B), 0).sum(1)
        mgL = fivelink.opt.total_mass * 9.81 * 0.45
        np.testing.assert_allclose(g.attrs["cost_of_transport"], np.trapezoid(power, t) / mgL)
        assert abs(g.attrs["T"] - 0.45 / 0.8) < 1e-8
        qpos, qvel = fivelink.to_sim(g["opt/q"][5], g["opt/v"][5])
        np.testing.assert_allclose(g["qpos"][5], qpos, atol=1e-12)
        np.testing.assert_allclose(g["qvel"][5], qvel, atol=1e-12)
        np.testing.assert_allclose(g["qacc"][5], (g["qvel"][6] - g["qvel"][4]) / (t[6] - t[4]))
        status = [f["gaits"][k].attrs["status"] for k in sorted(f["gaits"])]
    assert status == ["converged"] * 4
    with open(sweep_a / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == status and float(rows[3]["speed"]) == 0.8
    for what in ("status", "cost", "peak_torque"):
        assert (sweep_a / f"heatmap_{what}.png").read_bytes()[:4] == b"\x89PNG"


def test_infeasible_point_not_converged(sweep_b, capsys):
    with h5py.File(sweep_b / "library.h5", "r") as f:
        ok, far = (dict(f["gaits"][f"g{i:05d}"].attrs) for i in range(2))
    assert ok["step_length"] == 0.4 and ok["status"] == "converged"
    assert far["step_length"] == 1.5 and far["status"] != "converged"
    assert far["max_violation"] > 1e-3
    (sweep_b / "validation.csv").write_text("gait,passed\n0,true\n1,false\n")
    try:
        assert cli.main(["info", str(sweep_b)]) == 0
    finally:
        (sweep_b / "validation.csv").unlink()
    out = capsys.readouterr().out
    assert "converged" in out and far["status"] in out and "library.h5" in out
    assert "validation (pd): 1 of 2 rows passed (50.0 %)" in out


# ---- interrupt and resume -----------------------------------------------------------------


def _contents(path: Path) -> dict:
    """Every dataset and attribute of a library file but the solve times (and the output
    folder inside the stored config)."""
    out = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            for k, v in obj.attrs.items():
                if k == "config":
                    cfg = yaml.safe_load(v)
                    cfg.pop("output")
                    v = yaml.safe_dump(cfg)
                if k not in SKIP_ATTRS:
                    out[f"{name}@{k}"] = np.asarray(v).tolist()
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]

        visit("/", f)
        f.visititems(visit)
    return out


def assert_same_library(a: Path, b: Path) -> None:
    ca, cb = _contents(a), _contents(b)
    assert sorted(ca) == sorted(cb)
    for k in ca:
        if isinstance(ca[k], np.ndarray):
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)
        else:
            assert ca[k] == cb[k], k


def _interrupt_after(monkeypatch, n: int):
    """Make the n+1-th chunk solve raise KeyboardInterrupt (Ctrl-C mid-sweep)."""
    from hzdjax.sweep import backends

    real, calls = backends.solve_chunk, []

    def solve(*args, **kw):
        calls.append(1)
        if len(calls) > n:
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(backends, "solve_chunk", solve)


@needs_ipopt
def test_interrupt_then_resume_equals_uninterrupted(sweep_a, tmp_path, monkeypatch, capsys):
    with monkeypatch.context() as m:
        _interrupt_after(m, 2)
        rc, out = _sweep(tmp_path, BASE, "r")
    assert rc == 130
    assert sorted(p.name for p in (out / "chunks").iterdir()) == ["chunk_00000.npz",
                                                                  "chunk_00001.npz"]  # fmt: skip
    assert not (out / "library.h5").exists()
    capsys.readouterr()
    assert cli.main(["info", str(out)]) == 0
    assert f"no library.h5 yet (2 chunks done): resume with hzdjax sweep {out}" in (
        capsys.readouterr().out
    )
    assert cli.main(["info", str(tmp_path)]) == 2  # no sweep there: one line, no traceback
    assert "not a sweep folder" in capsys.readouterr().err
    rc, _ = _sweep(tmp_path, BASE, "r")  # again without --resume: refused, nothing touched
    err = capsys.readouterr().err
    assert rc == 2 and "--resume" in err and "2 of 4 chunks" in err
    other = _cfg(solver__max_iter=100)
    rc, _ = _sweep(tmp_path, other, "r", "--resume")  # another config: refused
    assert rc == 2 and "solver.max_iter" in capsys.readouterr().err
    # the command that info suggests: the folder's resolved config
    rc = cli.main(["sweep", str(out / "config.resolved.yaml"), "--out", str(out), "--resume"])
    assert rc == 0
    assert_same_library(sweep_a / "library.h5", out / "library.h5")


@needs_ipopt
def test_continuation_is_resume_safe(tmp_path, monkeypatch):
    """Continuation from the seed (grid centre (0, 0) of a 2 x 1 grid): the second point is
    warm-started from the first point's checkpoint, interrupted or not."""
    from hzdjax.library import GaitLibrary

    cfg = _cfg(grid={"step_length": {"values": [0.38, 0.42]}, "speed": {"values": [0.7]}},
               warm_start="continuation")  # fmt: skip
    rc, full = _sweep(tmp_path, cfg, "full")
    assert rc == 0
    with monkeypatch.context() as m:
        _interrupt_after(m, 1)
        assert _sweep(tmp_path, cfg, "cut")[0] == 130
    rc, cut = _sweep(tmp_path, cfg, "cut", "--resume")
    assert rc == 0
    assert_same_library(full / "library.h5", cut / "library.h5")
    lib = GaitLibrary.load(cut)
    with h5py.File(cut / "library.h5") as f:
        assert [f["gaits"][k].attrs["warm_start_from"] for k in sorted(f["gaits"])] == [-1, 0]
    assert list(lib.table["status"]) == ["converged"] * 2


@pytest.mark.parametrize(
    ("solver", "warm", "stream"),
    [({"backend": "jax"}, "generic", True), ({"backend": "ipopt"}, "generic", False),
     ({"backend": "jax"}, "continuation", False),
     ({"backend": "jax", "stream": False}, "generic", False)],
)  # fmt: skip
def test_stream_default_resolved(tmp_path, solver, warm, stream):
    """solver.stream left out: on in the resolved config where it applies (jax backend,
    generic warm starts), off elsewhere; given, kept."""
    from hzdjax.sweep.config import TARGETS, load_config, resolve_config

    cfg = load_config(_write(tmp_path / "s.yaml", _cfg(solver=solver, warm_start=warm)))
    defaults = {**dict.fromkeys(TARGETS, 0.1), "friction": 0.7, "objective_scale": 1e3}
    assert resolve_config(cfg, defaults).solver.stream is stream


@pytest.mark.slow
def test_stream_sweep_same_library_as_chunks(tmp_path):
    """jax backend, 2 x 2 grid in chunks of 2: with solver.stream (one batch of 2 slots
    kept full across both chunks) the library's statuses, iterations and solutions are the
    chunk-by-chunk run's; both chunks' checkpoints are written; a resume that finds one of
    them gone solves that chunk alone, to the same library, streamed or not (the setting
    does not change what a sweep computes: a resume may switch it)."""
    cfg = _cfg(solver={"backend": "jax", "max_iter": 200, "stream": False}, chunk=2)
    rc, a = _sweep(tmp_path, cfg, "chunks")
    assert rc == 0
    cfg_s = _cfg(solver={"backend": "jax", "max_iter": 200, "stream": True}, chunk=2)
    rc, b = _sweep(tmp_path, cfg_s, "stream")
    assert rc == 0 and _chunks(b) == 2

    def gaits(path):
        with h5py.File(path, "r") as f:
            return {k: (str(g.attrs["status"]), int(g.attrs["iterations"]), g["z"][()])
                    for k, g in f["gaits"].items()}  # fmt: skip

    ga, gb = gaits(a / "library.h5"), gaits(b / "library.h5")
    assert sorted(ga) == sorted(gb) and len(ga) == 4
    for k in ga:
        assert ga[k][:2] == gb[k][:2], k
        np.testing.assert_allclose(gb[k][2], ga[k][2], rtol=0, atol=1e-12, err_msg=k)
    for flags in ((cfg_s, "stream"), (cfg, "chunks")):  # resumed streamed, then chunked
        (b / "chunks" / "chunk_00001.npz").unlink()
        rc, _ = _sweep(tmp_path, flags[0], "stream", "--resume")
        assert rc == 0 and _chunks(b) == 2, flags[1]
        gc = gaits(b / "library.h5")
        for k in ga:
            assert gc[k][:2] == ga[k][:2], k
            np.testing.assert_allclose(gc[k][2], ga[k][2], rtol=0, atol=1e-12, err_msg=k)


def test_plan_waves_and_chunks():
    from hzdjax.sweep.config import SweepConfig, make_grid
    from hzdjax.sweep.runner import make_plan

    cfg = SweepConfig.model_validate(
        _cfg(
            grid={"step_length": {"linspace": [0.3, 0.5, 3]}, "speed": {"values": [0.5, 0.6, 0.7]}},
            warm_start={"mode": "continuation", "seed": [1, 1]},
            chunk=3,
        )  # fmt: skip
    )
    plan = make_plan(cfg, make_grid(cfg))
    assert [list(c) for c in plan.chunks] == [[4], [1, 3, 5], [7], [0, 2, 6], [8]]
    assert list(plan.wave) == [2, 1, 2, 1, 0, 1, 2, 1, 2]


def _chunks(out: Path) -> int:
    return len(list((out / "chunks").glob("chunk_*.npz"))) if (out / "chunks").is_dir() else 0


@pytest.mark.slow
def test_sigkill_and_resume(sweep_a, tmp_path):
    """SIGKILL the CLI at random moments (seeded) five times, then --resume: the library
    equals the uninterrupted one. Two kills land a random time (0-1 s) after a run's next
    checkpoint appears (mid-solve or mid-write of the next chunk: progress), three a random
    time into a run's start-up (loading, compiling, loading checkpoints)."""
    rng = np.random.default_rng(KILL_SEED)
    cfg = _write(tmp_path / "k.yaml", BASE)
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "hzdjax.cli", "sweep", str(cfg), "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    log = open(tmp_path / "log.txt", "ab")
    after_checkpoint = set(rng.choice(N_KILLS, size=2, replace=False).tolist())
    for k in range(N_KILLS):
        n0 = _chunks(out)
        proc = subprocess.Popen(cmd + (["--resume"] if k else []), cwd=tmp_path, env=env,
                                stdout=log, stderr=log)  # fmt: skip
        if k in after_checkpoint:
            deadline = time.monotonic() + 300
            while proc.poll() is None and _chunks(out) <= n0 and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(rng.uniform(0.0, 1.0))
        else:
            time.sleep(rng.uniform(0.5, STARTUP_S))
        assert proc.poll() is None, "the run ended before it was killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        for c in (out / "chunks").glob("chunk_*.npz"):  # every checkpoint on disk is whole
            with np.load(c) as f:
                assert f["z"].shape[0] == 1
    assert 0 < _chunks(out) < 4, "the resumed run should have chunks left to solve"
    rc = subprocess.run(cmd + ["--resume"], cwd=tmp_path, env=env, stdout=log, stderr=log)
    assert rc.returncode == 0, (tmp_path / "log.txt").read_text()
    assert not list(out.glob(".*.tmp")) and not list((out / "chunks").glob(".*.tmp"))
    assert_same_library(sweep_a / "library.h5", out / "library.h5")


# ---- queries and export ---------------------------------------------------------------------


def test_query_exact_at_grid_points_and_between(sweep_a, tmp_path):
    import hzdjax

    lib = hzdjax.GaitLibrary.load(sweep_a)
    assert len(lib) == 4 and lib.shape == (2, 2)
    for i in range(4):
        row = lib.table[i]
        q = lib.query(step_length=row["step_length"], speed=row["speed"])
        g = lib.gait(i)
        np.testing.assert_array_equal(q.alpha, g["alpha"])
        assert q.T == g["T"] and q.method == "multilinear"
    mid = lib.query(step_length=0.4, speed=0.7)
    assert mid.method == "multilinear" and len(mid.weights) == 4
    lo, hi = lib.alpha.min(0), lib.alpha.max(0)
    assert np.all(mid.alpha >= lo - 1e-15) and np.all(mid.alpha <= hi + 1e-15)
    assert lib.T.min() < mid.T < lib.T.max()
    edge = lib.query(step_length=0.4, speed=0.6)  # on an edge: two gaits
    assert sorted(edge.weights) == [0, 2]
    with pytest.raises(HzdError, match="outside the grid"):
        lib.query(step_length=0.5, speed=0.7)
    with pytest.raises(HzdError, match="missing"):
        lib.query(step_length=0.4)
    with pytest.raises(HzdError, match="not an axis"):
        lib.query(step_length=0.4, speed=0.7, cadence=2.0)
    doc = yaml.safe_load(lib.export_yaml(3, tmp_path / "gait.yaml").read_text())
    assert doc["outputs"] == list(lib.outputs) and doc["degree"] == 5
    np.testing.assert_array_equal(doc["alpha"], lib.gait(3)["alpha"])
    assert doc["T"] == lib.gait(3)["T"] and doc["phase"]["tau"] == "t / T"


def test_query_falls_back_to_converged_neighbours(sweep_b):
    from hzdjax.library import GaitLibrary

    lib = GaitLibrary.load(sweep_b)  # 0.4 m converged, 1.5 m not
    q = lib.query(step_length=0.6, speed=0.7)
    assert q.method == "inverse_distance" and q.weights == {0: 1.0}
    np.testing.assert_array_equal(q.alpha, lib.alpha[0])


def test_summary_prints_peak_device_memory(capsys):
    """The summary's peak device memory line: the peak over a device's gaits at once, where
    the backend reports one (GPU); no line where it does not (the CPU)."""
    from hzdjax.sweep.runner import SweepResult, print_summary

    r = SweepResult(Path("out"), (), {"converged": 121}, 121, 121, 60.0, 70.0, 6_050_000_000, 121)
    print_summary(None, r)
    assert "peak device memory 6.05 GB (50.0 MB a gait, 121 a device)" in capsys.readouterr().out
    print_summary(None, SweepResult(Path("out"), (), {"converged": 2}, 2, 2, 1.0, 2.0))
    assert "peak device memory" not in capsys.readouterr().out
