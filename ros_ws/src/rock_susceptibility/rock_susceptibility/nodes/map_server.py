"""``susceptibility_map_server``: publishes a prepared susceptibility directory as latched map layers.

Loads the directory written by ``rockar prepare susceptibility`` (layout in
:mod:`rock_susceptibility.kin_outputs`) once at start-up and publishes, latched
(``QOS_LATCHED``: reliable, transient local, depth 1), in the ``slope`` frame:

- ``rock/map/joint_sets`` — PointCloud2 x, y, z, rgb, set_id (float32 index into ``joint_sets``)
- ``rock/map/planar``, ``rock/map/wedge``, ``rock/map/toppling`` — x, y, z, rgb, susceptibility
- ``rock/template/edges`` — visualization_msgs/Marker LINE_LIST of the edge template, when a
  template file is found (parameter ``template``, else ``DIR/template.json`` or ``DIR/../template/``).

The layers as loaded are kept in ``DIR/.cache/`` (:mod:`rock_susceptibility.layer_cache`; parameter
``layer_cache``): a restart reads them from there instead of parsing the PLYs again (diagnostics
``layer_cache``: ``cache``, ``built``, ``rebuilt`` or ``uncached``).
Parameters: :data:`SCHEMA` (``docs/PARAMETERS.md``; defaults in ``config/susceptibility_map_server.yaml``,
generated); ``directory`` is required.
A missing or wrong-version directory ends the node at start-up with exit code 2 and a message
naming the path and the fix (``run_node``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rock_geometry.errors import ConfigError
from rock_msgs_py import contract
from rock_msgs_py.node_base import FRAME_SHM_SEGMENT_BYTES, RockNode, run_node, to_qos
from rock_msgs_py.paramspec import NodeSchema, param
from rock_msgs_py.pointcloud import map_cloud_to_msg
from rock_susceptibility.kin_outputs import LAYER_FIELD, load_layers
from rock_susceptibility.layer_cache import load_layers_cached

NODE_NAME = "susceptibility_map_server"


def find_template(directory: Path, explicit: str) -> Path | None:
    """The template file to publish: ``explicit`` if given (must exist), else the usual places, else None."""
    if explicit:
        p = Path(explicit)
        p = p / "template.json" if p.is_dir() else p
        if not p.is_file():
            raise ConfigError(f"{NODE_NAME}: template {p} not found; fix the 'template' parameter or leave it empty")
        return p
    for cand in (directory / "template.json", directory.parent / "template" / "template.json"):
        if cand.is_file():
            return cand
    return None


@dataclass(frozen=True)
class MapServerParams:
    """Every ``susceptibility_map_server`` parameter."""

    directory: str = param("", "prepared susceptibility directory (holds susceptibility.json)", read_only=True)
    voxel_size_m: float = param(
        0.0, "voxel size for downsampling the layers; 0 = all points", unit="m", read_only=True, range=(0.0, 100.0)
    )
    layers: list[str] = param(
        list(LAYER_FIELD), "layers to publish (joint_sets, planar, wedge, toppling)", read_only=True
    )
    template: str = param(
        "",
        "template.json (or its directory) for rock/template/edges; empty = look next to the directory",
        read_only=True,
    )
    frame_id: str = param(contract.FRAME_SLOPE, "frame of the published layers", read_only=True)
    edge_width_m: float = param(0.05, "line width of the template edge marker", unit="m", range=(0.001, 10.0))
    layer_cache: bool = param(
        True,
        "keep the layers as loaded (voxelised) in DIR/.cache/ and read them from there on the next start (checked"
        " against the input files and voxel_size_m, rebuilt when stale or corrupt); false = parse the PLYs every time",
        read_only=True,
    )


SCHEMA = NodeSchema(
    node="susceptibility_map_server",
    package="rock_susceptibility",
    summary="Susceptibility map server: publishes the prepared map layers and template edges (latched).",
    sections=(("parameters", MapServerParams),),
    module=__name__,
)


class MapServerNode(RockNode):
    """Thin node: parameters → :func:`load_layers` → ``map_cloud_to_msg`` → latched publishers."""

    # Its segment carries the latched layers it sends at start-up and again to each late joiner (a restarted
    # renderer): the demo map's four layers and the template are ~11 MB in all, so 16 MiB holds a full set in
    # flight with room to spare (the field profile's 32 MiB kept 21 MB of it resident and unused).  A larger map
    # still arrives: Fast DDS sends it in 64 kB fragments and repairs the ones a full segment lost.
    SHM_SEGMENT_BYTES = FRAME_SHM_SEGMENT_BYTES

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        p = self._params = SCHEMA.build(
            MapServerParams,
            self.declare_schema(
                SCHEMA, {"layers": lambda v: None if set(v) <= set(LAYER_FIELD) else f"unknown layer in {list(v)}"}
            ),
        )
        directory = p.directory
        voxel = p.voxel_size_m
        layers = p.layers
        template = p.template
        frame_id = p.frame_id
        width = p.edge_width_m
        if not directory:
            raise ConfigError(
                f"{NODE_NAME}: parameter 'directory' is empty; set it to the output of "
                "`rockar prepare susceptibility --out DIR` (ros2 run ... --ros-args -p directory:=DIR)"
            )
        if p.layer_cache:
            data, how = load_layers_cached(directory, list(layers), float(voxel), log=self.get_logger().warning)
        else:
            data, how = load_layers(directory, list(layers), float(voxel))[0], "uncached"
        self.set_status("layer_cache", how)
        qos = to_qos(contract.QOS_LATCHED)
        self._pubs = {}
        stamp = self.get_clock().now().to_msg()
        shown = ", ".join(f"{k} ({len(v['xyz'])} pts)" for k, v in data.items())
        for layer in list(data):
            arrays = data.pop(layer)  # freed once its message is built and sent (a lower start-up peak)
            field = LAYER_FIELD[layer]
            msg = map_cloud_to_msg(arrays["xyz"], arrays["rgb"], frame_id, stamp, **{field: arrays[field]})
            pub = self.create_publisher(type(msg), contract.MAP_LAYERS[layer], qos)
            pub.publish(msg)
            self._pubs[layer] = pub
            self.set_status(f"{layer}_points", len(arrays["xyz"]))
            self.count("layers_published")
            del msg, arrays
        tpath = find_template(Path(directory), template)
        if tpath is not None:
            self._publish_template(tpath, frame_id, float(width), stamp, qos)
        self.set_status("directory", str(directory))
        self.set_status("template", str(tpath) if tpath else "none")
        self.get_logger().info(
            f"published {shown} from {directory}" + (f"; template edges from {tpath}" if tpath else "; no template")
        )

    def _publish_template(self, path: Path, frame_id: str, width: float, stamp: Any, qos: Any) -> None:
        from geometry_msgs.msg import Point
        from visualization_msgs.msg import Marker

        from rock_geometry.template import load_template, template_line_list

        pts = template_line_list(load_template(path))
        m = Marker()
        m.header.frame_id = frame_id
        m.header.stamp = stamp
        m.ns = "template"
        m.id = 0
        m.type = Marker.LINE_LIST
        m.action = Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = width
        m.color.r, m.color.g, m.color.b, m.color.a = 0.0, 1.0, 1.0, 1.0
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in pts]
        self._template_pub = self.create_publisher(Marker, contract.TOPIC_TEMPLATE_EDGES, qos)
        self._template_pub.publish(m)
        self.set_status("template_segments", len(pts) // 2)


def main(args: list[str] | None = None) -> int:
    return run_node(MapServerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
