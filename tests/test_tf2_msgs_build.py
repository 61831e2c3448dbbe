"""scripts/build_tf2_msgs.sh never fails the bootstrap (issue 26 part 1, docs/tf.md "Fallback").

The real build runs in the bootstrap (about a minute); here only its decisions, which take well under a second:
up to date when the stamp matches, and the fallback when a tool is missing.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "build_tf2_msgs.sh"
#: what the script needs besides the build tools
BASICS = ["env", "bash", "cat", "sha256sum", "cut", "dirname", "mkdir", "id", "rm", "tail"]


def _bin_without_build_tools(tmp_path: Path) -> Path:
    """A PATH directory with the basic commands and this interpreter, but no cmake / make / compilers."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    for name in BASICS:
        for d in ("/usr/bin", "/bin"):
            if (Path(d) / name).exists():
                (bindir / name).symlink_to(Path(d) / name)
                break
    return bindir


def test_missing_compiler_falls_back_without_failing(tmp_path: Path) -> None:
    shadow = tmp_path / "shadow" / "tf2_msgs"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ImportError('not built')\n")  # as where tf2_msgs was never built
    prefix = tmp_path / "prefix"
    env = dict(
        os.environ, PATH=str(_bin_without_build_tools(tmp_path)), PYTHONPATH=str(shadow.parent), ROCKAR_NO_APT="1"
    )
    res = subprocess.run(
        ["bash", str(SCRIPT), "--prefix", str(prefix), "--python", sys.executable],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert "NOT built" in res.stderr and "cmake" in res.stderr and "docs/tf.md" in res.stderr
    status = (prefix / "share" / "rockar" / "tf2_msgs.status").read_text()
    assert status.startswith("unavailable: missing cmake make gcc g++")
    assert not (prefix / "share" / "tf2_msgs").exists()  # nothing half-installed


def test_up_to_date_build_is_skipped() -> None:
    """The venv's own build (made by the bootstrap) is recognised by its stamp: no tool, no rebuild."""
    stamp = Path(sys.prefix) / "share" / "tf2_msgs" / "rockar-build.sha256"
    if not stamp.is_file():
        pytest.skip("the bootstrap did not build tf2_msgs on this machine (see .venv/share/rockar/tf2_msgs.status)")
    res = subprocess.run(
        ["bash", str(SCRIPT), "--prefix", sys.prefix, "--check"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 0 and "up to date" in res.stderr, res.stderr
