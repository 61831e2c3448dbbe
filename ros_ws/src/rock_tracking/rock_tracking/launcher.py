"""``rockar launch graph.yaml``: start each node of a graph file as its own OS process.

The ROS 2 ``launch`` packages are not installable here (DESIGN.md §2), so this
is the project's launcher. A graph file::

    graph: demo                      # a name for logs
    ros_domain_id: 42                # optional; else $ROS_DOMAIN_ID; else 0
    discovery_range: LOCALHOST       # optional; else $ROS_AUTOMATIC_DISCOVERY_RANGE; else LOCALHOST
    namespace: /rockar               # optional, applied to every node
    restart:                         # default policy for every node
      policy: on-failure             # never | on-failure | always
      max_restarts: 5                # within window_s; then the node stays down
      window_s: 60
      backoff_s: 0.5                 # doubles after each restart up to backoff_max_s
      backoff_max_s: 8
      reset_after_s: 10              # a node up this long [s] before it ends restarts after backoff_s again
    stop_timeout_s: 10               # SIGINT, then SIGTERM, then SIGKILL
    nodes:
      - name: edge_tracker           # node name (--ros-args -r __node:=NAME)
        package: rock_tracking       # the console script `executable` of this package ...
        executable: edge_tracker
        # module: some.module        # ... or a Python module run with `python -m`
        params_file: pkg://rock_tracking/config/edge_tracker.yaml   # or a path relative to this file
        parameters: {debug_image: true}   # inline overrides (written to a temporary params file);
                                          # ~ and $VARS in string values are expanded
        remap: {camera/image_raw: /tablet/camera/image_raw}
        namespace: /rockar          # overrides the graph's
        args: []                     # extra command-line arguments (before --ros-args)
        env: {}                      # extra environment
        required: false              # true: when it exits, the whole graph stops (e.g. the player)
        nice: 0                      # 0..19: lower CPU priority for nodes off the camera -> overlay
                                     # path (map server, monitor); applied once the node has started
        standby: false               # true: keep a pre-started process (imports done) that takes over when
                                     # the node ends (docs/startup.md; ~260 MB VmRSS for a numba node)
        restart: {policy: never}     # overrides the graph's

Every problem in the file (bad YAML, unknown key, a value of the wrong type or
out of its range, unknown package or executable, missing params file) is a
:class:`GraphError` naming the file, the key, the value and the fix, before
anything starts (``--check`` runs the same checks). Each node's output is
streamed prefixed with its name. On SIGINT or SIGTERM every child's process
group gets SIGINT (then SIGTERM, then SIGKILL after the stop timeout).

Exit status: 0 after a requested stop or when every node ended normally; the
exit code of a ``required`` node that ended; 1 when a node gave up (restart
limit reached, or a failed exit under ``policy: never``) or could not be
started, each named with its exit code and its last output line; 2 for a graph
file that cannot be launched.

Restart path (docs/startup.md): a thread per node waits for its process (waitpid), so its end is handled at
once, and the restart starts when its back-off is over (no polling tick). A node killed by a signal leaves
its Fast DDS shared-memory segments behind; the launcher removes them in a background thread at the lowest
priority (``fastdds shm clean`` takes ~1.4 s of CPU), so neither the restart nor the supervision of the other
nodes waits for it. A node with ``nice`` starts at the launcher's priority and is lowered once it is ready.

Orphans: each node runs in its own session (process group), which is killed
as a whole; a node also gets SIGTERM from the kernel when the launcher dies,
even by SIGKILL (``PR_SET_PDEATHSIG``), so no node outlives its supervisor.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import ctypes
import importlib.metadata as md
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from rock_geometry.errors import ConfigError
from rock_msgs_py import rosenv
from rock_tracking import launch_yaml

GRAPH_KEYS = {"graph", "ros_domain_id", "discovery_range", "namespace", "restart", "stop_timeout_s", "nodes"}
NODE_KEYS = {
    "name",
    "package",
    "executable",
    "module",
    "params_file",
    "parameters",
    "remap",
    "namespace",
    "args",
    "env",
    "required",
    "restart",
    "nice",
    "standby",
}
RESTART_KEYS = {"policy", "max_restarts", "window_s", "backoff_s", "backoff_max_s", "reset_after_s"}
POLICIES = ("never", "on-failure", "always")
DISCOVERY_RANGES = ("OFF", "LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")
#: the start of the lines a node prints at its start-up stages (:func:`rock_msgs_py.rosenv.startup_mark`), e.g.
#: ``[startup] imports done 1.23 s after exec, 0.45 s CPU`` from the wrapper of a console-script node
STARTUP_MARK = rosenv.STARTUP_MARK
#: the line a node prints when its constructor has returned (:func:`rock_msgs_py.node_base.run_node`)
READY_MARK = f"{STARTUP_MARK} node ready"
#: a node with ``nice`` that has not printed :data:`READY_MARK` this long after its start [s] is lowered anyway
#: (and one that has, again: a thread it started while the first lowering ran might have missed it)
STARTUP_NICE_MAX_S = 10.0
#: a ``standby`` node's standby process starts this long after the node did [s]: its imports then do not
#: compete with the graph's start-up or with the restart it replaces
STANDBY_DELAY_S = 20.0
#: the longest the supervisor sleeps between its passes [s] (it wakes at once when a node ends, and when a
#: restart's back-off is over)
SUPERVISE_POLL_S = 0.5


class GraphError(ConfigError):
    """A graph file cannot be launched; the message names the file, the entry and the fix."""


@dataclass
class RestartPolicy:
    policy: str = "on-failure"
    max_restarts: int = 5
    window_s: float = 60.0
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    #: a node that stayed up this long [s] before it ended is restarted after backoff_s again (not the doubled one)
    reset_after_s: float = 10.0


@dataclass
class NodeSpec:
    name: str
    command: list[str]
    env: dict[str, str]
    required: bool
    restart: RestartPolicy
    params_files: list[str] = field(default_factory=list)
    #: how much nicer [0..19] the node runs once it has started (:meth:`_Child.lower_priority`)
    nice: int = 0
    #: keep a pre-started process of the node that takes over when it ends (:meth:`_Child.start_standby`)
    standby: bool = False


@dataclass
class Graph:
    name: str
    path: Path
    nodes: list[NodeSpec]
    env: dict[str, str]
    stop_timeout_s: float

    def discard(self) -> None:
        """Remove the temporary params files of the nodes' inline ``parameters`` (a graph that is not run,
        e.g. ``rockar launch --check``; :meth:`Launcher.run` removes them when the graph stops)."""
        _remove_inline_params([pf for n in self.nodes for pf in n.params_files])


_INLINE_PREFIX = "rockar_"


def _remove_inline_params(files: list[str]) -> None:
    """Unlink the params files :func:`load_graph` wrote for inline parameters (only those: named
    ``rockar_*`` in the temporary directory; a node's own params_file is never touched)."""
    for pf in files:
        if Path(pf).name.startswith(_INLINE_PREFIX) and Path(pf).parent == Path(tempfile.gettempdir()):
            Path(pf).unlink(missing_ok=True)


def _number(
    value: Any, key: str, where: str, lo: float, hi: float, *, integer: bool = False, above: bool = False, fix: str = ""
) -> float:
    """``value`` of ``key`` checked to be a finite number (an integer with ``integer``) within [lo, hi]
    ((lo, hi] with ``above``); a :class:`GraphError` naming the key, the value and the fix otherwise."""
    kind = "an integer" if integer else "a number"
    rng = f"{'>' if above else '>='} {lo:g} and <= {hi:g}"
    ok = not isinstance(value, bool) and isinstance(value, int if integer else (int, float))
    if ok:
        v = float(value)
        ok = math.isfinite(v) and (v > lo if above else v >= lo) and v <= hi
    if not ok:
        raise GraphError(f"{where}: {key} = {value!r} must be {kind} {rng}{'; ' + fix if fix else ''}")
    return float(value)


def _text(value: Any, key: str, where: str) -> str:
    if not isinstance(value, str):
        raise GraphError(f"{where}: {key} = {value!r} must be a string (quote it in YAML)")
    return value


def _restart_policy(raw: Any, base: RestartPolicy, where: str) -> RestartPolicy:
    """The restart policy ``raw`` (a mapping; None = ``base``) over ``base``, every value type- and range-checked."""
    if raw is None:
        return base
    if not isinstance(raw, dict):
        raise GraphError(f"{where}: 'restart' must be a mapping with keys {sorted(RESTART_KEYS)}")
    unknown = set(raw) - RESTART_KEYS
    if unknown:
        raise GraphError(f"{where}: unknown restart key(s) {sorted(unknown)}; allowed: {sorted(RESTART_KEYS)}")
    merged = RestartPolicy(**{**base.__dict__, **raw})
    if merged.policy not in POLICIES:
        raise GraphError(f"{where}: restart policy {merged.policy!r} is not one of {POLICIES}")
    _number(
        merged.max_restarts,
        "restart.max_restarts",
        where,
        0,
        10_000,
        integer=True,
        fix="e.g. max_restarts: 5 (restarts allowed within window_s; 0 = never restart)",
    )
    _number(merged.window_s, "restart.window_s", where, 0, 1e7, above=True, fix="e.g. window_s: 60 [s]")
    _number(merged.backoff_s, "restart.backoff_s", where, 0, 3600, fix="e.g. backoff_s: 0.5 [s] (0 = at once)")
    _number(merged.backoff_max_s, "restart.backoff_max_s", where, 0, 3600, fix="e.g. backoff_max_s: 8 [s]")
    _number(merged.reset_after_s, "restart.reset_after_s", where, 0, 1e7, fix="e.g. reset_after_s: 10 [s]")
    if merged.backoff_max_s < merged.backoff_s:
        raise GraphError(
            f"{where}: restart.backoff_max_s = {merged.backoff_max_s!r} is below backoff_s = {merged.backoff_s!r}; "
            "make it at least backoff_s"
        )
    merged.max_restarts = int(merged.max_restarts)
    for name in ("window_s", "backoff_s", "backoff_max_s", "reset_after_s"):
        setattr(merged, name, float(getattr(merged, name)))
    return merged


def resolve_executable(package: str, executable: str, where: str) -> list[str]:
    """Command that runs console script ``executable`` of ``package`` with this interpreter."""
    try:
        dist = md.distribution(package)
    except md.PackageNotFoundError:
        raise GraphError(
            f"{where}: package {package!r} is not installed in {sys.prefix} (run ./rockar to bootstrap, "
            "or check the spelling)"
        ) from None
    names = []
    for ep in dist.entry_points:
        if ep.group != "console_scripts":
            continue
        names.append(ep.name)
        if ep.name == executable:
            module, _, func = ep.value.partition(":")
            # a stop request during the (slow) imports ends the process quietly; the start-up line says how long
            # the imports took (STARTUP_MARK: the soak bench reads it from the log)
            # numba imports coverage.py whenever it is installed (a dev dependency: 70 ms of CPU per numba node
            # start); a node process never measures coverage unless a coverage run set COVERAGE_PROCESS_START
            code = (
                "import os, sys\nif 'COVERAGE_PROCESS_START' not in os.environ:\n"
                "    sys.modules.setdefault('coverage', None)\n"
                "from rock_msgs_py.rosenv import standby_wait, startup_mark\ntry:\n"
                f"    from {module} import {func} as _m\n"
                "except KeyboardInterrupt:\n    sys.exit(0)\n"
                "print(startup_mark('imports done'), flush=True)\n"
                "if not standby_wait():\n    sys.exit(0)\n"
                "sys.exit(_m())"
            )
            return [sys.executable, "-c", code]
    raise GraphError(f"{where}: package {package!r} has no executable {executable!r}; it has: {sorted(names)}")


def _resolve_path(value: str, base: Path, where: str) -> Path:
    if value.startswith("pkg://"):
        package, _, rel = value[len("pkg://") :].partition("/")
        try:
            import importlib

            mod = importlib.import_module(package)
        except ImportError:
            raise GraphError(f"{where}: {value}: package {package!r} is not importable") from None
        # config/ lives next to the Python package in the source tree (editable install) ...
        pkg_dir = Path(mod.__file__ or "").resolve().parent
        candidates = [pkg_dir.parent / rel, Path(sys.prefix) / "share" / package / rel]
        for cand in candidates:
            if cand.is_file():
                return cand
        raise GraphError(f"{where}: {value} not found (looked in {', '.join(map(str, candidates))})")
    path = (base / value).resolve() if not Path(value).is_absolute() else Path(value)
    if not path.is_file():
        raise GraphError(f"{where}: params file {path} does not exist; fix the path (relative to the graph file)")
    return path


def load_graph(
    path: str | os.PathLike[str], environ: dict[str, str] | None = None, launch_args: list[str] | None = None
) -> Graph:
    """Parse and check a graph file — or a ros2 launch YAML file of the subset :mod:`rock_tracking.launch_yaml`
    accepts (``launch_args``: its ``NAME:=VALUE`` arguments); raises :class:`GraphError` naming the problem."""
    gpath = Path(path)
    environ = dict(os.environ if environ is None else environ)
    if not gpath.is_file():
        raise GraphError(f"graph file {gpath} does not exist")
    try:
        raw = yaml.safe_load(gpath.read_text())
    except yaml.YAMLError as exc:
        raise GraphError(f"{gpath}: not valid YAML: {exc}") from None
    if launch_yaml.is_launch_file(raw):  # a ros2 launch YAML file: translated to a graph mapping
        try:
            raw = launch_yaml.to_graph(raw, gpath, launch_yaml.parse_launch_args(launch_args, str(gpath)))
        except launch_yaml.LaunchYamlError as exc:
            raise GraphError(str(exc)) from None
    elif launch_args:
        raise GraphError(f"{gpath}: NAME:=VALUE arguments {launch_args} apply to ros2 launch YAML files only")
    if not isinstance(raw, dict) or not isinstance(raw.get("nodes"), list) or not raw["nodes"]:
        raise GraphError(f"{gpath}: a graph file is a mapping with a non-empty 'nodes' list")
    unknown = set(raw) - GRAPH_KEYS
    if unknown:
        raise GraphError(f"{gpath}: unknown key(s) {sorted(unknown)}; allowed: {sorted(GRAPH_KEYS)}")

    domain = raw.get("ros_domain_id", environ.get("ROS_DOMAIN_ID", "0"))
    if isinstance(domain, str) and domain.strip().isdigit():  # from the environment
        domain = int(domain)
    if isinstance(domain, bool) or not isinstance(domain, int):
        raise GraphError(f"{gpath}: ros_domain_id {domain!r} is not an integer 0–232; e.g. ros_domain_id: 42")
    domain_i = domain
    if not 0 <= domain_i <= 232:
        raise GraphError(f"{gpath}: ros_domain_id {domain_i} is outside 0–232")
    rng = raw.get("discovery_range", environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"))
    if rng not in DISCOVERY_RANGES:
        raise GraphError(f"{gpath}: discovery_range {rng!r} is not one of {DISCOVERY_RANGES}")
    if "graph" in raw:
        _text(raw["graph"], "graph", str(gpath))
    if raw.get("namespace") is not None:
        _text(raw["namespace"], "namespace", str(gpath))
    stop_timeout = _number(
        raw.get("stop_timeout_s", 10.0),
        "stop_timeout_s",
        str(gpath),
        0,
        3600,
        above=True,
        fix="e.g. stop_timeout_s: 10 [s] (how long a node may take to stop on SIGINT)",
    )
    # the Fast DDS profile and rmw's discovery range follow rosenv.network_mode (loopback-only unless remote
    # viewing is opted in; an opt-in in the environment wins over the graph's LOCALHOST, and the log says so)
    env = rosenv.ros_environment({**environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": rng})
    env["ROS_DOMAIN_ID"] = str(domain_i)

    base_restart = _restart_policy(raw.get("restart"), RestartPolicy(), f"{gpath}")
    graph_ns = raw.get("namespace")
    nodes: list[NodeSpec] = []
    written: list[str] = []  # inline params files, removed again if the graph turns out invalid
    try:
        _load_nodes(raw, gpath, graph_ns, env, base_restart, nodes, written)
    except GraphError:
        _remove_inline_params(written)
        raise
    return Graph(
        name=str(raw.get("graph", gpath.stem)),
        path=gpath,
        nodes=nodes,
        env=env,
        stop_timeout_s=float(stop_timeout),
    )


def _load_nodes(
    raw: dict[str, Any],
    gpath: Path,
    graph_ns: Any,
    env: dict[str, str],
    base_restart: RestartPolicy,
    nodes: list[NodeSpec],
    written: list[str],
) -> None:
    """The ``nodes`` of a graph file, appended to ``nodes``; inline params files written are listed in
    ``written``."""
    seen: set[str] = set()
    for i, entry in enumerate(raw["nodes"]):
        where = f"{gpath}: nodes[{i}]"
        if not isinstance(entry, dict):
            raise GraphError(f"{where}: each node is a mapping")
        unknown = set(entry) - NODE_KEYS
        if unknown:
            raise GraphError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(NODE_KEYS)}")
        name = entry.get("name")
        if not name or not str(name).replace("_", "").isalnum():
            raise GraphError(f"{where}: 'name' {name!r} must be a ROS node name (letters, digits, _)")
        if name in seen:
            raise GraphError(f"{where}: duplicate node name {name!r}")
        seen.add(name)
        where = f"{gpath}: node {name!r}"
        for key in ("module", "package", "executable", "params_file", "namespace"):
            if entry.get(key) is not None:
                _text(entry[key], key, where)
        if "module" in entry:
            command = [sys.executable, "-m", str(entry["module"])]
        elif "package" in entry and "executable" in entry:
            command = resolve_executable(str(entry["package"]), str(entry["executable"]), where)
        else:
            raise GraphError(f"{where}: give 'package' + 'executable', or 'module'")
        args = entry.get("args", [])
        if not isinstance(args, list) or any(isinstance(a, (dict, list)) or a is None for a in args):
            raise GraphError(f"{where}: args = {args!r} must be a list of strings / numbers, e.g. args: ['--flag']")
        if not isinstance(entry.get("required", False), bool):
            raise GraphError(f"{where}: required = {entry['required']!r} must be true or false")
        if not isinstance(entry.get("standby", False), bool):
            raise GraphError(f"{where}: standby = {entry['standby']!r} must be true or false")
        if not isinstance(entry.get("env") or {}, dict):
            raise GraphError(f"{where}: env = {entry['env']!r} must be a mapping NAME: value")
        command += [str(a) for a in args]
        nice = entry.get("nice", 0)
        if isinstance(nice, bool) or not isinstance(nice, int) or not 0 <= nice <= 19:
            raise GraphError(f"{where}: 'nice' = {nice!r} must be an integer 0..19 (0 = normal priority)")
        ros_args = ["--ros-args", "-r", f"__node:={name}"]
        ns = entry.get("namespace", graph_ns)
        if ns:
            ros_args += ["-r", f"__ns:={ns if str(ns).startswith('/') else '/' + str(ns)}"]
        params_files: list[str] = []
        if entry.get("params_file"):
            resolved = _resolve_path(str(entry["params_file"]), gpath.parent, where)
            _check_params_file(resolved, where)
            params_files.append(str(resolved))
        if entry.get("parameters"):
            if not isinstance(entry["parameters"], dict):
                raise GraphError(f"{where}: 'parameters' must be a mapping name: value")
            values = {k: _expand(v) for k, v in entry["parameters"].items()}
            fd, tmp = tempfile.mkstemp(prefix=f"{_INLINE_PREFIX}{name}_", suffix=".yaml")
            written.append(tmp)
            with os.fdopen(fd, "w") as fh:
                yaml.safe_dump({"/**": {"ros__parameters": values}}, fh)
            params_files.append(tmp)
        for pf in params_files:
            ros_args += ["--params-file", pf]
        remap = entry.get("remap") or {}
        if not isinstance(remap, dict) or not all(isinstance(v, str) for kv in remap.items() for v in kv):
            raise GraphError(f"{where}: remap = {remap!r} must be a mapping from: to (topic names)")
        for src, dst in remap.items():
            ros_args += ["-r", f"{src}:={dst}"]
        node_env = dict(env)
        node_env.update({str(k): str(v) for k, v in (entry.get("env") or {}).items()})
        nodes.append(
            NodeSpec(
                name=str(name),
                command=command + ros_args,
                env=node_env,
                required=bool(entry.get("required", False)),
                restart=_restart_policy(entry.get("restart"), base_restart, where),
                params_files=params_files,
                nice=int(nice),
                standby=bool(entry.get("standby", False)),
            )
        )


def _expand(value: Any) -> Any:
    """``~`` and ``$VARS`` expanded in string parameter values (lists too); other values unchanged."""
    if isinstance(value, str):
        return os.path.expandvars(os.path.expanduser(value))
    if isinstance(value, list):
        return [_expand(v) for v in value]
    return value


def _check_params_file(path: Path, where: str) -> None:
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise GraphError(f"{where}: params file {path} is not valid YAML: {exc}") from None
    ok = isinstance(data, dict) and all(
        isinstance(v, dict) and isinstance(v.get("ros__parameters", {}), dict) for v in data.values()
    )
    if not ok:
        raise GraphError(f"{where}: params file {path} must map node names to {{ros__parameters: {{...}}}}")


_PR_SET_PDEATHSIG = 1
try:
    _prctl: Any = ctypes.CDLL(None, use_errno=True).prctl  # resolved before any fork
except (OSError, AttributeError):  # not Linux: no parent-death signal (the process groups still are killed)
    _prctl = None


def _die_with_parent(parent: int) -> Any:
    """A ``preexec_fn`` for a node: the kernel sends it SIGTERM when the launcher (pid ``parent``) dies, however
    it dies (SIGKILL too), so no node outlives its supervisor.  Runs in the child between fork and exec: only a
    prctl(2) call and getppid, nothing that takes a lock."""

    def preexec() -> None:
        if _prctl is not None:
            _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:  # the launcher died before the signal was armed
            os._exit(1)

    return preexec


def lower_threads(pid: int, nice: int, proc_dir: Path = Path("/proc")) -> None:
    """Give every thread of process ``pid`` at least nice value ``nice``; a thread already nicer (a node's own
    background thread, e.g. the player's read-ahead at 10) keeps its value. The main thread goes first: the
    threads it starts from then on inherit the value (Linux keeps a nice value per thread)."""
    tids = [pid]
    with contextlib.suppress(OSError):
        tids += sorted(int(t.name) for t in (proc_dir / str(pid) / "task").iterdir() if t.name.isdigit())
    for tid in dict.fromkeys(tids):  # in order, once each
        with contextlib.suppress(ProcessLookupError, PermissionError, OSError):
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)


class RestartBackoff:
    """The delay before a node's next start [s], from the times it started and ended (passed in, monotonic [s]).

    The delay starts at ``backoff_s`` and doubles after each restart up to ``backoff_max_s``; a node that stayed
    up for ``reset_after_s`` before it ended had a healthy run: its next delay is ``backoff_s`` again.
    """

    def __init__(self, policy: RestartPolicy) -> None:
        self.policy = policy
        self.delay_s = policy.backoff_s
        self.started_at: float | None = None

    def started(self, now: float) -> None:
        self.started_at = now

    def next_delay(self, now: float) -> float:
        """The node ended at ``now``: the back-off before it starts again [s]."""
        pol = self.policy
        if self.started_at is not None and now - self.started_at >= pol.reset_after_s:
            self.delay_s = pol.backoff_s
        delay = self.delay_s
        self.delay_s = min(delay * 2, pol.backoff_max_s)
        return delay


class ShmCleaner:
    """Runs ``clean`` (:func:`rosenv.clean_shm`) in a background thread when asked, off the supervisor's loop.

    Requests while a clean runs coalesce into one more run after it (segments of a node killed meanwhile
    may have been missed). :meth:`close` waits for the run in progress.
    """

    def __init__(self, clean: Callable[[], object], log: Callable[[str], None]) -> None:
        self._clean = clean
        self._log = log
        self._wanted = threading.Event()
        self._closed = False
        self.runs = 0  # cleans completed
        self._thread = threading.Thread(target=self._run, name="shm_clean", daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wanted.set()

    def _run(self) -> None:
        # the clean (``fastdds shm clean``: ~1.4 s of CPU) runs at the lowest priority: it must not slow the restart
        # of the node whose death asked for it (Linux keeps a nice value per thread; a child process inherits it)
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        while True:
            self._wanted.wait()
            if self._closed:
                return
            self._wanted.clear()
            try:
                self._clean()
            except Exception as exc:  # a failed clean leaves files in /dev/shm; the graph runs on
                self._log(f"shared-memory clean failed: {exc!r}")
            self.runs += 1

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop the thread after the clean in progress (a pending request is dropped: the caller cleans last)."""
        self._closed = True
        self._wanted.set()
        self._thread.join(timeout=timeout_s)


class _Child:
    """One running node process and its restart bookkeeping."""

    def __init__(self, spec: NodeSpec, out: TextIO, wake: threading.Event | None = None) -> None:
        self.spec = spec
        self.out = out
        self._wake = wake if wake is not None else threading.Event()  # set when the node's process ends
        self.proc: subprocess.Popen[str] | None = None
        self.restarts: list[float] = []
        self.backoff = RestartBackoff(spec.restart)
        self.next_start = 0.0
        self.given_up = False
        self.finished = False
        self.failure = ""  # why the node is down for good ('' = it is not, or it ended normally)
        self.start_error = ""  # why the last start failed (the command could not be run)
        self.last_lines: collections.deque[str] = collections.deque(maxlen=5)
        self._pump_thread: threading.Thread | None = None
        self.started_at = 0.0  # monotonic [s] of the last start
        self.niced = False  # spec.nice applied to the running process
        self.nice_final = False  # ... and once more STARTUP_NICE_MAX_S after its start
        self.standby: subprocess.Popen[str] | None = None  # the pre-started process of a ``standby`` node
        self.standby_due = 0.0  # monotonic [s] when the next standby is started (0 = none due)

    def _popen(self, env: dict[str, str], stdin: int) -> subprocess.Popen[str]:
        return subprocess.Popen(
            self.spec.command,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=stdin,
            text=True,
            bufsize=1,
            start_new_session=True,  # its own process group: signals come from the launcher only, in order
            preexec_fn=_die_with_parent(os.getpid()),
        )

    def start(self, now: float) -> None:
        """Start the node (its standby takes over when it has one); ``now`` (monotonic [s]) is its start time
        for the back-off."""
        self.start_error = ""
        self.backoff.started(now)
        self.started_at = now
        self.niced = self.nice_final = False
        if self.spec.standby:
            self.standby_due = now + STANDBY_DELAY_S
        if self._take_over(now):
            return
        try:
            self.proc = self._popen(self.spec.env, subprocess.DEVNULL)
        except OSError as exc:  # e.g. the interpreter vanished: the node is down, the launcher is not
            self.proc = None
            self.start_error = f"cannot start {self.spec.command[0]}: {exc}"
            self.out.write(f"[launch] {self.spec.name}: {self.start_error}\n")
            self.out.flush()
            self._wake.set()  # the supervisor handles it as an ended node at once
            return
        self._pump_thread = threading.Thread(target=self._pump, args=(self.proc,), daemon=True)
        self._pump_thread.start()
        # waitpid(2) in a thread: the supervisor learns of the node's end at once (not at its next poll)
        threading.Thread(target=self._wait, args=(self.proc,), daemon=True).start()
        self.out.write(f"[launch] started {self.spec.name} (pid {self.proc.pid})\n")
        self.out.flush()

    def start_standby(self) -> None:
        """Pre-start the node's standby: a process of the same command that does the imports (and loads numba)
        and then waits for :meth:`_take_over` (``$ROCKAR_STANDBY``, :func:`rock_msgs_py.rosenv.standby_wait`)."""
        self.standby_due = 0.0
        try:
            spare = self._popen({**self.spec.env, rosenv.STANDBY_ENV: "1"}, subprocess.PIPE)
        except OSError as exc:
            self.out.write(f"[launch] {self.spec.name}: cannot start its standby: {exc}\n")
            self.out.flush()
            return
        self.standby = spare
        threading.Thread(target=self._pump, args=(spare,), daemon=True).start()
        self.out.write(f"[launch] standby of {self.spec.name} (pid {spare.pid}) started\n")
        self.out.flush()

    def _take_over(self, now: float) -> bool:
        """Let the standby (if it is alive) become the node; False when there is none."""
        spare, self.standby = self.standby, None
        if spare is None:
            return False
        if spare.poll() is None and spare.stdin is not None:
            try:
                self.proc = spare  # before the go: the pump labels its lines with the node's name from now on
                spare.stdin.write("go\n")
                spare.stdin.flush()
            except OSError:  # it died just now
                self.proc = None
        if self.proc is not spare:
            self.stop_standby(spare)
            return False
        threading.Thread(target=self._wait, args=(spare,), daemon=True).start()
        self.out.write(f"[launch] started {self.spec.name} (pid {spare.pid}) from its standby\n")
        self.out.flush()
        return True

    def stop_standby(self, spare: subprocess.Popen[str] | None = None) -> None:
        """End the standby (``spare``, default the current one): its whole process group."""
        spare = spare or self.standby
        if spare is None:
            return
        if spare is self.standby:
            self.standby = None
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(spare.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            spare.wait(timeout=5.0)

    def _pump(self, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None  # set by Popen(stdout=PIPE)
        for line in proc.stdout:
            # a standby's lines are labelled NAME~standby until it takes over (the soak's log parser keeps
            # each process's start-up lines apart by the label)
            label = self.spec.name if proc is self.proc else f"{self.spec.name}~standby"
            if proc is self.proc and line.strip():
                self.last_lines.append(line.strip())
            if line.startswith(READY_MARK):
                self.lower_priority(proc)
            self.out.write(f"[{label}] {line}")
            self.out.flush()

    def lower_priority(self, proc: subprocess.Popen[str] | None = None) -> None:
        """Make the node's process (every thread of it, :func:`lower_threads`) ``spec.nice`` nicer than the
        launcher. A node starts at the launcher's priority and is lowered once it is ready (its ``node ready``
        line, or :data:`STARTUP_NICE_MAX_S` after its start): at nice 5 on a loaded machine its start-up took
        several times longer (docs/startup.md), and the start-up is when a restarted node is missed."""
        proc = proc or self.proc
        if not self.spec.nice or proc is None:
            return
        target = min(19, os.getpriority(os.PRIO_PROCESS, 0) + self.spec.nice)
        lower_threads(proc.pid, target)
        self.niced = True

    def _wait(self, proc: subprocess.Popen[str]) -> None:
        proc.wait()
        self._wake.set()

    def poll(self) -> int | None:
        """The exit code of the node (127 when it could not be started), None while it runs."""
        if self.proc is None:
            return 127 if self.start_error else 0
        return self.proc.poll()

    def reason(self, code: int) -> str:
        """Why the node ended: its exit code (or signal) and its last line of output."""
        if self.start_error:
            return self.start_error
        if self._pump_thread is not None:  # the node's last lines may still be in the pipe
            self._pump_thread.join(timeout=2.0)
        how = f"exit code {code}"
        if code < 0:
            try:
                how = f"killed by {signal.Signals(-code).name}"
            except ValueError:  # a real-time signal without a name
                how = f"killed by signal {-code}"
        last = self.last_lines[-1] if self.last_lines else "(no output)"
        return f"{how}; last output: {last}"

    def signal_group(self, sig: signal.Signals) -> None:
        """Send ``sig`` to the node's whole process group (the node and anything it started)."""
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)

    def should_restart(self, code: int, now: float) -> bool:
        pol = self.spec.restart
        if pol.policy == "never" or (pol.policy == "on-failure" and code == 0):
            return False
        self.restarts = [t for t in self.restarts if now - t < pol.window_s]
        return len(self.restarts) < pol.max_restarts


class Launcher:
    """Runs a :class:`Graph` until a signal, a required node's exit, or every node has ended."""

    def __init__(
        self, graph: Graph, out: TextIO | None = None, clean_shm: Callable[[], object] = rosenv.clean_shm
    ) -> None:
        self.graph = graph
        self.out = out or sys.stdout
        self._stop = threading.Event()
        #: set by a node's end (its waiter thread) and by a stop request: the supervisor wakes at once
        self._wake = threading.Event()
        self.children = [_Child(spec, self.out, self._wake) for spec in graph.nodes]
        self._clean_shm = clean_shm
        self.shm = ShmCleaner(clean_shm, self.log)  # the restart path's clean, in the background

    def log(self, msg: str) -> None:
        self.out.write(f"[launch] {msg}\n")
        self.out.flush()

    def request_stop(self, *_: Any) -> None:
        self._stop.set()
        self._wake.set()

    def pids(self) -> dict[str, int]:
        return {c.spec.name: c.proc.pid for c in self.children if c.proc is not None and c.proc.poll() is None}

    def standby_pids(self) -> dict[str, int]:
        """The waiting standby process of each ``standby`` node that has one."""
        return {c.spec.name: c.standby.pid for c in self.children if c.standby is not None}

    def run(self) -> int:
        """Start everything and supervise; the exit status (module docstring). The nodes are stopped however
        this ends, an unexpected error in the supervisor too."""
        self.log(
            f"graph {self.graph.name}: {len(self.children)} node(s), ROS_DOMAIN_ID={self.graph.env['ROS_DOMAIN_ID']}, "
            f"network: {rosenv.network_mode(self.graph.env).describe()}"
        )
        self._clean_shm()  # what earlier killed runs left in /dev/shm (files in use are kept)
        try:
            code = self._supervise()
        finally:
            self.stop_all()
        failed = [c for c in self.children if c.failure]
        for c in failed:
            self.log(f"FAILED: node {c.spec.name}: {c.failure}")
        if failed and code == 0:
            names = ", ".join(c.spec.name for c in failed)
            self.log(f"exit status 1: {len(failed)} of {len(self.children)} node(s) failed ({names})")
            return 1
        return code

    def _supervise(self) -> int:
        for child in self.children:
            child.start(time.monotonic())
        code = 0
        while not self._stop.is_set():
            self._wake.wait(self._next_wake_s())
            self._wake.clear()  # before the pass: an end during it wakes the next wait at once
            if self._stop.is_set():
                break
            now = time.monotonic()
            for child in self.children:
                if child.given_up or child.finished:
                    continue
                if child.next_start:  # waiting out the back-off
                    if now >= child.next_start:
                        child.next_start = 0.0
                        child.restarts.append(now)
                        child.start(now)
                    continue
                ret = child.poll()
                if ret is None:
                    if child.standby_due and now >= child.standby_due and child.standby is None:
                        child.start_standby()
                    if child.spec.nice and now - child.started_at >= STARTUP_NICE_MAX_S and not child.nice_final:
                        child.lower_priority()
                        child.nice_final = True
                    continue
                child.signal_group(signal.SIGKILL)  # whatever the node started and left behind
                if ret < 0:  # killed by a signal: its Fast DDS segments are orphaned (cleaned in the background)
                    self.shm.request()
                if child.spec.required:
                    self.log(f"{child.spec.name} exited with code {ret}; it is required: stopping the graph")
                    if ret != 0:
                        child.failure = f"required node ended: {child.reason(ret)}"
                    code = ret if ret > 0 else 1 if ret else 0
                    self._stop.set()
                    break
                if child.should_restart(ret, now):
                    delay = child.backoff.next_delay(now)
                    child.next_start = now + delay
                    self.log(f"{child.spec.name} exited with code {ret}; restarting in {delay:.1f} s")
                elif ret == 0:
                    self.log(f"{child.spec.name} exited with code {ret}")
                    child.finished = True
                elif child.spec.restart.policy == "never":
                    child.failure = f"ended ({child.reason(ret)}); restart policy never"
                    self.log(f"{child.spec.name} exited with code {ret}; restart policy never: leaving it down")
                    child.finished = True
                else:
                    n = len(child.restarts)
                    child.failure = f"gave up after {n} restart(s) within {child.spec.restart.window_s:g} s: " + (
                        child.reason(ret)
                    )
                    self.log(f"{child.spec.name} exited with code {ret}; restart limit reached, leaving it down")
                    child.given_up = True
                if child.given_up or child.finished:  # down for good: its standby is not needed
                    child.stop_standby()
            if all(c.given_up or c.finished for c in self.children):
                self.log("every node has ended")
                break
        return code

    def _next_wake_s(self) -> float:
        """How long the supervisor may sleep [s]: until the earliest pending restart is due, at most
        :data:`SUPERVISE_POLL_S` (a safety net: a node's end and a stop request wake it at once)."""
        now = time.monotonic()
        due = [c.next_start - now for c in self.children if c.next_start and not (c.given_up or c.finished)]
        due += [c.standby_due - now for c in self.children if c.standby_due and not (c.given_up or c.finished)]
        return max(0.0, min([SUPERVISE_POLL_S, *due]))

    def stop_all(self) -> None:
        """SIGINT every running child's process group, then SIGTERM, then SIGKILL after the stop timeout."""
        for c in self.children:  # a standby has no ROS state yet: it just goes
            c.standby_due = 0.0
            c.stop_standby()
        running = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        stopped = list(running)
        for sig, wait_s in ((signal.SIGINT, self.graph.stop_timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            for c in running:
                if c.proc is not None and c.proc.poll() is None:
                    c.signal_group(sig)
            deadline = time.monotonic() + wait_s
            for c in running:
                if c.proc is None:
                    continue
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            running = [c for c in running if c.proc is not None and c.proc.poll() is None]
            if not running:
                break
            self.log(f"still running after {sig.name}: {[c.spec.name for c in running]}")
        for c in stopped:  # what the nodes started and left behind
            c.signal_group(signal.SIGKILL)
        self.shm.close()
        self._clean_shm()  # segments of killed nodes, and port segments nobody uses any more
        _remove_inline_params([pf for c in self.children for pf in c.spec.params_files])
        self.log("all nodes stopped")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "graph",
        help="graph YAML (e.g. ros_ws/src/rock_tracking/config/graph_tablet.yaml; `rockar demo` writes its own)",
    )
    parser.add_argument("--check", action="store_true", help="only validate the graph file and print the commands")
    parser.add_argument(
        "launch_args", nargs="*", metavar="NAME:=VALUE", help="arguments of a ros2 launch YAML file (docs/launch.md)"
    )


def run(args: argparse.Namespace) -> int:
    path = Path(args.graph)
    try:
        graph = load_graph(path, launch_args=getattr(args, "launch_args", None))
    except GraphError as exc:
        print(f"rockar launch: {exc}", file=sys.stderr)
        return 2
    if args.check:
        for node in graph.nodes:
            notes = ([f"nice {node.nice} once started"] if node.nice else []) + (["standby"] if node.standby else [])
            print(f"{node.name}: {' '.join(node.command)}" + (f"  ({', '.join(notes)})" if notes else ""))
        graph.discard()
        return 0
    launcher = Launcher(graph)
    signal.signal(signal.SIGINT, launcher.request_stop)
    signal.signal(signal.SIGTERM, launcher.request_stop)
    return launcher.run()
