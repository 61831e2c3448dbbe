"""Security status: the wheels' Fast DDS has no DDS Security, and the field default is loopback-only."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from rock_msgs_py import rosenv
from rock_tracking.security import dds_security_available, fastdds_library, status


def test_fastdds_in_the_wheels_has_no_security_plugins() -> None:
    lib = fastdds_library()
    assert lib is not None and lib.is_file()
    assert b"security is disabled" in lib.read_bytes()
    assert not any(dds_security_available(lib).values())


def test_plugin_detection_finds_names_in_a_library(tmp_path: Path) -> None:
    fake = tmp_path / "libfastrtps.so.9"
    fake.write_bytes(b"\0builtin.PKI-DH\0builtin.Access-Permissions\0builtin.AES-GCM-GMAC\0")
    assert all(dds_security_available(fake).values())


def test_field_default_is_loopback_only_and_remote_is_opt_in() -> None:
    field = status({"PATH": "/usr/bin"})
    assert field["mode"].startswith("field")
    # rmw is handed SYSTEM_DEFAULT: the loopback profile alone decides (its peers and locators are 127.0.0.1)
    assert field["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    profile = Path(str(field["FASTRTPS_DEFAULT_PROFILES_FILE"])).read_text()
    assert "<address>127.0.0.1</address>" in profile and "<initialPeersList>" in profile
    for opt_in in (
        {"ROCKAR_REMOTE": "1"},
        {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"},
        {"ROS_STATIC_PEERS": "10.0.0.7"},
    ):
        env = rosenv.ros_environment(opt_in)
        assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_profile_remote.xml")
        assert "interfaceWhiteList" not in Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text()
    # a user's own profile is never replaced
    own = rosenv.ros_environment({"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my.xml", "ROCKAR_REMOTE": "1"})
    assert own["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/my.xml"


# --- issue 25 §4: the status tells the truth ---------------------------------------------------------------
EVERYWHERE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>
  <transport_descriptors><transport_descriptor>
    <transport_id>udp</transport_id><type>UDPv4</type>
  </transport_descriptor></transport_descriptors>
  <participant profile_name="mine" is_default_profile="true"><rtps>
    <userTransports><transport_id>udp</transport_id></userTransports>
    <useBuiltinTransports>false</useBuiltinTransports>
  </rtps></participant>
</profiles></dds>
"""


def test_status_reads_the_effective_profile(tmp_path: Path) -> None:
    shipped = status({"PATH": "/usr/bin"})
    assert shipped["mode"] == "field (loopback only)" and shipped["profile_loopback_only"]
    own = tmp_path / "mine.xml"
    own.write_text(EVERYWHERE)
    st = status({"PATH": "/usr/bin", "FASTRTPS_DEFAULT_PROFILES_FILE": str(own)})
    assert not st["profile_loopback_only"] and "loopback only" not in st["mode"].replace("NOT loopback only", "")
    assert "every interface" in st["mode"]
    # builtin transports left on, or an unreadable file: never "loopback only"
    (tmp_path / "builtin.xml").write_text(EVERYWHERE.replace(">false<", ">true<"))
    (tmp_path / "broken.xml").write_text("<dds><profiles>")
    for name in ("builtin.xml", "broken.xml", "missing.xml"):
        st = status({"PATH": "/usr/bin", "FASTRTPS_DEFAULT_PROFILES_FILE": str(tmp_path / name)})
        assert not st["profile_loopback_only"] and st["mode"].startswith("field requested, but"), st["mode"]


def test_remote_opt_in_is_one_switch_and_the_launcher_log_says_so(tmp_path: Path) -> None:
    import io

    import yaml

    from rock_tracking.launcher import Launcher, load_graph

    graph = tmp_path / "g.yaml"
    node = {"name": "quick", "module": "this", "restart": {"policy": "never"}}
    graph.write_text(yaml.safe_dump({"graph": "g", "discovery_range": "LOCALHOST", "nodes": [node]}))
    g = load_graph(graph, environ={"PATH": os.environ["PATH"], "ROCKAR_REMOTE": "1", "ROS_DOMAIN_ID": "201"})
    # the opt-in wins over the graph's LOCALHOST for the profile AND for rmw's range, and the log says remote
    assert g.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert g.env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_profile_remote.xml")
    out = io.StringIO()
    Launcher(g, out=out).run()
    first = out.getvalue().splitlines()[0]
    assert "remote viewing" in first and "ROCKAR_REMOTE=1" in first and "LOCALHOST" not in first
    field = load_graph(graph, environ={"PATH": os.environ["PATH"], "ROS_DOMAIN_ID": "201"})
    assert not rosenv.network_mode(field.env).remote
    assert field.env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_profile.xml")
    g.discard()
    field.discard()


def test_no_keystore_tools_are_advertised() -> None:
    from rockar_tools.cli import COMMANDS

    assert "keystore" not in str(COMMANDS["security"])
    res = subprocess.run(
        [sys.executable, "-m", "rockar_tools.cli", "security", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert "keystore" not in res.stdout.lower()


def test_socket_tables_are_read_per_process(tmp_path: Path) -> None:
    from rock_tracking.security import process_sockets

    proc = tmp_path / "proc"
    (proc / "42" / "fd").mkdir(parents=True)
    (proc / "42" / "net").mkdir()
    for fd, inode in (("3", 1001), ("4", 1002), ("5", 1003)):
        os.symlink(f"socket:[{inode}]", proc / "42" / "fd" / fd)
    os.symlink("/dev/null", proc / "42" / "fd" / "0")
    head = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
    rows = [
        "   0: 0100007F:EBF0 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 1001 2\n",
        "   1: 00000000:9DA6 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 1002 2\n",
        "   2: 020200C0:9819 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 1003 2\n",
        "   3: 00000000:1F90 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 7777 2\n",
    ]
    (proc / "42" / "net" / "udp").write_text(head + "".join(rows))
    socks = process_sockets(42, proc)
    assert [(s.address, s.port, s.scope) for s in socks] == [
        ("0.0.0.0", 40358, "every interface"),
        ("127.0.0.1", 60400, "loopback"),
        ("192.0.2.2", 38937, "interface"),
    ]  # the socket of another process (inode 7777) is not listed


def test_console_script_node_gets_the_profile_and_binds_only_loopback(tmp_path: Path, ros_domain: int) -> None:
    """A node started from its console script, with nothing of the ROS set-up in its environment."""
    from conftest import stop_process, wait_until
    from rock_tracking.security import exposure, graph_pids, process_sockets

    exe = Path(sys.prefix) / "bin" / "topic_monitor"
    assert exe.is_file()
    env = {"PATH": os.environ["PATH"], "HOME": str(tmp_path), "ROS_DOMAIN_ID": str(ros_domain)}
    proc = subprocess.Popen([str(exe)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until(lambda: sum(s.proto == "udp" for s in process_sockets(proc.pid)) >= 3, timeout=60)
        assert proc.pid in graph_pids(ros_domain)
        report = exposure([proc.pid])
        assert report["exposed_sockets"] == 0, report
        assert report["processes"][str(proc.pid)]["loopback_sockets"] >= 3
    finally:
        stop_process(proc)
