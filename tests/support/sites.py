"""DFN sites that several test modules of one pytest process share.

A default 15 x 12 m DFN site costs up to a minute to build on a busy 2-core machine, and the discontinuity,
kinematics and template tests each need the same seeds. The sites are built once per process and their
arrays are made read-only, so a test that writes into a shared site fails loudly instead of changing the
next test's input.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_sim.site import Site


@cache
def default_site(seed: int, face_set: int | None = None) -> Site:
    """``generate_dfn_site(default_dfn_spec(seed, face_set=face_set))``, built once per test process (read only)."""
    site = generate_dfn_site(default_dfn_spec(seed, face_set=face_set))
    for value in vars(site).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return site
