"""Validation of gaits in simulation: the sim model's initial state of a gait, an HZD output
tracking controller (PD + feedforward, touchdown detection, mirrored stance switching),
batched MJX rollouts under perturbations (and the same loop on MuJoCo C), per-rollout
metrics, and Floquet multipliers of the closed-loop step-to-step map on the opt model.

The functions named like their modules are not re-exported (they would shadow the modules):
``hzdjax.sim.control.control``, ``hzdjax.sim.floquet.floquet``,
``hzdjax.sim.metrics.metrics``."""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):  # mjx prints "Failed to import warp" (its
    from mujoco import mjx  # noqa: F401          optional Warp backend, unused here) on import

from hzdjax.sim.control import (  # noqa: E402
    ControlConfig,
    ControlInfo,
    Controller,
    ControlParams,
    ControlState,
    Sensed,
    control_params,
    make_controller,
)
from hzdjax.sim.floquet import Floquet, return_map
from hzdjax.sim.initial import InitialState, initial_state
from hzdjax.sim.metrics import Metrics, MetricsConfig, batch_metrics
from hzdjax.sim.rollout import (
    Events,
    Log,
    Perturbation,
    Rollout,
    SimSetup,
    make_rollout,
    nominal,
    rollout_c,
    setup,
    stack,
)

__all__ = [
    "ControlConfig",
    "ControlInfo",
    "ControlParams",
    "ControlState",
    "Controller",
    "Events",
    "Floquet",
    "InitialState",
    "Log",
    "Metrics",
    "MetricsConfig",
    "Perturbation",
    "Rollout",
    "Sensed",
    "SimSetup",
    "batch_metrics",
    "control_params",
    "initial_state",
    "make_controller",
    "make_rollout",
    "nominal",
    "return_map",
    "rollout_c",
    "setup",
    "stack",
]
