"""hzdjax validate: a one-gait five-link library rolled out in MJX, unperturbed and pushed;
validation.csv, heatmaps, hzdjax info, bad input (exit 2, one line)."""

from __future__ import annotations

import csv
import importlib.util

import pytest
import yaml

from hzdjax import cli
from hzdjax.errors import ConfigError
from hzdjax.sim.validate import VALIDATION, parse_perturbation, validate

INTERVALS = 10  # as tests/test_sweep.py and the quickstart: shared compiled programs
STEPS = 6  # the push at 1.2 s fells the walker before its 6th touchdown
PUSH = "push:150,0,0@1.2:0.2"  # test_sim: a 150 N, 0.2 s push at 1.2 s fells the walker
CFG = {
    "robot": "fivelink",
    "grid": {"step_length": {"values": [0.4]}, "speed": {"values": [0.8]}},
    "collocation": {"intervals": INTERVALS},
    "solver": {"backend": "ipopt", "max_iter": 300},
    "chunk": 1,
}
COLUMNS = [
    "gait",
    "step_length",
    "speed",
    "perturbation",
    "phase",
    "survived_steps",
    "mean_speed",
    "speed_error",
    "step_length_error",
    "rms_tracking",
    "saturated_fraction",
    "slip",
    "fall_time",
    "passed",
    "failure",
]


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """A 1-gait library (IPOPT sweep) in a temp folder."""
    if importlib.util.find_spec("cyipopt") is None:
        pytest.skip("cyipopt (the ipopt backend) missing")
    from hzdjax.sweep.runner import run_sweep

    tmp = tmp_path_factory.mktemp("validate")
    path = tmp / "one.yaml"
    path.write_text(yaml.safe_dump(CFG, sort_keys=False))
    res = run_sweep(path, out=tmp / "one", progress=False)
    assert res.counts.get("converged") == 1, res.counts
    return res.out


@pytest.fixture(scope="module")
def validated(library):
    """The expensive part: one batched MJX rollout of 1 gait x 2 perturbations (CLI). With
    the sweep ~4 min on a 2-core CPU (mostly compilation): its tests are marked slow."""
    rc = cli.main(["validate", str(library), "--steps", str(STEPS), "--perturb", "none", PUSH])
    assert rc == 0
    with open(library / VALIDATION, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_csv_rows_and_columns(library, validated):
    assert list(validated[0]) == COLUMNS
    assert [r["perturbation"] for r in validated] == ["none", PUSH]
    assert {r["phase"] for r in validated} == {"state"}  # the PD controller's default
    assert {r["gait"] for r in validated} == {"g00000"}
    assert float(validated[0]["step_length"]) == 0.4 and float(validated[0]["speed"]) == 0.8
    for name in ("heatmap_pass_rate.png", "heatmap_speed_error.png"):
        assert (library / name).stat().st_size > 0
    assert not list(library.glob(".*.tmp"))


@pytest.mark.slow
def test_unperturbed_walks_push_falls(validated):
    none, push = validated
    assert int(none["survived_steps"]) >= STEPS
    assert none["passed"] == "True", none
    assert abs(float(none["speed_error"])) <= 0.1
    assert int(push["survived_steps"]) < int(none["survived_steps"])
    assert push["passed"] == "False"
    assert none["failure"] == "" and none["fall_time"] == "inf"
    assert push["failure"].startswith(f"fell after {push['survived_steps']} steps at t = ")
    assert float(push["fall_time"]) > 1.2  # after the push at 1.2 s


@pytest.mark.slow
def test_info_shows_pass_rate(library, validated, capsys):
    assert cli.main(["info", str(library)]) == 0
    out = capsys.readouterr().out
    assert "validation.csv" in out
    assert "validation (pd): 1 of 2" in out and "50.0 %" in out
    assert "failures: 1 fell (" in out


def test_failure_summary_counts_kinds():
    from hzdjax.sim.validate import failure_kind, failure_summary

    rows = [{"failure": t} for t in (
        "", "fell after 3 steps at t = 2.10 s (torso tilted)", "speed low by 12%",
        "fell after 5 steps at t = 3.00 s (torso tilted)", "only 7 touchdowns in the rollout",
        "fell after 1 steps at t = 0.80 s (non-foot contact)", "speed high by 30%",
    )]  # fmt: skip
    assert failure_kind(rows[1]["failure"]) == "fell (torso tilted)"
    assert failure_kind("") == ""
    assert failure_summary(rows) == ("2 fell (torso tilted), 1 speed low, 1 too few touchdowns, "
                                     "1 fell (non-foot contact), 1 speed high")  # fmt: skip
    assert failure_summary(rows[:1]) == ""


@pytest.mark.parametrize(
    "spec",
    ["push:150,0@1.2:0.2", "push:1,2,3@1:0", "mass:-1", "mass:x", "friction:", "kick:3", ""],
)
def test_bad_perturb_exits_2(tmp_path, spec, capsys):
    assert cli.main(["validate", str(tmp_path), "--perturb", spec]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "--perturb" in err and repr(spec) in err


@pytest.mark.parametrize(
    ("flag", "value", "kwarg"),
    [("--controller", "lqr", "controller"), ("--placement-law", "capture", "placement_law")],
)
def test_bad_choice_exits_2(tmp_path, flag, value, kwarg, capsys):
    with pytest.raises(SystemExit) as e:  # argparse's choices
        cli.main(["validate", str(tmp_path), flag, value])
    assert e.value.code == 2 and value in capsys.readouterr().err
    with pytest.raises(ConfigError, match=flag):
        validate(tmp_path, **{kwarg: value})
    assert not (tmp_path / VALIDATION).exists()


@pytest.mark.parametrize(
    ("flag", "value"),
    [("--placement-gain", "-0.1"), ("--placement-integral", "-1"),
     ("--placement-integral", "3"), ("--placement-integral", "nan")],
)  # fmt: skip
def test_bad_placement_exits_2(tmp_path, flag, value, capsys):
    assert cli.main(["validate", str(tmp_path), "--controller", "wbc", flag, value]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and value in err
    assert not (tmp_path / "validation_wbc.csv").exists()


def test_parse_perturbation():
    assert parse_perturbation("none").kw == {}
    assert parse_perturbation(PUSH).kw == {
        "push": [150.0, 0.0, 0.0],
        "push_start": 1.2,
        "push_duration": 0.2,
    }
    assert parse_perturbation("mass:1.1").kw == {"mass_scale": 1.1}
    assert parse_perturbation("friction:0.5").kw == {"friction_scale": 0.5}
    with pytest.raises(ConfigError, match="given twice"):
        validate(".", perturbations=("none", "none"))


def test_missing_folder_or_library_exits_2(tmp_path, capsys):
    assert cli.main(["validate", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nope" in err
    assert cli.main(["validate", str(tmp_path)]) == 2  # a folder without library.h5
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "library" in err
    assert not (tmp_path / VALIDATION).exists()
