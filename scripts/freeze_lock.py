"""Write requirements.lock from the running venv (run with .venv/bin/python).

The ROS wheels carry nested ``*.egg-info`` metadata (e.g. ``action_msgs``) that
``pip freeze`` lists but PyPI does not serve; only real ``.dist-info``
distributions are pinned here.
"""

import importlib.metadata as md
from pathlib import Path

SKIP = {"pip", "setuptools"}


def main() -> None:
    pins = set()
    for dist in md.distributions():
        path = str(getattr(dist, "_path", ""))
        name = dist.metadata["Name"]
        if not path.endswith(".dist-info") or name in SKIP or name.startswith("rock_"):
            continue
        pins.add(f"{name}=={dist.version}")
    header = [
        "# Pinned runtime + dev dependencies of RockAR (Python 3.11/3.12, x86_64 Linux).",
        "# Regenerate from a working .venv with scripts/freeze_lock.py.",
    ]
    lines = header + sorted(pins, key=str.lower)
    Path(__file__).resolve().parent.parent.joinpath("requirements.lock").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
