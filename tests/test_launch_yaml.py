"""rockar launch with the ros2 launch YAML subset (issue 26 part 7): translation, substitutions, errors."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import pytest
import yaml

from rock_tracking import launcher
from rock_tracking.launcher import GraphError, load_graph

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG = REPO_ROOT / "ros_ws" / "src" / "rock_tracking" / "config"

LAUNCH = """
launch:
  - arg: {name: site, default: /srv/site, description: prepared site directory}
  - arg: {name: template, default: "$(var site)/template/template.json"}
  - arg: {name: edge_min, default: "0.55"}
  - node:
      pkg: rock_tracking
      exec: edge_tracker
      namespace: tablet
      param:
        - from: "$(find-pkg-share rock_tracking)/config/edge_tracker.yaml"
        - {name: template_path, value: "$(var template)"}
        - {name: tracking_threshold, value: "$(var edge_min)"}
        - {name: debug_image, value: true}
      remap:
        - {from: camera/image_raw, to: camera/image_mono}
  - node:
      pkg: rock_tracking
      exec: topic_monitor
      name: monitor
      param:
        - {name: topics, value: [camera/camera_info, "$(var site)"]}
"""


@pytest.fixture(autouse=True)
def _private_tempdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "tempdir"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "graph.launch.yaml"
    path.write_text(text)
    return path


def _inline(cmd: list[str]) -> dict:
    files = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"]
    out: dict = {}
    for f in files:
        data = yaml.safe_load(Path(f).read_text())
        out.update(data.get("/**", {}).get("ros__parameters", {}))
    return out


def test_launch_yaml_translates_to_the_launchers_commands(tmp_path: Path) -> None:
    graph = load_graph(_write(tmp_path, LAUNCH), launch_args=["site:=/data/cliff"])
    try:
        tracker, monitor = graph.nodes
        assert tracker.name == "edge_tracker" and monitor.name == "monitor"
        cmd = tracker.command
        assert cmd[cmd.index("--ros-args") :][:5] == ["--ros-args", "-r", "__node:=edge_tracker", "-r", "__ns:=/tablet"]
        assert "camera/image_raw:=camera/image_mono" in cmd
        # $(find-pkg-share rock_tracking): the package's share (here the editable source tree) with config/
        files = [Path(cmd[i + 1]) for i, a in enumerate(cmd) if a == "--params-file"]
        assert files[0].resolve() == (CONFIG / "edge_tracker.yaml").resolve()
        # $(var ...) from the command line, a default built from another arg, typed like ros2 launch types them
        assert _inline(cmd) == {
            "template_path": "/data/cliff/template/template.json",
            "tracking_threshold": 0.55,
            "debug_image": True,
        }
        assert _inline(monitor.command) == {"topics": ["camera/camera_info", "/data/cliff"]}
    finally:
        graph.discard()


def test_launch_yaml_defaults_and_the_native_graph_agree(tmp_path: Path) -> None:
    """The same node as a ros2 launch entry and as a native graph entry gives the same command line."""
    launch = _write(
        tmp_path,
        "launch:\n- node: {pkg: rock_tracking, exec: tf_publisher, name: tf_publisher,"
        " param: [{from: '$(find-pkg-share rock_tracking)/config/tf_publisher.yaml'}],"
        " remap: [{from: rock/camera_pose, to: pose}]}\n",
    )
    native = tmp_path / "native.yaml"
    native.write_text(
        yaml.safe_dump(
            {
                "graph": "graph",
                "nodes": [
                    {
                        "name": "tf_publisher",
                        "package": "rock_tracking",
                        "executable": "tf_publisher",
                        "params_file": "pkg://rock_tracking/config/tf_publisher.yaml",
                        "remap": {"rock/camera_pose": "pose"},
                    }
                ],
            }
        )
    )
    a, b = load_graph(launch), load_graph(native)
    assert [n.command for n in a.nodes] == [n.command for n in b.nodes]


@pytest.mark.parametrize(
    ("text", "args", "match"),
    [
        ("launch:\n- include: {file: x.launch.yaml}\n", [], r"action 'include' is not supported; supported: "),
        ("launch:\n- group: {}\n", [], "action 'group' is not supported"),
        (
            "launch:\n- node: {pkg: rock_tracking, exec: topic_monitor, launch-prefix: gdb}\n",
            [],
            r"node key\(s\) \['launch-prefix'\] are not supported",
        ),
        (
            "launch:\n- node: {pkg: rock_tracking, exec: '$(env HOME)'}\n",
            [],
            r"substitution '\$\(env HOME\)' is not supported",
        ),
        (
            "launch:\n- node: {pkg: rock_tracking, exec: topic_monitor, param: [{name: a, value: '$(var nope)'}]}\n",
            [],
            r"\$\(var nope\) names no declared 'arg'",
        ),
        (
            "launch:\n- arg: {name: site}\n- node: {pkg: rock_tracking, exec: topic_monitor}\n",
            [],
            "argument 'site' has no default; pass site:=VALUE",
        ),
        ("launch:\n- node: {pkg: rock_tracking, exec: topic_monitor}\n", ["site=/x"], "not of the form NAME:=VALUE"),
        ("launch:\n- node: {pkg: rock_tracking, exec: topic_monitor}\n", ["site:=/x"], r"\['site'\] are not declared"),
        ("launch:\n- node: {exec: topic_monitor}\n", [], "a node needs 'pkg'"),
        (
            "launch:\n- node: {pkg: rock_tracking, exec: topic_monitor, param: [{from: a.yaml}, {from: b.yaml}]}\n",
            [],
            "2 parameter files",
        ),
        (
            "launch:\n- node: {pkg: rock_tracking, exec: topic_monitor, remap: [{src: a, dst: b}]}\n",
            [],
            r"must be \{from, to\}",
        ),
        (
            "launch:\n- node: {pkg: no_such_pkg, exec: x, param: [{from: '$(find-pkg-share no_such_pkg)/a.yaml'}]}\n",
            [],
            r"find-pkg-share no_such_pkg",
        ),
        ("launch: []\n", [], "non-empty list"),
    ],
)
def test_outside_the_subset_is_a_clear_error(tmp_path: Path, text: str, args: list[str], match: str) -> None:
    with pytest.raises(GraphError, match=match):
        load_graph(_write(tmp_path, text), launch_args=args)


def test_native_graph_refuses_launch_arguments(tmp_path: Path) -> None:
    with pytest.raises(GraphError, match="ros2 launch YAML files only"):
        load_graph(CONFIG / "graph_tablet.yaml", launch_args=["a:=b"])


def test_rockar_launch_check_takes_launch_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    launcher.add_arguments(parser)
    args = parser.parse_args([str(_write(tmp_path, LAUNCH)), "site:=/data/cliff", "--check"])
    assert launcher.run(args) == 0
    out = capsys.readouterr().out
    assert "edge_tracker:" in out and "monitor:" in out and "__ns:=/tablet" in out
    args = parser.parse_args([str(_write(tmp_path, "launch:\n- let: {name: a, value: b}\n")), "--check"])
    assert launcher.run(args) == 2
    assert "action 'let' is not supported" in capsys.readouterr().err
