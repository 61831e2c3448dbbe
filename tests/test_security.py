"""Security status: the wheels' Fast DDS has no DDS Security, and the field default is loopback-only."""

from __future__ import annotations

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
    assert field["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    profile = Path(str(field["FASTRTPS_DEFAULT_PROFILES_FILE"])).read_text()
    assert "<address>127.0.0.1</address>" in profile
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
