"""The map server's layers as loaded, kept on disk: a restart reads one ``.npz`` instead of re-parsing the PLYs.

:func:`rock_susceptibility.kin_outputs.load_layers` parses each layer's PLY (trimesh) and, with a voxel size,
thins it (numba): 1.1-1.6 s of CPU on every start of the map server.  :func:`load_layers_cached` keeps what it
returned in ``CACHE_DIR/layers_<name hash>.npz`` (default ``DIR/.cache/``, next to the prepared data, so it goes
with it) and loads that on the next start when it still matches.

Never trusted blindly.  The file holds its key: the cache format, the directory, the layers, ``voxel_m`` and,
for ``susceptibility.json`` and each layer file, its size, ``mtime_ns`` and ``ctime_ns`` (ctime changes whenever
a file is written or replaced, even when a copy tool restores the mtime).  It also holds a CRC-32 of every
array.  A key that differs (an input changed: stale), a file that cannot be read, a CRC, dtype or shape that
does not match (corrupt) all rebuild the cache from the PLYs, with a log line saying which and why.  The file is
written to a temporary file in the same directory and renamed over the old one (atomic: a reader sees the old
file or the new one, never a half-written one).  A cache directory that cannot be written only costs speed
(logged): the layers are then read from the PLYs on every start.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rock_susceptibility.kin_outputs import LAYER_FIELD, LAYER_FILES, SUMMARY_FILE, load_layers, read_summary

#: bumped when the file's layout changes (an older file is then stale)
CACHE_VERSION = 1
CACHE_SUBDIR = ".cache"

Layers = dict[str, dict[str, NDArray[Any]]]
#: dtype and trailing shape of each array of a layer (``field`` stands for the layer's LAYER_FIELD)
_ARRAYS = {"xyz": (np.float32, (3,)), "rgb": (np.uint8, (3,)), "field": (np.float32, ())}


class CacheInvalid(Exception):
    """The cache file is unreadable, corrupt or stale (the message says which)."""


def _stat(p: Path) -> dict[str, Any]:
    st = p.stat()
    return {"file": p.name, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns}


def cache_key(directory: str | Path, layers: list[str], voxel_m: float) -> dict[str, Any]:
    """What a cache file must have been made from: the inputs' sizes and times, the layers, ``voxel_m`` [m].

    Raises FileNotFoundError / FormatVersionError (:func:`read_summary`) like :func:`load_layers`.
    """
    d = Path(directory).resolve()
    summary = read_summary(d)
    files = [_stat(d / SUMMARY_FILE)]
    for layer in layers:
        name = summary.get("files", {}).get(layer, LAYER_FILES.get(layer, ""))
        p = d / name
        files.append(_stat(p) if name and p.is_file() else {"file": name, "missing": True})
    return {
        "cache_version": CACHE_VERSION,
        "directory": str(d),
        "layers": list(layers),
        "voxel_m": float(voxel_m),
        "inputs": files,
    }


def cache_path(directory: str | Path, layers: list[str], voxel_m: float, cache_dir: str | Path | None = None) -> Path:
    """The cache file of these layers of ``directory`` at ``voxel_m``: one file per (directory, layers, voxel
    size), overwritten when its inputs change (so stale files do not pile up)."""
    d = Path(directory).resolve()
    name = json.dumps([str(d), list(layers), float(voxel_m)])
    digest = hashlib.sha256(name.encode()).hexdigest()[:16]
    return Path(cache_dir) / f"layers_{digest}.npz" if cache_dir else d / CACHE_SUBDIR / f"layers_{digest}.npz"


def _crc(a: NDArray[Any]) -> int:
    return zlib.crc32(np.ascontiguousarray(a).view(np.uint8).reshape(-1).data)


def read_cache(path: Path, key: dict[str, Any]) -> Layers:
    """The layers in cache file ``path`` if it was made from ``key`` and is intact; raises :class:`CacheInvalid`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            if meta.get("key") != key:
                raise CacheInvalid("stale: " + _what_changed(meta.get("key"), key))
            out: Layers = {}
            for layer in key["layers"]:
                field = LAYER_FIELD[layer]
                arrays: dict[str, NDArray[Any]] = {}
                for part, (dtype, tail) in _ARRAYS.items():
                    name = field if part == "field" else part
                    a = z[f"{layer}.{name}"]
                    if a.dtype != dtype or a.shape[1:] != tail:
                        raise CacheInvalid(f"corrupt: {layer}.{name} is {a.dtype} {a.shape}")
                    if _crc(a) != meta["crc32"][f"{layer}.{name}"]:
                        raise CacheInvalid(f"corrupt: {layer}.{name} fails its CRC-32")
                    arrays[name] = a
                if len({len(a) for a in arrays.values()}) != 1:
                    raise CacheInvalid(f"corrupt: the arrays of {layer} differ in length")
                out[layer] = arrays
            return out
    except CacheInvalid:
        raise
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
        raise CacheInvalid(f"unreadable ({type(exc).__name__}: {exc})") from exc


def _what_changed(old: Any, new: dict[str, Any]) -> str:
    """A short reason why key ``old`` is not ``new``."""
    if not isinstance(old, dict):
        return "no key in the file"
    for k in ("cache_version", "directory", "layers", "voxel_m"):
        if old.get(k) != new[k]:
            return f"{k} {old.get(k)!r} -> {new[k]!r}"
    changed = [n["file"] for o, n in zip(old.get("inputs", []), new["inputs"], strict=False) if o != n]
    return f"{', '.join(changed) or 'the input files'} changed"


def write_cache(path: Path, key: dict[str, Any], data: Layers) -> None:
    """Write ``data`` with its ``key`` and CRCs to ``path`` atomically (temporary file, fsync, rename)."""
    arrays = {f"{layer}.{name}": np.ascontiguousarray(a) for layer, d in data.items() for name, a in d.items()}
    meta = {"key": key, "crc32": {k: _crc(a) for k, a in arrays.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            payload: dict[str, Any] = {"meta": np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays}
            np.savez(f, **payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_layers_cached(
    directory: str | Path,
    layers: list[str] | None = None,
    voxel_m: float = 0.0,
    cache_dir: str | Path | None = None,
    log: Callable[[str], None] = print,
) -> tuple[Layers, str]:
    """:func:`load_layers` (same arrays) through the cache file :func:`cache_path`.

    Returns ``(layers, how)``: ``how`` is ``"cache"`` (read from the cache file), ``"built"`` (no cache file
    yet: read from the PLYs and written), ``"rebuilt"`` (the file was stale or corrupt: logged) or
    ``"uncached"`` (the cache file could not be written: logged).
    """
    names = list(layers or LAYER_FIELD)
    key = cache_key(directory, names, voxel_m)
    path = cache_path(directory, names, voxel_m, cache_dir)
    how = "built"
    if path.is_file():
        try:
            return read_cache(path, key), "cache"
        except CacheInvalid as exc:
            log(f"layer cache {path}: {exc}; rebuilding it from the PLY files")
            how = "rebuilt"
    data, _summary = load_layers(directory, names, voxel_m)
    try:
        write_cache(path, key, data)
    except OSError as exc:
        log(f"layer cache {path}: cannot write it ({exc}); the layers are read from the PLY files on every start")
        how = "uncached"
    return data, how
