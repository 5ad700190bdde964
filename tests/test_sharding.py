"""Scale-out: a sweep's chunks split over 4 (forced host) CPU devices give the one-device
library; chunks split over 2 processes sharing the output folder give the one-process
library; bad --devices values."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap

import pytest
import yaml

from hzdjax import cli

GRID = {"step_length": {"values": [0.35, 0.45]}, "speed": {"values": [0.6, 0.8]}}


def _config(tmp_path, name, **kw):
    cfg = {"robot": "fivelink", "grid": GRID, "collocation": {"intervals": 4}, **kw}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def _run(script: str, env_extra: dict, timeout: int = 1500) -> str:
    env = dict(os.environ)
    env.update(env_extra)
    r = subprocess.run([sys.executable, "-c", script], env=env,
                       capture_output=True, text=True, timeout=timeout)  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


_COMPARE = """
import json, h5py, numpy as np
def gaits(path):
    with h5py.File(path, "r") as f:
        return {k: (str(g.attrs["status"]), int(g.attrs["iterations"]), np.asarray(g["z"]))
                for k, g in f["gaits"].items()}
a, b = gaits(A), gaits(B)
assert sorted(a) == sorted(b)
out = {"n": len(a), "status": [a[k][0] for k in sorted(a)],
       "same_status": all(a[k][0] == b[k][0] for k in a),
       "same_iterations": all(a[k][1] == b[k][1] for k in a),
       "max_dz": max(float(np.abs(a[k][2] - b[k][2]).max()) for k in a)}
print("RESULT", json.dumps(out))
"""


def _result(stdout: str) -> dict:
    line = next(ln for ln in stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


@pytest.mark.slow
def test_four_devices_same_library_as_one(tmp_path):
    """jax backend, a 2 x 2 grid in one chunk: on 1 device, then split over 4 (one point
    each, shard_map); same statuses and iterations, solutions equal to 1e-12."""
    cfg = _config(tmp_path, "grid", solver={"backend": "jax", "max_iter": 200}, chunk=4)
    one, four = tmp_path / "one", tmp_path / "four"
    script = f"""
    import jax
    assert len(jax.devices()) == 4, jax.devices()
    from hzdjax.sweep.runner import run_sweep
    run_sweep({str(cfg)!r}, out={str(one)!r}, devices=1, progress=False)
    run_sweep({str(cfg)!r}, out={str(four)!r}, devices=4, progress=False)
    A, B = {str(one / "library.h5")!r}, {str(four / "library.h5")!r}
    """
    script = textwrap.dedent(script) + _COMPARE
    flags = os.environ.get("XLA_FLAGS", "--xla_backend_optimization_level=0")
    res = _result(_run(script, {"XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count=4",
                                "JAX_PLATFORMS": "cpu"}))  # fmt: skip
    assert res["n"] == 4 and res["status"] == ["converged"] * 4
    assert res["same_status"] and res["same_iterations"]
    assert res["max_dz"] <= 1e-12


@pytest.mark.slow
def test_two_processes_same_library_as_one(tmp_path):
    """ipopt backend, 4 chunks of one gait: process 1 of 2 solves chunks 1 and 3, process 0
    chunks 0 and 2 and merges; the library equals a one-process run's."""
    if importlib.util.find_spec("cyipopt") is None:
        pytest.skip("cyipopt missing")
    cfg = _config(tmp_path, "grid", solver={"backend": "ipopt", "max_iter": 300}, chunk=1)
    single, shared = tmp_path / "single", tmp_path / "shared"
    worker = """
    import sys
    from hzdjax.sweep.runner import run_sweep
    r = run_sweep(sys.argv[1], out=sys.argv[2], process=(int(sys.argv[3]), 2), progress=False)
    print("FILES", len(r.files))
    """
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(worker), str(cfg),
                               str(shared), str(r)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for r in (1, 0)]  # fmt: skip
    outs = [p.communicate(timeout=1500) for p in procs]
    for p, (o, e) in zip(procs, outs, strict=True):
        assert p.returncode == 0, o[-2000:] + e[-2000:]
    assert "FILES 0" in outs[0][0] and "FILES 0" not in outs[1][0]  # rank 0 wrote the library
    script = f"""
    from hzdjax.sweep.runner import run_sweep
    run_sweep({str(cfg)!r}, out={str(single)!r}, progress=False)
    A, B = {str(single / "library.h5")!r}, {str(shared / "library.h5")!r}
    """
    script = textwrap.dedent(script) + _COMPARE
    res = _result(_run(script, {"JAX_PLATFORMS": "cpu"}))
    assert res["n"] == 4 and res["same_status"] and res["same_iterations"]
    assert res["max_dz"] <= 1e-9


@pytest.mark.parametrize("value", ["x", "0", "99"])
def test_bad_devices(tmp_path, capsys, value):
    cfg = _config(tmp_path, "bad", solver={"backend": "jax"})
    assert cli.main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--devices", value]) == 2
    err = capsys.readouterr().err
    assert "devices" in err and value in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
