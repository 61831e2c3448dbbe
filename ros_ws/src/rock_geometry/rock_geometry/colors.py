"""The categorical colour table of joint sets, shared by the offline figures and layers and the AR view.

J1..Jn get matplotlib's ``tab10`` colours (``tab20`` beyond ten sets), as 8-bit sRGB, so a set looks the
same in every output; the values are matplotlib's, rounded (``rock_geometry/test`` checks them against it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["TAB10", "TAB20", "set_colors"]

# fmt: off
#: matplotlib ``tab10`` as 8-bit RGB
TAB10 = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
], dtype=np.uint8)
#: matplotlib ``tab20`` as 8-bit RGB
TAB20 = np.array([
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
    (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
    (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
    (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229),
], dtype=np.uint8)
# fmt: on
TAB10.flags.writeable = False
TAB20.flags.writeable = False


def set_colors(n: int) -> NDArray[np.uint8]:
    """(n, 3) uint8 categorical colours for joint sets (tab10, then tab20 when n > 10; cycling)."""
    table = TAB10 if n <= 10 else TAB20
    return table[np.arange(max(int(n), 0)) % len(table)].copy()
