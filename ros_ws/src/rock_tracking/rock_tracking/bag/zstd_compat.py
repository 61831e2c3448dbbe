"""Let the ``mcap`` package compress / decompress zstd chunks without the ``zstandard`` module.

``mcap`` 1.x looks for ``zstandard``; the project's lock has ``backports.zstd``
(Python 3.14's ``compression.zstd``, which rosbags uses).  :func:`install`
gives ``mcap.writer`` and ``mcap.stream_reader`` a two-function adapter when
``zstandard`` is missing, so zstd bags are written and read by one library.
"""

from __future__ import annotations

import sys


class _ZstdAdapter:
    """The part of the ``zstandard`` API that ``mcap`` calls."""

    def __init__(self) -> None:
        if sys.version_info >= (3, 14):
            from compression import zstd
        else:
            from backports import zstd
        self._zstd = zstd

    def compress(self, data: bytes) -> bytes:
        return self._zstd.compress(data)

    def decompress(self, data: bytes, max_output_size: int = 0) -> bytes:
        return self._zstd.decompress(data)


def install() -> None:
    """Install the adapter into ``mcap`` if ``zstandard`` is not importable (idempotent)."""
    import mcap.stream_reader
    import mcap.writer

    if mcap.writer.zstandard is not None and mcap.stream_reader.zstandard is not None:
        return
    adapter = _ZstdAdapter()
    if mcap.writer.zstandard is None:
        mcap.writer.zstandard = adapter  # type: ignore[assignment]
    if mcap.stream_reader.zstandard is None:
        mcap.stream_reader.zstandard = adapter  # type: ignore[assignment]
