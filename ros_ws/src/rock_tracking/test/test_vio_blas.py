"""The VIO node's process runs BLAS on one thread (issue 24: the sliding window's products ran multi-threaded)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("threadpoolctl")

CHECK = """
import json
import numpy as np
from threadpoolctl import threadpool_info
from rock_tracking.vio.blas import pin_blas_threads
def pools():
    return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
before = pools()
pin_blas_threads()
after = pools()
a = np.random.default_rng(0).normal(size=(75, 75))
print(json.dumps({"before": before, "after": after, "err": float(np.abs(a @ np.linalg.inv(a) - np.eye(75)).max())}))
"""


def test_the_vio_pins_every_blas_pool_to_one_thread() -> None:
    # in a child process that starts with a two-thread pool, so this process keeps its own pools
    env = dict(os.environ, OPENBLAS_NUM_THREADS="2")
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if not got["before"]:
        pytest.skip("this NumPy has no BLAS that threadpoolctl knows")
    assert got["before"] == [2] * len(got["before"]), got  # the pool started at two threads
    assert got["after"] == [1] * len(got["before"]), got  # every pool is one thread after the pin
    assert got["err"] < 1e-8  # and BLAS still computes
