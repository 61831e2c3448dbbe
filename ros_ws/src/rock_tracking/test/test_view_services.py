"""The field view's std_srvs services, called from a plain rclpy client (issue 22, controls item 7).

One graph (bag_recorder with ``record_at_start: false``, edge_tracker, overlay_renderer): the recorder's
SetBool starts and stops bags that both hold the latched notes, the tracker's re-init Trigger answers, and
the snapshot Trigger refuses while no frame was drawn (its output: test_view_overlay.py).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.fault_kit import diag_values, node_cmd, small_camera, write_block_template

pytestmark = pytest.mark.graph


def call(probe, srv_type, name: str, request, timeout: float = 30.0):
    cli = probe.node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not available"
    fut = cli.call_async(request)
    probe.wait_for(fut.done, timeout)
    return fut.result()


def test_record_reinit_and_snapshot_services(spawn, ros_probe, tmp_path: Path):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_srvs.srv import SetBool, Trigger
    from visualization_msgs.msg import MarkerArray

    from rock_msgs_py import contract as C
    from rock_msgs_py.node_base import to_qos
    from rock_msgs_py.view_msgs import marker_array_to_notes, notes_to_marker_array
    from rock_tracking.bag import decode, open_bag

    _scene, tpl = write_block_template(tmp_path / "template.json", small_camera())
    bag = tmp_path / "bag"
    spawn(
        node_cmd(
            "rock_tracking.nodes.recorder",
            {"output": str(bag), "topics": [C.TOPIC_VIEW_NOTES], "record_at_start": False},
        )
    )
    tracker = spawn(node_cmd("rock_tracking.nodes.edge_tracker", {"template_path": str(tpl), "debug_image": False}))
    spawn(node_cmd("rock_tracking.nodes.overlay_renderer", {"layer_wait_s": 0.0}))
    notes_pub = ros_probe.node.create_publisher(MarkerArray, C.TOPIC_VIEW_NOTES, to_qos(C.QOS_LATCHED))
    notes_pub.publish(notes_to_marker_array([("N1", [1.0, 2.0, 3.0], "open joint")]))
    diags = ros_probe.subscribe("diagnostics", DiagnosticArray, to_qos(C.QOS_RELIABLE))

    # the recorder writes nothing until asked
    ros_probe.wait_for(lambda: diag_values(diags, "bag_recorder").get("recording") == "false", 30.0)
    assert not bag.exists()
    res = call(ros_probe, SetBool, C.SRV_RECORDER_RECORD, SetBool.Request(data=True))
    assert res.success and str(bag) in res.message
    ros_probe.wait_for(
        lambda: int(diag_values(diags, "bag_recorder").get("count:/" + C.TOPIC_VIEW_NOTES, "0")) >= 1, 30.0
    )
    d = diag_values(diags, "bag_recorder")
    assert d["recording"] == "true" and d["bag"] == str(bag)
    assert int(d["free_disk_bytes"]) > 0 and int(d["bag_size_bytes"]) >= 0
    again = call(ros_probe, SetBool, C.SRV_RECORDER_RECORD, SetBool.Request(data=True))
    assert again.success and "already recording" in again.message
    stop = call(ros_probe, SetBool, C.SRV_RECORDER_RECORD, SetBool.Request(data=False))
    assert stop.success and "closed" in stop.message
    # a second bag: a new directory, and the latched notes are in it too
    second = call(ros_probe, SetBool, C.SRV_RECORDER_RECORD, SetBool.Request(data=True))
    assert second.success and f"{bag}_1" in second.message
    ros_probe.wait_for(
        lambda: (
            int(diag_values(diags, "bag_recorder").get("count:/" + C.TOPIC_VIEW_NOTES, "0")) >= 1
            and diag_values(diags, "bag_recorder").get("bag") == f"{bag}_1"
        ),
        30.0,
    )
    assert call(ros_probe, SetBool, C.SRV_RECORDER_RECORD, SetBool.Request(data=False)).success
    for b in (bag, Path(f"{bag}_1")):
        msgs = list(open_bag(b).messages(["/" + C.TOPIC_VIEW_NOTES]))
        assert len(msgs) == 1, b
        [(_id, point, label)] = marker_array_to_notes(decode(msgs[0]))
        assert point.tolist() == [1.0, 2.0, 3.0] and label == "N1 open joint"

    assert tracker.poll() is None, tracker.communicate()[0][-3000:]
    reinit = call(ros_probe, Trigger, C.SRV_TRACKER_REINIT, Trigger.Request(), timeout=90.0)  # after its warm-up
    assert reinit.success and ("WAITING_FOR_INIT" in reinit.message or "waiting for init" in reinit.message)
    snap = call(ros_probe, Trigger, C.SRV_OVERLAY_SNAPSHOT, Trigger.Request())
    assert not snap.success and "no overlay frame" in snap.message
    ros_probe.wait_for(lambda: diag_values(diags, "edge_tracker").get("reinit") == "1", 20.0)
