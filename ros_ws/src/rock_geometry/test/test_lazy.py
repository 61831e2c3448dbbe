"""rock_geometry.lazy: a package's names imported on first use, its submodules still importable."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def test_names_load_their_module_on_first_use_only(tmp_path: Path) -> None:
    pkg = tmp_path / "lazypkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "from rock_geometry.lazy import lazy_names\n"
        "__getattr__ = lazy_names(__name__, {'Heavy': '.heavy', 'dumps': 'json'}, globals())\n"
    )
    (pkg / "heavy.py").write_text("class Heavy:\n    pass\n")
    (pkg / "other.py").write_text("X = 1\n")
    code = (
        "import sys\nimport lazypkg\n"
        "assert 'lazypkg.heavy' not in sys.modules\n"
        "from lazypkg import Heavy\n"
        "assert 'lazypkg.heavy' in sys.modules and lazypkg.__dict__['Heavy'] is Heavy\n"
        "import json\nassert lazypkg.dumps is json.dumps\n"
        "from lazypkg import other\nassert other.X == 1\n"
        "try:\n    lazypkg.missing\nexcept AttributeError as e:\n    print(e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "module 'lazypkg' has no attribute 'missing'"
