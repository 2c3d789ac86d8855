"""The package's error hierarchy.

Every error raised on purpose by cm_bnb_ros derives from :class:`CmBnbError`, so a caller
can catch the package's errors without catching programming errors. Errors about bad
input also derive from :class:`ValueError` so that generic callers keep working.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = [
    "CmBnbError",
    "InputError",
    "ConfigError",
    "DecodeError",
    "BagError",
    "SolverError",
]


class CmBnbError(Exception):
    """Base class of every error cm_bnb_ros raises on purpose."""


class InputError(CmBnbError, ValueError):
    """Input data (events, calibration, files) is malformed or out of range."""


class ConfigError(CmBnbError, ValueError):
    """A parameter or configuration value is invalid.

    Args:
        detail: what is wrong; with ``key``, the text that follows the setting's name
            (e.g. ``"must be > 0 seconds; got -1"``).
        key: the setting's key in the config object that owns the check (e.g.
            ``"time_limit_s"`` of :class:`~cm_bnb_ros.pipeline.solving.SolveSettings`),
            or None. Front ends name the setting their own way with :meth:`renamed`
            (the node: its parameter; ``cm-bnb``: its option).

    ``str(error)`` is ``"<key> <detail>"`` (or ``detail`` alone without a key).
    """

    def __init__(self, detail: str, key: str | None = None) -> None:
        self.detail = str(detail)
        self.key = key
        super().__init__(f"{key} {self.detail}" if key else self.detail)

    def renamed(self, names: Mapping[str, str]) -> str:
        """The message with the setting named as ``names[key]`` says (unchanged when the
        key is absent from ``names`` or there is no key)."""
        if self.key is None or self.key not in names:
            return str(self)
        return f"{names[self.key]} {self.detail}"


class DecodeError(InputError):
    """An event packet cannot be decoded (truncated, invalid word, unknown encoding)."""


class BagError(InputError):
    """A bag file cannot be opened or read, or lacks a requested topic."""


class SolverError(CmBnbError, RuntimeError):
    """The solver was asked for something it cannot do."""
