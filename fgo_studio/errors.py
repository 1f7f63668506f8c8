"""The one base exception of FGO Studio and its few specialisations.

Every error raised on bad input (a file, a socket message, a form value, a checkpoint, a
config) derives from :class:`FGOStudioError`, so entry points can catch it, print the message
and exit cleanly instead of showing a traceback. Messages say what was expected, what was
found, and what to do next.
"""

from __future__ import annotations


class FGOStudioError(Exception):
    """Base class of every error FGO Studio raises on bad input."""


class ConfigError(FGOStudioError, ValueError):
    """An invalid configuration value. Also a ``ValueError`` (lerobot style)."""


class ObservationError(FGOStudioError, ValueError):
    """An observation is missing a key, has the wrong shape, or holds NaN/inf."""


class CheckpointError(FGOStudioError):
    """A checkpoint file is missing, corrupt, or of an unknown format."""


class DatasetError(FGOStudioError):
    """A dataset is missing, malformed, or inconsistent."""
