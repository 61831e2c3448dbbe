"""Package names resolved on first use (PEP 562), so importing a package loads only what its user needs.

A package's ``__init__`` maps each public name to the module that defines it and sets
``__getattr__ = lazy_names(__name__, {...}, globals())``; it imports those modules under ``TYPE_CHECKING``
for type checkers. Used where one cheap user of a package would otherwise pay for its heavy parts (numba /
LLVM, OpenCV, matplotlib: docs/PERFORMANCE.md, "Weight of the graph").
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_names(package: str, names: Mapping[str, str], namespace: dict[str, Any]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package``: ``names[name]`` is the module defining ``name`` (absolute, or
    relative to ``package`` when it starts with a dot), imported on first use; the value is then kept in
    ``namespace`` (the package's ``globals()``), so later lookups are plain attribute reads."""

    def __getattr__(name: str) -> Any:
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(names[name], package), name)
        namespace[name] = value
        return value

    return __getattr__
