"""Gait switching: a speed schedule over a two-gait five-link library, followed step by step
in MJX (hzdjax simulate); the blending and parsing helpers; bad input."""

from __future__ import annotations

import csv
import importlib.util

import numpy as np
import pytest
import yaml

from hzdjax import cli
from hzdjax.collocation import Gait
from hzdjax.errors import ConfigError
from hzdjax.sim.schedule import SCHEDULE, blend_gaits, parse_speeds, simulate_schedule

CFG = {
    "robot": "fivelink",
    "grid": {"step_length": {"values": [0.4]}, "speed": {"values": [0.6, 0.8]}},
    "collocation": {"intervals": 10},  # as the other tests: shared compiled programs
    "solver": {"backend": "ipopt", "max_iter": 300},
    "chunk": 2,
}
STEPS = 8


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    if importlib.util.find_spec("cyipopt") is None:
        pytest.skip("cyipopt (the ipopt backend) missing")
    from hzdjax.sweep.runner import run_sweep

    tmp = tmp_path_factory.mktemp("schedule")
    path = tmp / "two.yaml"
    path.write_text(yaml.safe_dump(CFG, sort_keys=False))
    res = run_sweep(path, out=tmp / "two", progress=False)
    assert res.counts.get("converged") == 2, res.counts
    return res.out


def test_speed_ramp_followed(library):
    r = simulate_schedule(library, speeds=(0.6, 0.8), steps=STEPS)
    np.testing.assert_allclose(r.targets[:, 1], np.linspace(0.6, 0.8, STEPS))
    assert r.steps_walked == STEPS and not r.fell
    # every step after the first within 10 % of its target speed
    assert np.all(np.abs(r.speed_error[1:]) <= 0.10), r.speed_error
    assert r.passed
    # T of the blended gaits: L / v at the grid's ends, between them inside
    assert r.T[0] == pytest.approx(0.4 / 0.6, rel=1e-6)
    assert r.T[-1] == pytest.approx(0.4 / 0.8, rel=1e-6)
    assert np.all(np.diff(r.T) < 0)
    with open(r.csv, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == STEPS and list(rows[0])[:3] == ["step", "step_length", "speed"]


def test_cli_simulate_and_bad_input(library, capsys):
    # the schedule above again: its rollout is already compiled (hzdjax.sim.schedule._rollout)
    argv = ["simulate", str(library), "--speeds", "0.6:0.8", "--steps", str(STEPS)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert SCHEDULE in out and "measured" in out
    assert cli.main(["simulate", str(library), "--speeds", "0.2:0.8"]) == 2
    err = capsys.readouterr().err
    assert "0.2" in err and "outside the grid" in err and "Traceback" not in err
    assert cli.main(["simulate", str(library / "nope")]) == 2


def _gait(c: float) -> Gait:
    a = np.full((3, 2), c)
    return Gait(t=np.linspace(0, c, 3), q=a, v=a, a=a, u=a, lam_c=a, lam_l=a[:, :0], T=c,
                alpha=np.full((2, 6), c), impulse=np.full(2, c))  # fmt: skip


def test_blend_gaits_is_the_weighted_sum():
    g = blend_gaits([_gait(1.0), _gait(3.0)], [0.25, 0.75])
    assert g.T == pytest.approx(2.5) and isinstance(g.T, float)
    np.testing.assert_allclose(g.q, 2.5)
    np.testing.assert_allclose(g.alpha, 2.5)
    assert g.lam_l.shape == (3, 0)


@pytest.mark.parametrize("text", ["0.3", "a:b", "0.3:-1", "0:0.5", "nan:1"])
def test_parse_speeds_rejects(text):
    with pytest.raises(ConfigError, match="--speeds"):
        parse_speeds(text)


def test_parse_speeds():
    assert parse_speeds("0.3:0.8") == (0.3, 0.8)
