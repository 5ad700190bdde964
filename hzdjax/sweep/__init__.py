"""Sweeps: a YAML config -> a grid of gaits solved in checkpointed chunks -> a gait library.

from hzdjax.sweep import run_sweep
result = run_sweep("sweeps/quickstart.yaml", out="runs/quickstart")
"""

from hzdjax.sweep.config import Grid, SweepConfig, load_config
from hzdjax.sweep.runner import SweepResult, run_sweep

__all__ = ["Grid", "SweepConfig", "SweepResult", "load_config", "run_sweep"]
