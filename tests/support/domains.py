"""ROS domain ids for tests: distinct per test, and disjoint between pytest-xdist workers.

Tests in one worker run one after another, so a test only needs an id that no test of *another* worker
can hold at the same moment: each worker draws from its own slice of 100–230 (the whole range without
xdist). Within the slice the id is a hash of ``key`` (the test id) and the process id, as before, so two
sessions on one machine (two checkouts, or a user's own graph in a fixed domain) rarely meet.
"""

from __future__ import annotations

import os
import zlib

FIRST, COUNT = 100, 131  # domains 100..230: ports below 65535 with the default participant offsets


def worker_slice() -> tuple[int, int]:
    """(first id, number of ids) of this pytest-xdist worker's slice (the whole range without xdist)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1))
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    span = max(1, COUNT // workers)
    return FIRST + (index % workers) * span, span


def domain_id_for(key: str) -> int:
    """A ``ROS_DOMAIN_ID`` for ``key`` (a test id, a temporary path) in this worker's slice."""
    first, span = worker_slice()
    return first + zlib.crc32(f"{key}:{os.getpid()}".encode()) % span
