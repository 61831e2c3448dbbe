"""The committed synthetic site (``bags/site``) prepared once: ``rockar prepare all`` into a kept directory.

``prepared_committed_site(tmp_path_factory)`` runs :func:`rockar_tools.cli_prepare_all.run_chain` with
the default config (``config/prepare_site.yaml``, the committed site) into ``rockar-prepared-site-<checkout>/``
next to pytest's numbered base directories (``/tmp/pytest-of-USER/``; the project runs without the cache
provider), so it outlives a session.
The chain caches each stage by the hash of its inputs, config and code, so a later session (or another test
module of the same session) reuses it in well under a second, and a change to the code re-runs what it must.
About 35 s the first time on the 2-core machine.  Used by the field view tests (issue 22) and the end-to-end
replay.  Treat the directory as read-only: a test that writes (field notes) gives its own path.
"""

from __future__ import annotations

import fcntl
import hashlib
from pathlib import Path

import pytest


def prepared_committed_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The prepared directory of ``bags/site`` (stages discontinuities, susceptibility, template)."""
    from rockar_tools.cli_prepare_all import load_prepare_config, run_chain

    # one directory per checkout: two worktrees' code would otherwise re-run (and rewrite) each other's stages
    repo = Path(__file__).resolve().parents[2]
    out = (
        tmp_path_factory.getbasetemp().parent
        / f"rockar-prepared-site-{hashlib.sha1(str(repo).encode()).hexdigest()[:8]}"
    )
    out.mkdir(parents=True, exist_ok=True)
    cfg, base = load_prepare_config(None)
    # one writer at a time: parallel sessions (xdist, two worktrees' runs) would interleave stage outputs
    with open(out / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        status = run_chain(cfg, base, out, log=lambda s: None)
    assert status["template"] in ("ran", "cached"), status
    return out
