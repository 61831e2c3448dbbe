#!/usr/bin/env python3
"""Rewrite references to the modules that issue 27 moved to their new packages (re-runnable).

The layout change of issue 27 (``docs/ARCHITECTURE.md``) moved modules with ``git mv``; branches written
against the old paths are merged and then brought up to date by running this script over the tree:

    python scripts/dev/rewrite_imports.py            # rewrite the tracked files in place
    python scripts/dev/rewrite_imports.py --check    # list what would change; exit 1 if anything would

It rewrites, in the git-tracked ``.py .cfg .toml .yaml .yml .sh .md .txt .ini`` files:

* dotted names anywhere (``import x``, ``from x.y import z``, ``python -m x``, entry points ``x:main``,
  importlib / mock.patch strings, ``:mod:`` references), by the longest matching prefix of ``MOVES``;
* ``from pkg import mod`` where ``pkg.mod`` moved (``from rock_tracking import cli``);
* names of the modules that issue 27 split in two (``SPLITS``): ``from rock_msgs_py.pose import
  invert, matrix_to_pose`` becomes one import per destination module;
* ``cam.to_camera_info(...)`` (a method that left the ROS-free ``PinholeCamera``) to
  ``camera_to_info(cam, ...)``, adding its import;
* file paths of moved modules (``ros_ws/src/rock_tracking/rock_tracking/cli.py``, ``rock_tracking/cli.py``).

Changed Python files get their import blocks re-sorted by ``ruff check --select I --fix`` (unless
``--no-isort``), since the new package names sort elsewhere.  The rewrite is idempotent: no new name is
an old one.
"""

from __future__ import annotations

import argparse
import ast
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# old module -> new module.  A key also covers its submodules (longest prefix wins).
# fmt: off
MOVES: dict[str, str] = {
    # --- rock_geometry: the ROS-free core (SE(3), camera model, shared file formats) ---
    "rock_msgs_py.errors":                           "rock_geometry.errors",
    "rock_msgs_py.threads":                          "rock_geometry.threads",
    "rock_susceptibility.template.model":            "rock_geometry.template",
    # --- rock_sim: the simulator and the synthetic scenes benches/tools share ---
    "rock_susceptibility.sim.render":                "rock_susceptibility.template.render",
    "rock_susceptibility.sim._shade":                "rock_susceptibility.template._shade",
    "rock_susceptibility.sim":                       "rock_sim",
    "rock_tracking.sim":                             "rock_sim",
    "rock_tracking.tracker.synthetic":               "rock_sim.tracker_scene",
    "rock_tracking.overlay.synthetic":               "rock_sim.overlay_scene",
    "rock_tracking.calib.synthetic":                 "rock_sim.calib_scene",
    # --- test-only fixture: under the tests ---
    "rock_susceptibility.discontinuities.synth":     "disc_synth",
    # --- rockar_tools: CLI, benches, evals, demo, reports, test runner ---
    "rock_tracking.cli":                             "rockar_tools.cli",
    "rock_tracking.testcmd":                         "rockar_tools.testcmd",
    "rock_tracking.demo":                            "rockar_tools.demo",
    "rock_tracking.session_report":                  "rockar_tools.session_report",
    "rock_tracking.overlay_video":                   "rockar_tools.overlay_video",
    "rock_tracking.eval_tracker":                    "rockar_tools.eval_tracker",
    "rock_tracking.eval_vio":                        "rockar_tools.eval_vio",
    "rock_tracking.bench_fuzz":                      "rockar_tools.bench_fuzz",
    "rock_tracking.bench_overlay":                   "rockar_tools.bench_overlay",
    "rock_tracking.bench_sensors":                   "rockar_tools.bench_sensors",
    "rock_tracking.bench_table":                     "rockar_tools.bench_table",
    "rock_tracking.numba_warm":                      "rockar_tools.numba_warm",
    "rock_tracking.bench_soak":                      "rockar_tools.bench_soak",
    "rock_tracking.bench_system":                    "rockar_tools.bench_system",
    "rock_tracking.bench_tracker":                   "rockar_tools.bench_tracker",
    "rock_tracking.bench_view":                      "rockar_tools.bench_view",
    "rock_tracking.bench_vio":                       "rockar_tools.bench_vio",
    "rock_tracking.calib.bench":                     "rockar_tools.bench_calib",
    "rock_susceptibility.bench_discontinuities":     "rockar_tools.bench_discontinuities",
    "rock_susceptibility.bench_kinematics":          "rockar_tools.bench_kinematics",
    "rock_susceptibility.bench_template":            "rockar_tools.bench_template",
    "rock_susceptibility.cli_cao":                   "rockar_tools.cli_cao",
    "rock_susceptibility.cli_cao_import":            "rockar_tools.cli_cao_import",
    "rock_susceptibility.cli_checks":                "rockar_tools.cli_checks",
    "rock_susceptibility.cli_discontinuities":       "rockar_tools.cli_discontinuities",
    "rock_susceptibility.cli_prepare_all":           "rockar_tools.cli_prepare_all",
    "rock_susceptibility.cli_susceptibility":        "rockar_tools.cli_susceptibility",
    "rock_susceptibility.cli_template":              "rockar_tools.cli_template",
    "rock_tracking.bag.cli_info":                    "rockar_tools.cli_bag_info",
    "rock_tracking.bag.cli_play":                    "rockar_tools.cli_bag_play",
    "rock_tracking.bag.cli_record":                  "rockar_tools.cli_bag_record",
    "rock_tracking.bag.cli_repair":                  "rockar_tools.cli_bag_repair",
    "rock_tracking.calib.cli_board":                 "rockar_tools.cli_calib_board",
    "rock_tracking.calib.cli_camera":                "rockar_tools.cli_calib_camera",
    "rock_tracking.calib.cli_camera_imu":            "rockar_tools.cli_calib_camera_imu",
    "rock_tracking.calib.cli_imu_noise":             "rockar_tools.cli_calib_imu_noise",
    "rock_tracking.view.cli_notes":                  "rockar_tools.cli_notes",
    "rock_tracking.view.cli_view":                   "rockar_tools.cli_view",
    "rock_msgs_py.benchutil":                        "rockar_tools.benchutil",
    "rock_msgs_py.bench_msgs":                       "rockar_tools.bench_msgs",
}

SITE_IO = {"load_site": "rock_sim.site_io", "read_cloud_ply": "rock_sim.site_io"}
_SPEC_NAMES = ("SiteError", "JointSetSpec", "LayoutSpec", "SiteSpec", "default_spec")
SITE_IO.update(dict.fromkeys(_SPEC_NAMES, "rock_sim.site_spec"))  # the specification left site.py

# Modules split in two: old module -> (default destination, {name: destination of that name}).
SPLITS: dict[str, tuple[str, dict[str, str]]] = {
    "rock_msgs_py.pose": ("rock_geometry.pose", dict.fromkeys((
        "Time", "Pose", "PoseStamped", "PoseWithCovarianceStamped", "Odometry",
        "stamp_to_ns", "ns_to_stamp", "as_stamp",
        "matrix_to_pose", "pose_to_matrix", "matrix_to_pose_stamped", "pose_stamped_to_matrix",
        "matrix_to_pose_cov_stamped", "pose_cov_stamped_to_matrix", "matrix_to_odometry",
        "odometry_to_matrix",
    ), "rock_msgs_py.pose_msgs")),
    "rock_msgs_py.camera": ("rock_geometry.camera", {
        "camera_info_from_yaml": "rock_msgs_py.camera_msgs",
        "camera_to_info": "rock_msgs_py.camera_msgs",
        "CameraInfo": "rock_msgs_py.camera_msgs",
    }),
    # the cycle site <-> site_io: the file io is site_io's alone (site.py's forwarding functions are gone)
    "rock_susceptibility.sim.site": ("rock_sim.site", SITE_IO),
    "rock_sim.site": ("rock_sim.site", SITE_IO),
    # the joint-set colour table, shared with the AR view (tracking's cores may not import kin_outputs)
    "rock_susceptibility.kin_outputs": ("rock_susceptibility.kin_outputs", {"set_colors": "rock_geometry.colors"}),
    "rock_msgs_py.image": ("rock_msgs_py.image", {
        "check_image_size": "rock_geometry.limits",
        "MAX_IMAGE_SIDE": "rock_geometry.limits",
        "MAX_IMAGE_PIXELS": "rock_geometry.limits",
    }),
}
# fmt: on

# method calls that became functions: attribute -> (function, its module)
CALLS: dict[str, tuple[str, str]] = {"to_camera_info": ("camera_to_info", "rock_msgs_py.camera_msgs")}

SUFFIXES = {".py", ".cfg", ".toml", ".yaml", ".yml", ".sh", ".md", ".txt", ".ini"}
ROOTS = ("rock_msgs_py", "rock_susceptibility", "rock_tracking", "rock_sim")
SELF = Path(__file__).resolve()
#: its own test holds old names on purpose
SKIP = {SELF, REPO / "tests" / "test_rewrite_imports.py"}

# package directory of a top-level package (for file paths); tests of disc_synth live here
PKG_DIR = {
    "rock_geometry": "ros_ws/src/rock_geometry/rock_geometry",
    "rock_sim": "ros_ws/src/rock_sim/rock_sim",
    "rockar_tools": "ros_ws/src/rockar_tools/rockar_tools",
    "rock_msgs_py": "ros_ws/src/rock_msgs_py/rock_msgs_py",
    "rock_susceptibility": "ros_ws/src/rock_susceptibility/rock_susceptibility",
    "rock_tracking": "ros_ws/src/rock_tracking/rock_tracking",
}
# moved to a top-level module that is a single file
FILE_OF = {"disc_synth": "ros_ws/src/rock_susceptibility/test/disc_synth.py"}

#: new module -> the module it was (for the relative imports of moved files)
OLD_OF = {new: old for old, new in MOVES.items()}

DOTTED = re.compile(r"(?<![\w.])(?:" + "|".join(ROOTS) + r")(?:\.\w+)+")
FROM_IMPORT = re.compile(
    r"^(?P<indent>[ \t]*)from[ \t]+(?P<mod>(?:" + "|".join(ROOTS) + r")(?:\.\w+)*)[ \t]+import[ \t]+"
    r"(?P<names>\([^)]*\)|[^\n#]*?(?:\\\n[^\n#]*?)*)(?P<comment>[ \t]*#[^\n]*)?$",
    re.MULTILINE,
)
PATH = re.compile(
    r"(?:(?<=/)(?=ros_ws/src/)|(?<![\w/]))(?P<pre>(?:ros_ws/src/)?(?P<p1>"
    + "|".join(ROOTS)
    + r")/(?:(?P=p1)/)?)(?P<rest>[\w/]+)\.py\b"
)


def new_module(dotted: str) -> str | None:
    """New name of ``dotted`` (a module or ``module.attribute``), None when it did not move."""
    parts = dotted.split(".")
    for i in range(len(parts), 1, -1):
        head = ".".join(parts[:i])
        tail = parts[i:]
        if head in MOVES:
            return ".".join([MOVES[head], *tail])
        if head in SPLITS:
            default, names = SPLITS[head]
            dest = names.get(tail[0], default) if tail else default
            if dest == head:
                return None
            return ".".join([dest, *tail])
    return None


def _split_names(text: str) -> list[str]:
    body = text.strip()
    if body.startswith("("):
        body = body[1:-1]
    body = re.sub(r"#[^\n]*", "", body).replace("\\\n", " ")
    return [n.strip() for n in body.split(",") if n.strip()]


def _format_from(indent: str, module: str, names: list[str]) -> str:
    one = f"{indent}from {module} import {', '.join(names)}"
    if len(one) <= 120:
        return one
    inner = "".join(f"{indent}    {n},\n" for n in names)
    return f"{indent}from {module} import (\n{inner}{indent})"


def rewrite_from_imports(text: str) -> str:
    """``from a import b`` statements whose module or names moved, one statement per destination."""

    def repl(m: re.Match[str]) -> str:
        mod, indent = m.group("mod"), m.group("indent")
        names = _split_names(m.group("names"))
        if not names or names == ["*"]:
            return m.group(0)
        leaves = [f"{mod}.{n.split(' as ')[0].strip()}" for n in names]
        renamed = any(leaf in MOVES or leaf in SPLITS for leaf in leaves)
        if mod not in SPLITS and not renamed:
            return m.group(0)  # a plain module move: rewrite_dotted renames it, keeping the statement's layout
        groups: dict[str, list[str]] = {}
        for entry in names:
            name = entry.split(" as ")[0].strip()
            dest = mod
            sub = new_module(f"{mod}.{name}")
            if sub is not None and (f"{mod}.{name}" in MOVES or f"{mod}.{name}" in SPLITS):
                # ``from pkg import module`` where the module itself moved
                parent, _, leaf = sub.rpartition(".")
                if leaf != name:
                    entry = f"{leaf} as {entry.split(' as ')[1]}" if " as " in entry else f"{leaf} as {name}"
                dest = parent or sub
                if not parent:  # moved to a top-level module: ``import new as name``
                    groups.setdefault("\0import", []).append(f"{sub} as {name}")
                    continue
            elif mod in SPLITS:
                default, table = SPLITS[mod]
                dest = table.get(name, default)
            else:
                moved = new_module(mod)
                dest = moved if moved is not None else mod
            groups.setdefault(dest, []).append(entry)
        if list(groups) == [mod]:
            return m.group(0)
        out = []
        for dest, group in groups.items():
            if dest == "\0import":
                out.extend(f"{indent}import {g}" for g in group)
            else:
                out.append(_format_from(indent, dest, group))
        comment = m.group("comment") or ""
        return "\n".join(out) + comment

    return FROM_IMPORT.sub(repl, text)


def rewrite_dotted(text: str) -> str:
    """Every dotted reference to a moved module (imports, strings, docs, entry points)."""

    def repl(m: re.Match[str]) -> str:
        new = new_module(m.group(0))
        return m.group(0) if new is None else new

    return DOTTED.sub(repl, text)


def rewrite_paths(text: str) -> str:
    """File paths of moved modules, in the form they were written (full, package/package/ or package/)."""

    def repl(m: re.Match[str]) -> str:
        pkg = m.group("p1")
        dotted = pkg + "." + m.group("rest").replace("/", ".")
        if dotted.endswith(".__init__"):
            dotted = dotted[: -len(".__init__")]
        new = new_module(dotted)
        if new is None:
            return m.group(0)
        pre = m.group("pre")
        if new in FILE_OF:
            full = FILE_OF[new]
            return full if pre.startswith("ros_ws/src/") else full.removeprefix("ros_ws/src/")
        npkg, *rest = new.split(".")
        leaf = "/".join(rest) if rest else "__init__"
        if pre.startswith("ros_ws/src/"):
            return f"{PKG_DIR[npkg]}/{leaf}.py"
        if pre == f"{pkg}/{pkg}/":
            return f"{PKG_DIR[npkg].removeprefix('ros_ws/src/')}/{leaf}.py"
        return f"{npkg}/{leaf}.py"

    return PATH.sub(repl, text)


def rewrite_calls(text: str) -> str:
    """``x.to_camera_info(a)`` -> ``camera_to_info(x, a)`` plus the function's import (Python only)."""
    if not any(f".{attr}(" in text for attr in CALLS):
        return text
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return text
    lines = text.splitlines(keepends=True)
    starts = [0]
    for line in lines:
        starts.append(starts[-1] + len(line))

    def off(lineno: int, col: int) -> int:
        return starts[lineno - 1] + len(lines[lineno - 1].encode()[:col].decode())

    edits: list[tuple[int, int, str]] = []
    needed: set[tuple[str, str]] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in CALLS:
            func, module = CALLS[node.func.attr]
            value = node.func.value
            v0 = off(value.lineno, value.col_offset)
            v1 = off(value.end_lineno or value.lineno, value.end_col_offset or 0)
            paren = text.index("(", v1)
            after = text[paren + 1 :].lstrip()
            sep = "" if after.startswith(")") else ", "
            edits.append((v0, paren + 1, f"{func}({text[v0:v1]}{sep}"))
            needed.add((func, module))
    # innermost first does not matter: the calls found never overlap in this codebase; apply back to front
    for a, b, new in sorted(edits, reverse=True):
        text = text[:a] + new + text[b:]
    for func, module in sorted(needed):
        if re.search(rf"^\s*from {re.escape(module)} import .*\b{func}\b", text, re.MULTILINE):
            continue
        tree = ast.parse(text)
        body = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)]
        at = body[-1].end_lineno if body else 0
        lines = text.splitlines(keepends=True)
        late = bool(body) and "noqa: E402" in lines[body[-1].lineno - 1]  # imports after a path / env set-up
        lines.insert(at or 0, f"from {module} import {func}" + ("  # noqa: E402\n" if late else "\n"))
        text = "".join(lines)
    return text


RELATIVE = re.compile(r"^(?P<indent>[ \t]*)from[ \t]+(?P<dots>\.+)(?P<rest>[\w.]*)[ \t]+import[ \t]", re.MULTILINE)


def module_of(path: Path) -> str | None:
    """Dotted module name of a file under ros_ws/src/<pkg>/<pkg>/ (None elsewhere)."""
    try:
        rel = path.resolve().relative_to(REPO / "ros_ws" / "src")
    except ValueError:
        return None
    parts = rel.with_suffix("").parts
    if len(parts) < 2 or parts[0] != parts[1]:
        return None
    mod = ".".join(parts[1:])
    return mod.removesuffix(".__init__")


def rewrite_relative(text: str, path: Path) -> str:
    """Relative imports in a moved module, resolved against the package it came from, made absolute.

    A branch that edited ``rock_susceptibility/cli_x.py`` may add ``from .cloud_io import f``; after the
    merge the file is ``rockar_tools/cli_x.py``, where ``.cloud_io`` does not exist.
    """
    here = module_of(path)
    old = OLD_OF.get(here or "")
    if old is None:
        return text
    is_pkg = path.name == "__init__.py"

    def repl(m: re.Match[str]) -> str:
        base = old.split(".")
        base = base if is_pkg else base[:-1]
        up = len(m.group("dots")) - 1
        if up:
            base = base[:-up]
        target = ".".join([*base, m.group("rest")] if m.group("rest") else base)
        return f"{m.group('indent')}from {new_module(target) or target} import "

    return RELATIVE.sub(repl, text)


def rewrite(text: str, suffix: str, path: Path | None = None) -> str:
    """All rewrites of one file's text."""
    if suffix == ".py" and path is not None:
        text = rewrite_relative(text, path)
    if suffix == ".py":
        text = rewrite_calls(text)
    text = rewrite_from_imports(text)
    text = rewrite_dotted(text)
    return rewrite_paths(text)


def tracked_files(root: Path) -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
    files = [root / p for p in out.decode().split("\0") if p]
    return [f for f in files if f.suffix in SUFFIXES and f.is_file() and f.resolve() not in SKIP]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only list the files that would change; exit 1 if any")
    ap.add_argument("--no-isort", action="store_true", help="do not re-sort the imports of changed Python files")
    ap.add_argument("paths", nargs="*", type=Path, help="files to rewrite (default: every tracked file)")
    args = ap.parse_args(argv)
    files = [p.resolve() for p in args.paths] if args.paths else tracked_files(REPO)
    changed = []
    for f in files:
        old = f.read_text(encoding="utf-8")
        new = rewrite(old, f.suffix, f)
        if new != old:
            changed.append(f)
            if not args.check:
                f.write_text(new, encoding="utf-8")
    for f in changed:
        shown = f.relative_to(REPO) if f.is_relative_to(REPO) else f
        print(("would rewrite " if args.check else "rewrote ") + str(shown))
    py = [str(f) for f in changed if f.suffix == ".py"]
    if py and not args.check and not args.no_isort:
        subprocess.run([sys.executable, "-m", "ruff", "check", "-q", "--select", "I", "--fix", *py], cwd=REPO)
    return 1 if (args.check and changed) else 0


if __name__ == "__main__":
    sys.exit(main())
