"""Solver results: a status enum shared by every backend, and the Solution record."""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np


class Status(enum.IntEnum):
    CONVERGED = 0
    ACCEPTABLE = 1  # converged to the acceptable (looser) tolerance only
    INFEASIBLE = 2  # locally infeasible: the constraints cannot be met near here
    MAX_ITERATIONS = 3
    NON_FINITE = 4  # a NaN or Inf appeared
    FAILED = 5  # any other failure (restoration failed, step too small, ...)

    @property
    def word(self) -> str:
        return self.name.lower()


class Solution(NamedTuple):
    z: np.ndarray  # primal solution (flat)
    y: np.ndarray  # constraint multipliers
    status: Status
    message: str
    iterations: int
    objective: float
    max_violation: float  # constraints and variable bounds, unscaled
    solve_time: float  # seconds (wall), excluding compilation where measurable


def max_violation(c, cl, cu, z, zl, zu) -> float:
    c, z = np.asarray(c), np.asarray(z)
    v = np.concatenate([np.maximum(cl - c, 0), np.maximum(c - cu, 0),
                        np.maximum(zl - z, 0), np.maximum(z - zu, 0)])  # fmt: skip
    return float(np.max(v)) if v.size else 0.0
