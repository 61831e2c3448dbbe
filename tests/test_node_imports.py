"""Each node process imports only the heavy libraries it uses (issue 28 §2: the weight of the graph).

numba (+ llvmlite, ~125 MB of RSS), Open3D (~230 MB), OpenCV (~35 MB) and scipy.spatial (~40 MB) are loaded
once per process that imports them; the nodes below never call them, so importing their module, and for
the map server reading its layers, must not load them (docs/PERFORMANCE.md, "Weight of the graph").
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("numba", "llvmlite", "open3d", "cv2", "scipy", "matplotlib", "trimesh")

#: node module -> the heavy libraries it may import (it uses them)
NODES = {
    "rock_tracking.nodes.topic_monitor": (),
    "rock_tracking.nodes.tf_publisher": (),
    "rock_tracking.nodes.player": (),
    "rock_tracking.nodes.recorder": (),
    "rock_susceptibility.nodes.map_server": (),
    "rock_tracking.nodes.overlay_renderer": ("numba", "llvmlite", "cv2", "scipy"),  # scipy: numba loads its core
}


def _loaded(code: str) -> list[str]:
    """The HEAVY top-level packages loaded after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return [m for m in json.loads(out.stdout.strip().splitlines()[-1]) if m in HEAVY]


@pytest.mark.parametrize("module", sorted(NODES))
def test_node_module_imports_only_what_it_uses(module: str) -> None:
    extra = set(_loaded(f"import {module}")) - set(NODES[module])
    assert not extra, f"importing {module} loads {sorted(extra)}: import them lazily where they are used"


def test_scipy_loaded_by_the_renderer_is_numba_s_core_only() -> None:
    probe = "import rock_tracking.nodes.overlay_renderer\nimport sys\nassert 'scipy.spatial' not in sys.modules"
    subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)


def test_map_server_reads_its_layers_without_numba(tmp_path: Path) -> None:
    """The map server's layer reading (PLY through trimesh) loads no numba: only subsampling needs it."""
    code = (
        "import numpy as np\n"
        "from rock_susceptibility.cloud_io import read_cloud, write_ply\n"
        f"p = {str(tmp_path / 'c.ply')!r}\n"
        "write_ply(p, np.random.default_rng(0).random((50, 3)))\n"
        "assert len(read_cloud(p).xyz) == 50"
    )
    assert "numba" not in _loaded(code)
