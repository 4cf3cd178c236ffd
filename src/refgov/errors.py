"""Project exceptions.

Every validation failure raises a subclass of :class:`RefgovError` whose message names
the offending value and what was expected. The CLI turns them into one line on stderr
and exit code 2.
"""

from __future__ import annotations


class RefgovError(Exception):
    """Base class of every refgov error."""


class ConfigError(RefgovError, ValueError):
    """A setting (scenario, target, duration, gain, ...) is malformed or out of range."""


class ModelError(RefgovError, ValueError):
    """The MJCF model is missing, does not compile, or lacks what refgov needs."""


class CallbackError(RefgovError, RuntimeError):
    """The process-global MuJoCo control callback is in an unexpected state."""


class OutputError(RefgovError, OSError):
    """A run directory cannot be written."""
