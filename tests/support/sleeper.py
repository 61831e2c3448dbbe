"""Test-only launcher node without ROS: starts a grandchild (``sleep``), prints both PIDs, then waits.

``python -m tests.support.sleeper [EXIT_AFTER_S [EXIT_CODE]]``: with EXIT_AFTER_S it exits by itself with
EXIT_CODE (default 3) and leaves the grandchild behind; otherwise it waits until a signal ends it (SIGINT
and SIGTERM end it with code 0; the grandchild is left to whoever kills the process group).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time


def main(argv: list[str]) -> int:
    args = [a for a in argv if not a.startswith("-") and ":=" not in a]
    grandchild = subprocess.Popen(["sleep", "600"])
    print(f"sleeper pid {os.getpid()} grandchild pid {grandchild.pid}", flush=True)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: sys.exit(0))
    if args:
        time.sleep(float(args[0]))
        print(f"sleeper exiting with {int(args[1]) if len(args) > 1 else 3}", flush=True)
        return int(args[1]) if len(args) > 1 else 3
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
