"""Loading RockAR's C kernels (CPython extension modules built from ``*.c`` beside their Python modules).

Every ``*.c`` file under a workspace package (``rock_tracking/**/NAME.c``) is compiled by that package's
``setup.py`` into the extension module of the same dotted name, in place, when ``./scripts/bootstrap.sh``
installs the package (pip's editable install, or ``colcon build``). The kernels take numpy arrays through the
buffer protocol (C-contiguous, dtype checked by their Python wrappers), so they need neither numpy's C headers
nor numba / LLVM at run time (issue 28 §2: numba costs ~150 MB of resident memory per process).

:func:`load` imports one and turns a missing or stale build into an error that names the fix.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path
from types import ModuleType

FIX = "run ./scripts/bootstrap.sh (it compiles the C kernels; needs gcc and the Python headers)"


class NativeBuildError(ImportError):
    """A C kernel module is not built, or older than its source."""


def load(name: str) -> ModuleType:
    """Import the C extension ``name`` (dotted); :class:`NativeBuildError` says which and how to build it when it
    is missing or when its ``.c`` source is newer than the built library (an edited source not rebuilt)."""
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            raise
        raise NativeBuildError(f"the C kernels {name} are not built: {FIX}") from exc
    built = getattr(module, "__file__", None)
    if built:
        source = Path(built).parent / (name.rsplit(".", 1)[-1] + ".c")
        if source.exists() and source.stat().st_mtime > Path(built).stat().st_mtime + 1.0:
            raise NativeBuildError(f"the C kernels {name} ({built}) are older than their source {source}: {FIX}")
    return module
