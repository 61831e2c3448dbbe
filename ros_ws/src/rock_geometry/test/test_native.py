"""The C kernels' loader: every ``*.c`` of a workspace package is built and importable, and a missing or stale
build is an error that names the fix (``rock_geometry.native``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from rock_geometry import native

SRC = Path(__file__).resolve().parents[2]


def _sources() -> list[Path]:
    return sorted(p for p in SRC.glob("*/*/**/*.c") if "tf2_msgs" not in p.parts and "build" not in p.parts)


@pytest.mark.parametrize("source", _sources(), ids=lambda p: p.stem)
def test_every_c_source_is_built_and_loads(source: Path) -> None:
    package_root = source.relative_to(SRC).parts[0]
    dotted = ".".join(source.relative_to(SRC / package_root).with_suffix("").parts)
    module = native.load(dotted)
    assert Path(module.__file__ or "").parent == source.parent


def test_a_missing_build_names_the_fix() -> None:
    with pytest.raises(native.NativeBuildError, match=r"not built: run \./scripts/bootstrap\.sh"):
        native.load("rock_geometry._no_such_kernels")


def test_a_stale_build_names_the_fix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = tmp_path / "stalepkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "_k.py").write_text("VALUE = 1\n")  # stands in for the built library
    (pkg / "_k.c").write_text("/* edited after the build */\n")
    old = (pkg / "_k.py").stat().st_mtime - 60
    os.utime(pkg / "_k.py", (old, old))
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        with pytest.raises(native.NativeBuildError, match="older than their source"):
            native.load("stalepkg._k")
    finally:
        sys.modules.pop("stalepkg._k", None)
        sys.modules.pop("stalepkg", None)
