"""Two hosts on one machine: the tablet and a viewer in their own network namespaces, joined by veth.

With the field defaults (discovery among loopback peers, UDP bound to loopback) the viewer
sees none of the tablet's topics; with the documented opt-in (SUBNET discovery,
or ROS_STATIC_PEERS) it discovers them and receives data. Each emulated host has
its own network namespace and its own /dev/shm. The namespaces and
addresses are this test's own (10.213.<n>.0/24 on a veth pair); nothing else
on the network is touched.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from conftest import wait_until

REPO = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.graph,
    pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2 (ip netns)"),
]


def sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=30)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str, str, str]]:
    """(ns_tablet, ip_tablet, ns_viewer, ip_viewer)."""
    tag = f"{os.getpid() % 10000}"
    a, b = f"rockar_tab_{tag}", f"rockar_view_{tag}"
    subnet = f"10.213.{os.getpid() % 250}"
    ip_a, ip_b = f"{subnet}.1", f"{subnet}.2"
    try:
        sh("ip", "netns", "add", a)
        sh("ip", "netns", "add", b)
        sh("ip", "link", "add", f"rkv{tag}a", "type", "veth", "peer", "name", f"rkv{tag}b")
        sh("ip", "link", "set", f"rkv{tag}a", "netns", a)
        sh("ip", "link", "set", f"rkv{tag}b", "netns", b)
        for ns, dev, addr in ((a, f"rkv{tag}a", ip_a), (b, f"rkv{tag}b", ip_b)):
            sh("ip", "-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            sh("ip", "-n", ns, "link", "set", dev, "up", "multicast", "on")
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        yield a, ip_a, b, ip_b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)


def in_ns(ns: str, args: list[str]) -> list[str]:
    """Run ``args`` as a process of host ``ns``: its network namespace and a private /dev/shm.

    A real second host does not share /dev/shm, and Fast DDS discovers over shared
    memory as well as UDP, so each emulated host mounts its own tmpfs there.
    """
    script = 'mount -t tmpfs -o size=256m rockar_shm /dev/shm && exec "$@"'
    return [
        "ip",
        "netns",
        "exec",
        ns,
        "unshare",
        "--mount",
        "--propagation",
        "private",
        "sh",
        "-c",
        script,
        "sh",
        *args,
    ]


def run_probe(ns: str, env: dict[str, str], seconds: float, topic: str | None) -> dict:
    args = [sys.executable, "-m", "tests.support.graph_probe", str(seconds)] + ([topic] if topic else [])
    res = subprocess.run(in_ns(ns, args), env=env, capture_output=True, text=True, timeout=seconds + 60, cwd=REPO)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


class Tablet:
    """The tablet host: a talker plus a same-host control probe, sharing that host's /dev/shm."""

    def __init__(self, ns: str, env: dict[str, str], tmp: Path) -> None:
        self.local_out = tmp / "local.json"
        py = sys.executable
        script = (
            f"{py} -m tests.support.talker & "
            f"{py} -m tests.support.graph_probe 25 /camera/image_raw > {self.local_out}.part && "
            f"mv {self.local_out}.part {self.local_out}; wait"
        )
        self.proc = subprocess.Popen(
            in_ns(ns, ["sh", "-c", script]),
            env=env,
            cwd=REPO,
            start_new_session=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )

    def local_probe(self) -> dict:
        wait_until(self.local_out.exists, timeout=60)
        return json.loads(self.local_out.read_text())

    def stop(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=5)


def env_for(base: dict[str, str], **extra: str) -> dict[str, str]:
    from rock_msgs_py import rosenv

    env = {
        k: v for k, v in base.items() if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE")
    }
    env.update(extra)
    return rosenv.ros_environment(env)


def test_field_default_exposes_nothing_to_another_host(two_hosts, ros_env, tmp_path: Path) -> None:
    ns_a, _, ns_b, _ = two_hosts
    from rock_msgs_py import rosenv
    from rock_tracking.security import exposure, graph_pids

    env = env_for(ros_env)  # the field default
    assert not rosenv.network_mode(env).remote
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"  # the loopback profile alone decides
    tablet = Tablet(ns_a, env, tmp_path)
    try:
        # the tablet's participants, read from the kernel's tables of their own namespace: not one socket
        # beyond loopback (no send socket on 0.0.0.0 or the veth address either)
        wait_until(lambda: len(graph_pids(int(env["ROS_DOMAIN_ID"]))) >= 2, timeout=60)
        exposed = exposure(graph_pids(int(env["ROS_DOMAIN_ID"])))
        assert exposed["exposed_sockets"] == 0, exposed
        # same-host control: a probe on the tablet does receive the talker (so it is really up)
        assert tablet.local_probe()["received"] >= 5
        remote = run_probe(ns_b, env, 6, "/camera/image_raw")
        assert remote["publishers"] == 0  # not even discovered
        assert remote["received"] == 0
    finally:
        tablet.stop()


@pytest.mark.parametrize("mode", ["subnet", "static_peers"])
def test_remote_viewing_is_an_explicit_opt_in(two_hosts, ros_env, tmp_path: Path, mode: str) -> None:
    ns_a, ip_a, ns_b, ip_b = two_hosts
    if mode == "subnet":
        env_a = env_for(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
        env_b = env_for(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    else:
        env_a = env_for(ros_env, ROS_STATIC_PEERS=ip_b)
        env_b = env_for(ros_env, ROS_STATIC_PEERS=ip_a)
    assert env_a["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_profile_remote.xml")
    tablet = Tablet(ns_a, env_a, tmp_path)
    try:
        remote = run_probe(ns_b, env_b, 30, "/camera/image_raw")
        assert remote["publishers"] >= 1
        assert remote["received"] >= 5
    finally:
        tablet.stop()
