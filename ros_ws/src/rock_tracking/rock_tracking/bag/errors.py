"""The error every bag function raises on a bad bag or a bad argument."""

from __future__ import annotations

from rock_geometry.errors import RockARError


class BagError(RockARError, ValueError):
    """A bag cannot be written or read: the message names the file and what is wrong."""
