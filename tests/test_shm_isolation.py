"""Graph tests pass beside another ROS 2 graph on the same machine (issue 25).

The shared-memory leak check of ``conftest.py`` counted every Fast DDS segment that appeared in
``/dev/shm`` during a test, whoever made it: a user's ROS 2 program (or another test run) beside
``./rockar test`` failed graph tests with "segments left".  Here another graph runs for the whole test,
in another domain and outside this test's process tree, and is SIGKILLed in the middle (so its
segments really are left behind), while this test runs its own talker -> probe graph.  The check must
pass (the autouse fixture runs on this test too) and must still see this test's own segments.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest

from conftest import ShmOwners, _shm_segments, own_shm_leftovers, wait_until
from rock_msgs_py import rosenv

pytestmark = pytest.mark.graph


def _start_foreign_talker(env: dict[str, str]) -> int:
    """A talker that is not this test's child: started through a shell that exits at once, so it is
    re-parented (to init or a subreaper) and outside this test's process tree, like any other program."""
    out = subprocess.run(
        [
            "sh",
            "-c",
            f'"{sys.executable}" -m tests.support.talker --ros-args -p rate_hz:=50.0 '
            ">/dev/null 2>&1 </dev/null & echo $!",
        ],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=10,
    )
    return int(out.stdout.strip())


def _segments_of(pid: int) -> set[str]:
    """The Fast DDS participant segments process ``pid`` maps now (not its ports)."""
    return {
        n
        for n in map(rosenv.shm_owner_name, rosenv.shm_files_of([pid]))
        if n.startswith("fastrtps_") and "_port" not in n
    }


@pytest.fixture(scope="module")
def foreign_pids() -> Iterator[list[int]]:
    """PIDs of the foreign graph's processes a test starts; they are ended (SIGKILL) only after the test's own
    teardown, so the leak check of ``conftest.py`` runs while the foreign graph is alive, as it would beside a
    user's ROS 2 program."""
    pids: list[int] = []
    yield pids
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    rosenv.clean_shm()  # what the killed foreign participants left (segments no live process holds)


def test_graph_test_passes_beside_a_foreign_graph_in_another_domain(
    ros_env, ros_domain, ros_probe, spawn, foreign_pids
) -> None:
    from sensor_msgs.msg import Image

    before = _shm_segments()
    owners = ShmOwners().start()
    try:
        foreign = _start_foreign_talker({**ros_env, "ROS_DOMAIN_ID": str((ros_domain + 57) % 233)})
        foreign_pids.append(foreign)
        assert foreign not in rosenv.process_tree(os.getpid())
        foreign_segments = wait_until(lambda: _segments_of(foreign), timeout=30)
        # this test's own graph: a talker process -> the probe, in the test's domain
        got = ros_probe.subscribe("camera/image_raw", Image)
        talker = spawn([sys.executable, "-m", "tests.support.talker", "--ros-args", "-p", "rate_hz:=50.0"])
        wait_until(lambda: len(got) >= 5, timeout=30)
        mine = wait_until(lambda: owners.own(_segments_of(talker.pid)), timeout=10)
        # SIGKILL this test's own talker: its segments are left behind, and they are seen as this test's
        talker.kill()
        talker.wait(timeout=10)
    finally:
        owners.stop()
    assert mine and owners.own(mine) == mine
    assert foreign_segments and not owners.own(foreign_segments), "another program's segments counted as ours"
    # the check: the own killed talker's segments are cleaned up, the live foreign ones are not this test's
    assert own_shm_leftovers(before, owners) == set()
    assert foreign_segments <= _shm_segments()  # still there (alive, in another domain): the fixture must pass
