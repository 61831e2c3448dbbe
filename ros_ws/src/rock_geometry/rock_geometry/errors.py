"""Named errors shared by the RockAR packages.

Input validation raises these (never ``assert``, which vanishes under
``python -O``).  Messages name the file or topic, the offending value and the
fix.
"""


class RockARError(Exception):
    """Base class of every error RockAR raises on purpose."""


class ConversionError(RockARError, ValueError):
    """A ROS message cannot be converted to or from numpy (bad layout, size, encoding)."""


class FormatVersionError(RockARError, ValueError):
    """A versioned file has a missing or unsupported ``format_version``."""


class ConfigError(RockARError, ValueError):
    """A configuration file or parameter is invalid."""
