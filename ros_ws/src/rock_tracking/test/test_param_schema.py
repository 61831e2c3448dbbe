"""Node parameter schemas (rock_msgs_py.paramspec): generated YAML and docs, descriptors, validation.

Every node declares its parameters through its module's ``SCHEMA``; the YAML files under ``config/`` and
docs/PARAMETERS.md are generated from the schemas, and rcl itself parses each generated file.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from rock_msgs_py import rosenv

rosenv.apply()

import rclpy  # noqa: E402
from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from rock_geometry.errors import ConfigError  # noqa: E402
from rock_msgs_py import params  # noqa: E402
from rock_msgs_py.node_base import RockNode  # noqa: E402
from rock_msgs_py.paramspec import GROUP_CALIBRATION, NodeSchema, param, specs_of  # noqa: E402

ROOT = params.repo_root()
SRC = ROOT / "ros_ws" / "src"


@dataclass(frozen=True)
class _Probe:
    rate_hz: float = param(5.0, "a rate", unit="Hz", range=(0.1, 60.0))
    count: int = param(3, "a count", range=(1, 10), read_only=True)
    mode: str = param("a", "a mode", choices=("a", "b"), name="probe.mode")
    names: list[str] = param([""], "some names")


PROBE = NodeSchema("schema_probe", "rock_tracking", "A probe.", (("probe", _Probe),))


@pytest.fixture
def ros_context(ros_process_env: dict[str, str]) -> Any:
    contexts: list[Any] = []

    def make(args: list[str] | None = None) -> Any:
        ctx = rclpy.Context()
        rclpy.init(args=args, context=ctx)
        contexts.append(ctx)
        return ctx

    yield make
    for ctx in contexts:
        ctx.try_shutdown()


def test_generated_yaml_and_docs_are_up_to_date() -> None:
    stale = params.stale_files(ROOT)
    assert not stale, f"stale generated files {stale}: run python -m rock_msgs_py.params --write"
    for schema in params.schemas():
        text = (SRC / schema.yaml_file).read_text()
        assert text.startswith("# GENERATED"), schema.yaml_file
        assert f"## {schema.node}" in (ROOT / "docs" / "PARAMETERS.md").read_text()


def test_every_node_declares_its_parameters_through_its_schema() -> None:
    """No node module declares a parameter outside its SCHEMA; each one with parameters is registered."""
    registered = {m.rsplit(".", 1)[-1] for m in params.NODE_SCHEMAS}
    for path in sorted(SRC.glob("*/*/nodes/*.py")):
        tree = ast.parse(path.read_text())
        inline = [
            n.lineno
            for n in ast.walk(tree)
            if isinstance(n, ast.Call)
            and isinstance(n.func, ast.Attribute)
            and n.func.attr in ("declare", "declare_parameter")
            and isinstance(n.func.value, ast.Name)
            and n.func.value.id == "self"
        ]
        assert not inline, f"{path.name}: inline parameter declarations at lines {inline}; use its SCHEMA"
        if "SCHEMA = NodeSchema(" in path.read_text():
            assert path.stem in registered, f"{path.name} has a SCHEMA missing from rock_msgs_py.params.NODE_SCHEMAS"


def test_generated_yaml_is_read_by_rcl_with_every_default(ros_context: Any) -> None:
    """rcl parses each generated file (dotted names, lists, '' strings, exponents): the values are the defaults."""
    for schema in params.schemas():
        path = SRC / schema.yaml_file
        ctx = ros_context(["--ros-args", "--params-file", str(path)])
        node = RockNode(schema.node, context=ctx)
        try:
            values = node.declare_schema(schema)
        finally:
            node.destroy_node()
            ctx.try_shutdown()
        for name, default in schema.defaults().items():
            got = values[name]
            if isinstance(default, float):
                assert math.isclose(got, default, rel_tol=1e-12), (schema.node, name, got, default)
            else:
                assert got == default, (schema.node, name, got, default)


def test_declare_schema_builds_the_descriptors_and_checks_values(ros_context: Any) -> None:
    ctx = ros_context()
    node = RockNode("schema_probe", context=ctx, parameter_overrides=[Parameter("rate_hz", value=7.5)])
    try:
        values = node.declare_schema(PROBE)
        assert values == {"rate_hz": 7.5, "count": 3, "probe.mode": "a", "names": [""]}
        assert PROBE.build(_Probe, values) == _Probe(rate_hz=7.5)
        desc = node.describe_parameter("rate_hz")
        assert desc.description == "a rate [Hz]"
        assert (desc.floating_point_range[0].from_value, desc.floating_point_range[0].to_value) == (0.1, 60.0)
        count = node.describe_parameter("count")
        assert count.read_only and (count.integer_range[0].from_value, count.integer_range[0].to_value) == (1, 10)
        assert "a, b" in node.describe_parameter("probe.mode").additional_constraints
        bad = node.set_parameters([Parameter("probe.mode", value="c")])[0]
        assert not bad.successful and "probe.mode" in bad.reason and "not one of" in bad.reason
        assert node.set_parameters([Parameter("rate_hz", value=60.0)])[0].successful
        assert not node.set_parameters([Parameter("rate_hz", value=61.0)])[0].successful
    finally:
        node.destroy_node()
    node = RockNode("schema_probe", context=ctx, parameter_overrides=[Parameter("rate_hz", value=99.0)])
    try:  # rcl checks the descriptor's range itself
        with pytest.raises(ParameterException, match=r"rate_hz out of range Min: 0.1, Max: 60.0"):
            node.declare_schema(PROBE)
    finally:
        node.destroy_node()
    node = RockNode("schema_probe", context=ctx, parameter_overrides=[Parameter("probe.mode", value="c")])
    try:  # the node's on-set callback checks the choices during the declaration
        with pytest.raises(ParameterException, match=r"probe.mode: 'c' is not one of \['a', 'b'\]"):
            node.declare_schema(PROBE)
    finally:
        node.destroy_node()


def test_validation_names_the_source_node_parameter_value_and_range() -> None:
    tracker = params.schema_for("edge_tracker")
    with pytest.raises(ConfigError, match=r"my.yaml: edge_tracker parameter 'debug_rate_hz' = 100.0 is outside"):
        tracker.validate({"debug_rate_hz": 100.0}, "my.yaml")
    with pytest.raises(ConfigError, match=r"unknown edge_tracker parameter\(s\) \['refine_passes'\]"):
        tracker.validate({"refine_passes": 1}, "my.yaml")  # an experiment: only as experimental.refine_passes
    tracker.validate({"experimental.refine_passes": 1, "debug_rate_hz": 10}, "my.yaml")
    with pytest.raises(
        ConfigError, match=r"'experimental.motion_model' = 'fast' is not one of \['none', 'constant_velocity'\]"
    ):
        from rock_tracking.tracker import TrackerConfig

        TrackerConfig(motion_model="fast")


def test_graph_parameters_are_validated_against_the_schemas(tmp_path: Path) -> None:
    for graph in sorted(SRC.glob("*/config/graph_*.yaml")):
        assert params.validate_graph(graph) >= 7, graph
    from rockar_tools.demo import build_graph

    for vio in (True, False):  # the demo's own graph
        graph = build_graph(tmp_path / "bag", tmp_path / "prep", tmp_path / "out", 7, 1.0, record_raw_camera=vio)
        assert params.validate_graph_data(graph, "demo graph") >= 5
    raw = yaml.safe_load((SRC / "rock_tracking" / "config" / "graph_tablet.yaml").read_text())
    ingest = next(n for n in raw["nodes"] if n["executable"] == "camera_imu_ingest")
    ingest["parameters"]["camera.fps"] = 1000.0
    bad = tmp_path / "graph_bad.yaml"
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=r"graph_bad.yaml \(node camera_imu_ingest\).*'camera.fps' = 1000.0"):
        params.validate_graph(bad)
    ingest["parameters"]["camera.fps"] = 30.0
    ingest["parameters"]["camera.fsp"] = 30.0
    bad.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=r"unknown camera_imu_ingest parameter\(s\) \['camera.fsp'\]"):
        params.validate_graph(bad)


def test_calibration_values_are_apart_from_tuning() -> None:
    """The values a calibration file gives are the VIO's calibration group, with the file's own parameter."""
    from rock_sim.imu import sim_calibration
    from rock_tracking.vio import VioConfig

    vio = params.schema_for("vio_fallback")
    calibration = {p.name for p in vio.params if p.group == GROUP_CALIBRATION}
    given = {k for k, v in dataclasses.asdict(sim_calibration()).items() if v is not None and k != "source"}
    from_file = {k for k in given if k in {s.field for s in specs_of(VioConfig)}}
    assert from_file and from_file <= calibration, from_file - calibration
    assert "calibration_file" in calibration
    ingest = params.schema_for("camera_imu_ingest")
    assert {p.name for p in ingest.params if p.group == GROUP_CALIBRATION} == {
        "camera.calibration_yaml",
        "camera_info_url",
    }


def test_ingest_config_defaults_are_the_schema_defaults() -> None:
    """IngestConfig (the pure core's) and the node schema cannot drift apart."""
    from rock_tracking.ingest.config import IngestConfig
    from rock_tracking.nodes.ingest import IngestParams

    assert dataclasses.asdict(IngestConfig()) == dataclasses.asdict(IngestParams())


def test_tracker_config_reads_experimental_names_flat_and_nested(tmp_path: Path) -> None:
    from rock_tracking.tracker import TrackerConfig

    flat = tmp_path / "flat.yaml"
    flat.write_text("edge_tracker:\n  ros__parameters:\n    experimental.refine_passes: 2\n    min_sites: 30\n")
    nested = tmp_path / "nested.yaml"
    nested.write_text(
        "edge_tracker:\n  ros__parameters:\n    experimental:\n      refine_passes: 2\n    min_sites: 30\n"
    )
    for path in (flat, nested):
        cfg = TrackerConfig.from_yaml(path)
        assert (cfg.refine_passes, cfg.min_sites) == (2, 30)
