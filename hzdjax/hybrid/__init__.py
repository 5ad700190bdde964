"""Hybrid model of walking: stance contact, wrench cones, impact map, relabelling, guard."""

from hzdjax.hybrid.contact import (
    FootState,
    contact_rows,
    foot_state,
    n_cone_rows,
    rotation_error,
    wrench_cone,
)
from hzdjax.hybrid.impact import Impact, horizontal_base, impact_jacobian, impact_map, relabel

__all__ = [
    "FootState",
    "Impact",
    "contact_rows",
    "foot_state",
    "horizontal_base",
    "impact_jacobian",
    "impact_map",
    "n_cone_rows",
    "relabel",
    "rotation_error",
    "wrench_cone",
]
