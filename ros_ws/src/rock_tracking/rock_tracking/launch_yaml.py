"""The ros2 launch YAML subset ``rockar launch`` accepts, translated to the launcher's own graph mapping.

``ros2 launch`` itself (``launch`` / ``launch_ros``) is not installable from PyPI (DESIGN.md §2), so a launch
file written for it is converted into the graph dict :func:`rock_tracking.launcher.load_graph` checks and
runs.  The subset (docs/launch.md)::

    launch:
      - arg: {name: site, default: ~/rockar/site, description: "..."}
      - node:
          pkg: rock_tracking
          exec: edge_tracker
          name: edge_tracker                 # optional
          namespace: /tablet                 # optional
          param:
            - {from: "$(find-pkg-share rock_tracking)/config/edge_tracker.yaml"}   # at most one file
            - {name: template_path, value: "$(var site)/template/template.json"}
          remap:
            - {from: camera/image_raw, to: camera/image_mono}

Substitutions: ``$(var NAME)`` (an ``arg``'s value: the command line ``NAME:=VALUE``, else its
``default``) and ``$(find-pkg-share PKG)``.  A parameter value that is a string with substitutions is
typed after substitution as ros2 launch does (YAML: ``"5"`` -> 5, ``"true"`` -> True).  Everything else
(``include``, ``group``, ``let``, ``executable``, ``$(env …)``, ``$(eval …)``, node keys such as
``launch-prefix``…) is a :class:`~rock_tracking.launcher.GraphError` saying what is supported.

Pure: no rclpy, nothing is started here.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

from rock_geometry.errors import ConfigError

#: what this subset supports, quoted in every error
SUPPORTED = (
    "supported: 'launch:' with 'arg' (name, default, description) and 'node' (pkg, exec, name, namespace, "
    "param [{name, value} | {from: FILE}], remap [{from, to}]) entries; substitutions $(var NAME) and "
    "$(find-pkg-share PKG)"
)
ARG_KEYS = {"name", "default", "description"}
NODE_KEYS = {"pkg", "exec", "name", "namespace", "param", "remap"}
_SUBST = re.compile(r"\$\(([^()]*)\)")


class LaunchYamlError(ConfigError):
    """A ros2 launch YAML file outside the supported subset, or with a bad entry (message names both)."""


def is_launch_file(raw: object) -> bool:
    """True for a parsed ros2 launch YAML document (a mapping with the single key ``launch``)."""
    return isinstance(raw, dict) and "launch" in raw


def parse_launch_args(items: list[str] | None, where: str) -> dict[str, str]:
    """``["name:=value", ...]`` (the ros2 launch command line) -> ``{name: value}``."""
    out: dict[str, str] = {}
    for item in items or []:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise LaunchYamlError(f"{where}: launch argument {item!r} is not of the form NAME:=VALUE")
        out[name] = value
    return out


def find_pkg_share(package: str, where: str) -> Path:
    """The share directory of ``package``: the ament index (AMENT_PREFIX_PATH), else, for RockAR's editable
    ament_python packages, their source directory (it holds package.xml and config/ as share/ would)."""
    try:
        return Path(get_package_share_directory(package))
    except (PackageNotFoundError, LookupError, ValueError):
        pass
    try:
        mod = importlib.import_module(package)
    except ImportError:
        raise LaunchYamlError(
            f"{where}: $(find-pkg-share {package}): no package {package!r} in the ament index or importable"
        ) from None
    src = Path(mod.__file__ or "").resolve().parent.parent
    if (src / "package.xml").is_file():
        return src
    raise LaunchYamlError(f"{where}: $(find-pkg-share {package}): {package!r} has no share directory")


def substitute(text: str, variables: dict[str, str], where: str) -> str:
    """Replace ``$(var NAME)`` and ``$(find-pkg-share PKG)`` in ``text``; any other substitution is an error."""

    def one(m: re.Match[str]) -> str:
        parts = m.group(1).split()
        if len(parts) == 2 and parts[0] == "var":
            if parts[1] not in variables:
                raise LaunchYamlError(
                    f"{where}: $(var {parts[1]}) names no declared 'arg' (declared: {sorted(variables)}); "
                    f"add '- arg: {{name: {parts[1]}, default: ...}}' or pass {parts[1]}:=VALUE"
                )
            return variables[parts[1]]
        if len(parts) == 2 and parts[0] == "find-pkg-share":
            return str(find_pkg_share(parts[1], where))
        raise LaunchYamlError(f"{where}: substitution {m.group(0)!r} is not supported; {SUPPORTED}")

    return _SUBST.sub(one, text)


def _value(value: Any, variables: dict[str, str], where: str) -> Any:
    """A parameter value with substitutions applied (and then YAML-typed, as ros2 launch types them)."""
    if isinstance(value, str):
        if not _SUBST.search(value):
            return value
        text = substitute(value, variables, where)
        try:
            typed = yaml.safe_load(text)
        except yaml.YAMLError:
            return text
        return typed if isinstance(typed, (bool, int, float, list)) else text
    if isinstance(value, list):
        return [_value(v, variables, where) for v in value]
    if isinstance(value, (bool, int, float)):
        return value
    raise LaunchYamlError(f"{where}: parameter value {value!r} must be a scalar or a list; {SUPPORTED}")


def _entries(raw: dict[str, Any], where: str) -> list[tuple[str, dict[str, Any]]]:
    extra = set(raw) - {"launch"}
    if extra:
        raise LaunchYamlError(f"{where}: top-level key(s) {sorted(extra)} besides 'launch'; {SUPPORTED}")
    items = raw["launch"]
    if not isinstance(items, list) or not items:
        raise LaunchYamlError(f"{where}: 'launch' must be a non-empty list of actions; {SUPPORTED}")
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict) or len(item) != 1:
            raise LaunchYamlError(f"{where}: launch[{i}] must be a mapping with one action key; {SUPPORTED}")
        ((kind, body),) = item.items()
        if kind not in ("arg", "node"):
            raise LaunchYamlError(f"{where}: launch[{i}]: action {kind!r} is not supported; {SUPPORTED}")
        if not isinstance(body, dict):
            raise LaunchYamlError(f"{where}: launch[{i}] {kind}: must be a mapping; {SUPPORTED}")
        out.append((kind, body))
    return out


def to_graph(raw: dict[str, Any], path: Path, launch_args: dict[str, str] | None = None) -> dict[str, Any]:
    """The launcher graph mapping (``graph``, ``nodes``) of a parsed ros2 launch YAML document ``raw`` read
    from ``path``; ``launch_args`` are the command line's ``NAME:=VALUE`` values."""
    where = str(path)
    given = dict(launch_args or {})
    variables: dict[str, str] = {}
    nodes: list[dict[str, Any]] = []
    for i, (kind, body) in enumerate(_entries(raw, where)):
        at = f"{where}: launch[{i}] {kind}"
        if kind == "arg":
            unknown = set(body) - ARG_KEYS
            if unknown or "name" not in body:
                raise LaunchYamlError(
                    f"{at}: keys {sorted(body)} (need 'name'; allowed {sorted(ARG_KEYS)}); {SUPPORTED}"
                )
            name = str(body["name"])
            if name in given:
                variables[name] = given[name]
            elif "default" in body:
                variables[name] = substitute(str(body["default"]), variables, at)
            else:
                raise LaunchYamlError(f"{at}: argument {name!r} has no default; pass {name}:=VALUE")
            continue
        unknown = set(body) - NODE_KEYS
        if unknown:
            raise LaunchYamlError(f"{at}: node key(s) {sorted(unknown)} are not supported; {SUPPORTED}")
        for key in ("pkg", "exec"):
            if not body.get(key):
                raise LaunchYamlError(f"{at}: a node needs '{key}'; {SUPPORTED}")
        pkg = substitute(str(body["pkg"]), variables, at)
        exe = substitute(str(body["exec"]), variables, at)
        node: dict[str, Any] = {
            "name": substitute(str(body.get("name") or exe), variables, at),
            "package": pkg,
            "executable": exe,
        }
        if body.get("namespace"):
            node["namespace"] = substitute(str(body["namespace"]), variables, at)
        params: dict[str, Any] = {}
        files: list[str] = []
        for j, p in enumerate(body.get("param") or []):
            pat = f"{at} param[{j}]"
            if isinstance(p, dict) and set(p) == {"from"}:
                files.append(substitute(str(p["from"]), variables, pat))
            elif isinstance(p, dict) and set(p) == {"name", "value"}:
                params[substitute(str(p["name"]), variables, pat)] = _value(p["value"], variables, pat)
            else:
                raise LaunchYamlError(f"{pat}: {p!r} is neither {{name, value}} nor {{from: FILE}}; {SUPPORTED}")
        if len(files) > 1:
            raise LaunchYamlError(f"{at}: {len(files)} parameter files; this launcher takes one per node")
        if files:
            # a relative file is relative to the launch file, like the launcher's own params_file
            node["params_file"] = files[0]
        if params:
            node["parameters"] = params
        remaps: dict[str, str] = {}
        for j, r in enumerate(body.get("remap") or []):
            if not isinstance(r, dict) or set(r) != {"from", "to"}:
                raise LaunchYamlError(f"{at} remap[{j}]: {r!r} must be {{from, to}}; {SUPPORTED}")
            remaps[substitute(str(r["from"]), variables, at)] = substitute(str(r["to"]), variables, at)
        if remaps:
            node["remap"] = remaps
        nodes.append(node)
    unused = sorted(set(given) - set(variables))
    if unused:
        raise LaunchYamlError(f"{where}: launch argument(s) {unused} are not declared (declared: {sorted(variables)})")
    if not nodes:
        raise LaunchYamlError(f"{where}: no 'node' entries; {SUPPORTED}")
    return {"graph": path.stem, "nodes": nodes}
