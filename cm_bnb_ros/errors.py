"""The package's error hierarchy.

Every error raised on purpose by cm_bnb_ros derives from :class:`CmBnbError`, so a caller
can catch the package's errors without catching programming errors. Errors about bad
input also derive from :class:`ValueError` so that generic callers keep working.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

__all__ = [
    "CmBnbError",
    "InputError",
    "ConfigError",
    "DecodeError",
    "BagError",
    "SolverError",
]


_PLACEHOLDER = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")


class CmBnbError(Exception):
    """Base class of every error cm_bnb_ros raises on purpose."""


class InputError(CmBnbError, ValueError):
    """Input data (events, calibration, files) is malformed or out of range."""


class ConfigError(CmBnbError, ValueError):
    """A parameter or configuration value is invalid.

    Args:
        detail: what is wrong; with ``key``, the text that follows the setting's name
            (e.g. ``"must be > 0 seconds; got -1"``); another setting it names is written
            ``{its_key}`` (an identifier in braces) so that front ends rename it too.
        key: the setting's key in the config object that owns the check (e.g.
            ``"time_limit_s"`` of :class:`~cm_bnb_ros.pipeline.solving.SolveSettings`),
            or None. Front ends name the setting their own way with :meth:`renamed`
            (the node: its parameter; ``cm-bnb``: its option).

    ``str(error)`` is ``"<key> <detail>"`` (or ``detail`` alone without a key).
    """

    def __init__(self, detail: str, key: str | None = None) -> None:
        self.detail = str(detail)
        self.key = key
        super().__init__(self._text({}))

    def _text(self, names: Mapping[str, str]) -> str:
        # other settings named in the detail: "{rel_tol}"
        detail = _PLACEHOLDER.sub(lambda m: names.get(m.group(1), m.group(1)), self.detail)
        if self.key is None:
            return detail
        return f"{names.get(self.key, self.key)} {detail}"

    def renamed(self, names: Mapping[str, str]) -> str:
        """The message with every setting named as ``names`` says: the key, and any other
        setting the detail names as ``{key}`` (unchanged where ``names`` lacks it)."""
        return self._text(names)


class DecodeError(InputError):
    """An event packet cannot be decoded (truncated, invalid word, unknown encoding)."""


class BagError(InputError):
    """A bag file cannot be opened or read, or lacks a requested topic."""


class SolverError(CmBnbError, RuntimeError):
    """The solver was asked for something it cannot do."""
