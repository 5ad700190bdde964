"""Hybrid Zero Dynamics: Bezier virtual constraints, phase variable, outputs, controller."""

from hzdjax.hzd.curves import basis, basis_derivative, bezier, fit

__all__ = ["basis", "basis_derivative", "bezier", "fit"]
