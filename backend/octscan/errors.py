"""The octscan exception hierarchy.

A user sees one line (``str(exc)``); a developer gets the chain (``raise ... from ...``).
"""

from __future__ import annotations


class OctscanError(Exception):
    """Base class of every error octscan raises on purpose."""


class ConfigError(OctscanError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    Attributes:
        key: dotted name of the offending key (``"path.image_points"``), or ``""`` if global.
        problem: what is wrong with it, in a few words.
    """

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)


class PathError(ConfigError):
    """The scan path cannot be built (empty, outside the image, ray missing the tissue)."""


class SolverError(OctscanError):
    """A QP could not be solved to a verified optimum; carries the problem for inspection."""

    def __init__(self, message: str, problem: object | None = None) -> None:
        self.problem = problem
        super().__init__(message)


class PerceptionError(OctscanError):
    """The images cannot give what the controller needs.

    No board in the drawing frame, an undecodable frame, markers neither seen nor predictable.
    """
