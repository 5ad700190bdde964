"""User-facing errors: each names the file, the field (or element) and the problem.

The CLI prints ``str(err)`` as one line and exits with status 2; nothing is raised as a
traceback for a user's mistake.
"""

from __future__ import annotations


class HzdError(Exception):
    """A user error: bad asset, robot.yaml, sweep config or command-line input."""

    def __init__(self, file: object, field: str, problem: str):
        self.file = str(file) if file is not None else "<input>"
        self.field = field
        self.problem = problem
        super().__init__(f"{self.file}: {field}: {problem}")


class ModelError(HzdError):
    """An MJCF feature or value hzdjax cannot use."""


class RobotError(HzdError):
    """A robot.yaml problem."""


class ConfigError(HzdError):
    """A sweep-config problem."""
