"""``camera_info_url`` as camera_info_manager (usb_cam) reads and writes it, without rclpy.

Supported forms: ``file:///absolute/path.yaml`` and ``package://PKG/relative/path.yaml`` (PKG's share
directory: the ament index, or the source directory of RockAR's editable packages); ``${NAME}`` in the
URL is replaced by the camera name, as camera_info_manager does.  The file is the
camera_calibration_parsers YAML (:meth:`rock_geometry.camera.PinholeCamera.to_yaml`).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from urllib.parse import unquote, urlparse

import yaml

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_tracking.launch_yaml import LaunchYamlError, find_pkg_share


def resolve_camera_info_url(url: str, camera_name: str = "camera") -> Path:
    """The calibration file a ``file://`` or ``package://`` URL names; :class:`ConfigError` for other forms."""
    text = url.strip().replace("${NAME}", camera_name)
    if text.startswith("package://"):
        package, _, rel = text[len("package://") :].partition("/")
        if not package or not rel:
            raise ConfigError(f"camera_info_url {url!r}: give package://PKG/path/to/file.yaml")
        try:
            return find_pkg_share(package, f"camera_info_url {url!r}") / rel
        except LaunchYamlError as exc:
            raise ConfigError(str(exc)) from None
    parsed = urlparse(text)
    if parsed.scheme == "file" and parsed.path.startswith("/") and parsed.netloc in ("", "localhost"):
        return Path(unquote(parsed.path))
    raise ConfigError(
        f"camera_info_url {url!r} is not supported: use file:///absolute/path.yaml or package://PKG/path.yaml"
    )


def save_calibration(camera: PinholeCamera, path: Path) -> None:
    """Write ``camera`` as camera_calibration_parsers YAML to ``path`` atomically (parent directories made)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            yaml.safe_dump(camera.to_dict(), fh, sort_keys=False, default_flow_style=None)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
