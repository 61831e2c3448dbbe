"""The map server's layer cache: a second load reads it, a changed input or voxel size is stale, corruption is
caught and rebuilt, an unwritable cache directory only costs speed."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from rock_susceptibility import layer_cache
from rock_susceptibility.cloud_io import write_ply
from rock_susceptibility.kin_outputs import FORMAT_VERSION, LAYER_FIELD, LAYER_FILES, SUMMARY_FILE, load_layers
from rock_susceptibility.layer_cache import cache_path, load_layers_cached

LAYERS = ["planar", "joint_sets"]


def _write_layer(d: Path, layer: str, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    field = LAYER_FIELD[layer]
    vals = rng.integers(0, 3, n).astype(np.float32) if field == "set_id" else rng.random(n).astype(np.float32)
    write_ply(
        d / LAYER_FILES[layer],
        rng.uniform(0, 5, (n, 3)),
        rgb=rng.integers(0, 256, (n, 3)).astype(np.uint8),
        fields={field: vals},
    )


@pytest.fixture
def prepared(tmp_path: Path) -> Path:
    """A minimal prepared susceptibility directory: the summary and two layer PLYs."""
    d = tmp_path / "susceptibility"
    d.mkdir()
    (d / SUMMARY_FILE).write_text(json.dumps({"format_version": FORMAT_VERSION}))
    for k, layer in enumerate(LAYERS):
        _write_layer(d, layer, 400 + 100 * k, seed=k)
    return d


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for layer in a:
        assert a[layer].keys() == b[layer].keys()
        for name in a[layer]:
            np.testing.assert_array_equal(a[layer][name], b[layer][name])
            assert a[layer][name].dtype == b[layer][name].dtype


def _no_ply_reads(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*_a: object, **_k: object) -> None:
        raise AssertionError("the PLY files were parsed although the cache is valid")

    monkeypatch.setattr(layer_cache, "load_layers", fail)


def test_second_load_reads_the_cache_with_the_same_arrays(prepared: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    logs: list[str] = []
    first, how = load_layers_cached(prepared, LAYERS, 0.5, log=logs.append)
    assert how == "built" and not logs
    assert cache_path(prepared, LAYERS, 0.5).is_file()
    assert cache_path(prepared, LAYERS, 0.5).parent == prepared / ".cache"
    _same(first, load_layers(prepared, LAYERS, 0.5)[0])
    _no_ply_reads(monkeypatch)
    second, how = load_layers_cached(prepared, LAYERS, 0.5, log=logs.append)
    assert how == "cache" and not logs
    _same(first, second)
    assert not list((prepared / ".cache").glob("*.tmp"))  # the atomic write left no temporary file


def test_a_changed_input_or_voxel_size_rebuilds(prepared: Path) -> None:
    logs: list[str] = []
    load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)
    _write_layer(prepared, "planar", 300, seed=7)  # new content, another size
    data, how = load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)
    assert how == "rebuilt" and len(data["planar"]["xyz"]) == 300
    assert "stale" in logs[-1] and "planar.ply changed" in logs[-1]
    # same size, only the file times change (a re-run of prepare writing the same number of points)
    st = (prepared / "planar.ply").stat()
    os.utime(prepared / "planar.ply", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)[1] == "rebuilt"
    assert load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)[1] == "cache"
    # another voxel size is another cache file, its own "built"
    assert load_layers_cached(prepared, LAYERS, 1.0, log=logs.append)[1] == "built"
    assert load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)[1] == "cache"


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage", "rewritten"])
def test_a_corrupt_cache_is_detected_and_rebuilt(prepared: Path, damage: str) -> None:
    logs: list[str] = []
    good, _ = load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)
    path = cache_path(prepared, LAYERS, 0.0)
    raw = bytearray(path.read_bytes())
    if damage == "flip":  # bytes inside the arrays: the zip's directory still reads, the CRC must catch it
        mid = len(raw) // 2
        raw[mid : mid + 16] = bytes(b ^ 0xFF for b in raw[mid : mid + 16])
    elif damage == "truncate":
        raw = raw[: len(raw) // 3]
    elif damage == "garbage":
        raw = bytearray(b"not a cache file at all")
    if damage == "rewritten":  # a valid zip whose array is not what its key's CRC says (e.g. edited by hand)
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["planar.susceptibility"] = arrays["planar.susceptibility"] * 0.5
        with path.open("wb") as f:
            np.savez(f, **arrays)
    else:
        path.write_bytes(bytes(raw))
    data, how = load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)
    assert how == "rebuilt"
    assert "corrupt" in logs[-1] or "unreadable" in logs[-1], logs
    _same(good, data)
    assert load_layers_cached(prepared, LAYERS, 0.0, log=logs.append)[1] == "cache"


def test_an_unwritable_cache_dir_only_costs_speed(prepared: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("x")  # a cache "directory" below a regular file cannot be made
    logs: list[str] = []
    data, how = load_layers_cached(prepared, LAYERS, 0.0, cache_dir=blocker / "cache", log=logs.append)
    assert how == "uncached" and "cannot write" in logs[-1]
    _same(data, load_layers(prepared, LAYERS, 0.0)[0])
