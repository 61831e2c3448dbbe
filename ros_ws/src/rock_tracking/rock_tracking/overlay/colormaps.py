"""matplotlib's colour maps as a committed table, so the live renderer never imports matplotlib.

Importing matplotlib costs the overlay renderer ~0.3 s of CPU at start-up (0.8 s wall on a busy machine:
a restarted node is back that much later) only to read 256 colours.  ``rock_tracking/data/colormaps.npz``
holds every colour map of the matplotlib release it was written with, sampled as the offline figures sample
them: ``round(cmap(linspace(0, 1, 256))[:, :3] * 255)`` as uint8 RGB (82 kB, 182 maps with their ``_r``
reversals).  ``tests`` check the table against the installed matplotlib, map by map.  A name the table does
not know (a newer matplotlib's map) is looked up in matplotlib itself, imported then.

Regenerate after a matplotlib upgrade: ``python -m rock_tracking.overlay.colormaps --write``.
"""

from __future__ import annotations

import argparse
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

TABLE = Path(__file__).resolve().parent.parent / "data" / "colormaps.npz"
U8 = NDArray[np.uint8]


def sample(cmap: object) -> U8:
    """(256, 3) uint8 RGB of a matplotlib ``Colormap`` (the sampling of the table)."""
    rgba = np.asarray(cmap(np.linspace(0.0, 1.0, 256)), np.float64)  # type: ignore[operator]
    return np.round(rgba[:, :3] * 255.0).astype(np.uint8)


@lru_cache(maxsize=1)
def _table() -> dict[str, U8]:
    """The committed table: name -> (256, 3) uint8 RGB (empty if the file is missing)."""
    if not TABLE.is_file():
        return {}
    with np.load(TABLE) as z:
        names, luts = [str(n) for n in z["names"]], np.asarray(z["luts"], np.uint8)
    out: dict[str, U8] = {}
    for name, lut in zip(names, luts):
        lut = np.ascontiguousarray(lut)
        lut.setflags(write=False)
        out[name] = lut
    return out


def _matplotlib_names() -> list[str]:
    import matplotlib

    return sorted(matplotlib.colormaps)


def colormap_names() -> list[str]:
    """Every accepted colour map name (the table's)."""
    return sorted(_table()) or _matplotlib_names()


def is_colormap(name: str) -> bool:
    """Whether ``name`` is a colour map: in the table, else in the installed matplotlib (imported then)."""
    return name in _table() or name in _matplotlib_names()


@lru_cache(maxsize=32)
def lookup(name: str) -> U8 | None:
    """(256, 3) uint8 RGB table of matplotlib colour map ``name`` (read-only); None for an unknown name
    (:func:`rock_tracking.overlay.legend.colormap_lut` says so)."""
    lut = _table().get(name)
    if lut is not None:
        return lut
    import matplotlib

    if name not in matplotlib.colormaps:
        return None
    lut = sample(matplotlib.colormaps[name])
    lut.setflags(write=False)
    return lut


def write_table(path: Path = TABLE) -> int:
    """Write every colour map of the installed matplotlib to ``path``; returns the number of maps."""
    import matplotlib

    names = _matplotlib_names()
    luts = np.stack([sample(matplotlib.colormaps[n]) for n in names])
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        np.savez_compressed(f, names=np.array(names), luts=luts)
    return len(names)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Write matplotlib's colour maps to the overlay's committed table.")
    ap.add_argument("--write", action="store_true", help=f"write {TABLE}")
    args = ap.parse_args(argv)
    if not args.write:
        ap.print_help()
        return 0
    n = write_table()
    print(f"{n} colour maps written to {TABLE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
