"""Solvers for the gait NLP: the IPOPT reference backend (and the batched JAX solver)."""

from hzdjax.solver.results import Solution, Status, max_violation

__all__ = ["Solution", "Status", "max_violation"]
