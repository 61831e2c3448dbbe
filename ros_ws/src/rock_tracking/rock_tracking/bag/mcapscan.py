"""Chunk-by-chunk reading of one ``.mcap`` file with every chunk CRC checked (shared by reader and repair).

An MCAP file written by :class:`~rock_tracking.bag.writer.BagWriter` is a sequence of records: header,
then chunks (each holding schemas, channels and messages, with the CRC-32 of its uncompressed
content) followed by their message indexes, then — only when closed cleanly — the summary (schemas,
channels, chunk indexes, statistics) and the footer.

:func:`scan_file` walks the records in order and checks every chunk's CRC. Where a record is corrupt
(bytes flipped or overwritten, a length field that points nowhere) or the file ends early, it does
not stop: it searches forward for the next intact chunk (a chunk record whose header is consistent
and whose content matches its CRC) and reads on from there, so every readable chunk after a
corrupt stretch is recovered, not only the prefix. Each unreadable stretch becomes a
:class:`LostRegion`: its byte offsets, why, the chunk numbers it held and their message counts and
time range (from the file's summary and message indexes when those survived).
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, Header, Message, MessageIndex, Schema
from mcap.stream_reader import breakup_chunk
from mcap.summary import Summary

from rock_tracking.bag.errors import BagError

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: bytes of a chunk record's fixed fields before its compression string: start, end, size (u64), crc (u32)
_CHUNK_FIXED = 8 + 8 + 8 + 4
_KNOWN_OPCODES = {int(op) for op in Opcode}
_COMPRESSIONS = ("", "zstd", "lz4")
_READ_ERRORS = (McapError, EOFError, ValueError, KeyError, IndexError, OSError, struct.error, zlib.error)


@dataclass
class FileInfo:
    """What one ``.mcap`` file holds (from its summary, or from a scan)."""

    path: Path
    channels: dict[int, Channel]
    schemas: dict[int, Schema]
    counts: dict[int, int]
    start_ns: int
    end_ns: int
    message_count: int
    truncated: bool = False


def split_index(path: Path) -> tuple[int, str]:
    """Sort key of a rosbag2 split file ``<name>_<N>.mcap``: N, then the name."""
    stem = path.stem
    tail = stem.rsplit("_", 1)[-1]
    return (int(tail), stem) if tail.isdigit() else (1 << 30, stem)


@dataclass
class GoodChunk:
    """A chunk that read back intact: its record's byte offsets [start, end) and message count."""

    number: int  # 0-based position among the file's chunks (as far as the scan can tell)
    start: int
    end: int
    messages: int


@dataclass
class LostRegion:
    """A stretch of the file that could not be read.

    ``start`` / ``end``: byte offsets [start, end); ``chunks``: numbers (0-based, file order) of the chunks
    it held, when the summary lists them; ``messages``: how many messages they held (None when neither
    the summary nor the message indexes say); ``start_ns`` / ``end_ns``: their log-time range (or, when
    unknown, the times of the intact chunks on either side)."""

    start: int
    end: int
    reason: str
    chunks: list[int] = field(default_factory=list)
    messages: int | None = None
    start_ns: int | None = None
    end_ns: int | None = None
    after_chunk: int | None = None  # the intact chunk just before it (when the summary cannot number it)

    def describe(self) -> str:
        where = f"bytes {self.start}-{self.end} ({self.end - self.start} bytes)"
        what = ""
        if self.chunks:
            numbers = ", ".join(f"#{c}" for c in self.chunks[:8]) + (" …" if len(self.chunks) > 8 else "")
            what = f", chunk{'s' if len(self.chunks) > 1 else ''} {numbers}"
        elif self.after_chunk is not None:
            what = f", after chunk #{self.after_chunk}"
        msgs = "" if self.messages is None else f", {self.messages} messages"
        span = ""
        if self.start_ns is not None and self.end_ns is not None:
            span = f", log time {self.start_ns / 1e9:.3f}-{self.end_ns / 1e9:.3f} s"
        return f"{where}{what}{msgs}{span}: {self.reason}"


@dataclass
class ScanResult:
    """What one ``.mcap`` file holds when read chunk by chunk with CRC checks."""

    path: Path
    profile: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    message_count: int = 0
    good: list[GoodChunk] = field(default_factory=list)
    lost: list[LostRegion] = field(default_factory=list)
    compression: str = ""
    complete: bool = False  # a footer was reached at the end of the file
    size: int = 0
    error: str = ""  # the first problem met ("" = none)
    expected_messages: int | None = None  # from the summary's statistics, when it survived
    orphans: int = 0  # messages in intact chunks whose channel record was lost

    @property
    def chunks(self) -> int:
        return len(self.good)

    @property
    def healthy(self) -> bool:
        """Complete, and every byte read back (no corrupt or missing stretch)."""
        return self.complete and not self.lost and not self.orphans

    @property
    def lost_bytes(self) -> int:
        return sum(r.end - r.start for r in self.lost)

    @property
    def lost_messages(self) -> int | None:
        """Messages known to be lost: the summary's count minus those read, else the regions' known counts."""
        if self.expected_messages is not None:
            return max(0, self.expected_messages - self.message_count)
        known = [r.messages for r in self.lost if r.messages is not None]
        return (sum(known) + self.orphans) if known or self.orphans else (None if self.lost else 0)

    def messages(self) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """The messages of the intact chunks, in file order (log-time order within a recorder's file)."""
        with open(self.path, "rb") as f:
            for g in self.good:
                f.seek(g.start)
                data = f.read(g.end - g.start)
                for record in _chunk_records(data):
                    if isinstance(record, Message):
                        channel = self.channels.get(record.channel_id)
                        if channel is not None:
                            yield self.schemas.get(channel.schema_id), channel, record

    def as_file_info(self) -> FileInfo:
        return FileInfo(
            path=self.path,
            channels=dict(self.channels),
            schemas=dict(self.schemas),
            counts=dict(self.counts),
            start_ns=self.start_ns or 0,
            end_ns=self.end_ns or 0,
            message_count=self.message_count,
            truncated=not self.healthy,
        )


def _chunk_records(record: bytes) -> list[object]:
    """The records inside a whole chunk record (opcode + length + body), CRC checked (raises on corruption)."""
    chunk = Chunk.read(_stream(record[9:]))
    return list(breakup_chunk(chunk, validate_crc=True))


def _stream(data: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(data))


def _plausible_chunk(mm: mmap.mmap | bytes, pos: int, size: int) -> int:
    """End offset of a chunk record at ``pos`` whose framing is self-consistent, else 0 (no CRC check)."""
    if pos + 9 + _CHUNK_FIXED + 4 + 8 > size or mm[pos] != Opcode.CHUNK:
        return 0
    (length,) = struct.unpack_from("<Q", mm, pos + 1)
    end = pos + 9 + length
    if end > size or length < _CHUNK_FIXED + 4 + 8:
        return 0
    body = pos + 9
    start_ns, end_ns, usize = struct.unpack_from("<QQQ", mm, body)
    (clen,) = struct.unpack_from("<I", mm, body + _CHUNK_FIXED)
    if clen > 8 or end_ns < start_ns:
        return 0
    comp = bytes(mm[body + _CHUNK_FIXED + 4 : body + _CHUNK_FIXED + 4 + clen])
    if comp.decode("ascii", "replace") not in _COMPRESSIONS:
        return 0
    (rlen,) = struct.unpack_from("<Q", mm, body + _CHUNK_FIXED + 4 + clen)
    if rlen != length - (_CHUNK_FIXED + 4 + clen + 8):
        return 0
    if comp == b"" and usize != rlen:
        return 0
    return int(end)


def _next_chunk(mm: mmap.mmap | bytes, pos: int, size: int) -> tuple[int, int, list[object]] | None:
    """The first intact chunk (framing consistent, content matching its CRC) at or after ``pos``."""
    while True:
        pos = mm.find(bytes([Opcode.CHUNK]), pos, size)
        if pos < 0:
            return None
        end = _plausible_chunk(mm, pos, size)
        if end:
            try:
                return pos, end, _chunk_records(bytes(mm[pos:end]))
            except _READ_ERRORS:
                pass
        pos += 1


def _read_summary(path: Path) -> tuple[Summary | None, str]:
    """The file's summary section (None when it is missing or unreadable) and why not."""
    try:
        with open(path, "rb") as f:
            summary = SeekingReader(f, record_size_limit=1 << 31).get_summary()
    except _READ_ERRORS as exc:
        return None, f"{type(exc).__name__}: {exc}"
    return summary, "" if summary is not None else "no summary section"


def _index_counts(mm: mmap.mmap | bytes, index: ChunkIndex, size: int) -> tuple[int | None, int | None, int | None]:
    """Messages of a chunk and their log-time range, from its message index records (None if unreadable)."""
    n = 0
    times: list[int] = []
    try:
        for offset in index.message_index_offsets.values():
            if offset + 9 > size or mm[offset] != Opcode.MESSAGE_INDEX:
                return None, None, None
            (length,) = struct.unpack_from("<Q", mm, offset + 1)
            if offset + 9 + length > size:
                return None, None, None
            mi = MessageIndex.read(_stream(bytes(mm[offset + 9 : offset + 9 + length])))
            n += len(mi.records)
            times += [t for t, _ in mi.records]
    except _READ_ERRORS:
        return None, None, None
    return n, (min(times) if times else None), (max(times) if times else None)


def scan_file(path: str | os.PathLike[str]) -> ScanResult:
    """Read every intact chunk of one ``.mcap`` file (CRC checked) and list what could not be read.

    Never raises for corruption or truncation (they become :attr:`ScanResult.lost`); raises
    :class:`BagError` for a file that is not MCAP at all or not a rosbag2 (``ros2`` profile) file."""
    p = Path(path)
    result = ScanResult(path=p, size=p.stat().st_size)
    if result.size == 0:
        result.error = "empty file (0 bytes)"
        return result
    with open(p, "rb") as f:
        head = f.read(8)
        if head != MCAP_MAGIC:
            raise BagError(f"{p}: not an MCAP file (starts with {head!r}, expected {MCAP_MAGIC!r})")
        if result.size <= 8:
            result.error = "only the MCAP magic, no records"
            result.lost.append(LostRegion(8, result.size, result.error))
            return result
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        _scan(mm, result)
    finally:
        mm.close()
    if result.profile and result.profile != "ros2":
        raise BagError(f"{p}: MCAP profile is {result.profile!r}, not 'ros2'; not a rosbag2 recording")
    return result


def _scan(mm: mmap.mmap, result: ScanResult) -> None:
    size = result.size
    summary, _why = _read_summary(result.path)
    if summary is not None:
        result.schemas.update(summary.schemas)
        result.channels.update(summary.channels)
        if summary.statistics is not None:
            result.expected_messages = summary.statistics.message_count
    pos = 8
    chunk_no = 0
    pending_msgs: list[Message] = []
    while pos < size:
        bad_at, reason = pos, ""
        if pos + 9 > size:
            reason = "the file ends inside a record (cut short)"
        else:
            op = mm[pos]
            (length,) = struct.unpack_from("<Q", mm, pos + 1)
            end = pos + 9 + length
            if op not in _KNOWN_OPCODES:
                reason = f"corrupt record (unknown opcode 0x{op:02x})"
            elif end > size:
                reason = (
                    "the file ends inside a record (cut short)"
                    if op == Opcode.CHUNK and _plausible_chunk(mm, pos, 1 << 62)
                    else f"corrupt record at {pos} (length {length} runs past the end of the file)"
                )
            else:
                try:
                    reason = _take_record(mm, pos, end, op, result, chunk_no, pending_msgs)
                except _READ_ERRORS as exc:
                    reason = f"corrupt {Opcode(op).name.lower()} record ({type(exc).__name__}: {exc})"
                if not reason:
                    if op == Opcode.CHUNK:
                        chunk_no += 1
                    if op == Opcode.FOOTER:
                        result.complete = end + 8 == size and mm[end:size] == MCAP_MAGIC
                        if result.complete:
                            break
                        reason = "no closing magic after the footer" if end + 8 >= size else "data after the footer"
                        bad_at = end
                    pos = end
                    if not reason:
                        continue
        # a bad stretch: read on at the next intact chunk
        found = _next_chunk(mm, bad_at + 1, size)
        stop = found[0] if found else size
        result.error = result.error or reason
        result.lost.append(LostRegion(bad_at, stop, reason))
        if found is None:
            break
        pos = found[0]
    _count_messages(result, pending_msgs)
    _describe_lost(mm, result, summary)


def _take_record(
    mm: mmap.mmap, pos: int, end: int, op: int, result: ScanResult, chunk_no: int, pending: list[Message]
) -> str:
    """Take one record in; "" when it read back, else why not."""
    if op == Opcode.CHUNK:
        if not _plausible_chunk(mm, pos, end):
            return "corrupt chunk header"
        try:
            records = _chunk_records(bytes(mm[pos:end]))
        except _READ_ERRORS as exc:
            return f"corrupt chunk ({type(exc).__name__}: {exc})"
        (clen,) = struct.unpack_from("<I", mm, pos + 9 + _CHUNK_FIXED)
        comp = bytes(mm[pos + 9 + _CHUNK_FIXED + 4 : pos + 9 + _CHUNK_FIXED + 4 + clen]).decode()
        result.compression = comp or result.compression
        msgs = [r for r in records if isinstance(r, Message)]
        for r in records:
            if isinstance(r, Schema):
                result.schemas.setdefault(r.id, r)
            elif isinstance(r, Channel):
                result.channels.setdefault(r.id, r)
        pending.extend(msgs)
        result.good.append(GoodChunk(chunk_no, pos, end, len(msgs)))
        return ""
    body = _stream(bytes(mm[pos + 9 : end]))
    if op == Opcode.HEADER:
        result.profile = Header.read(body).profile
    elif op == Opcode.SCHEMA:
        s = Schema.read(body)
        result.schemas.setdefault(s.id, s)
    elif op == Opcode.CHANNEL:
        c = Channel.read(body)
        result.channels.setdefault(c.id, c)
    elif op == Opcode.MESSAGE:
        return "a message outside a chunk (not written by a rosbag2 recorder)"
    return ""


def _count_messages(result: ScanResult, msgs: list[Message]) -> None:
    for m in msgs:
        if m.channel_id not in result.channels:
            result.orphans += 1
            continue
        result.counts[m.channel_id] = result.counts.get(m.channel_id, 0) + 1
        result.message_count += 1
        t = m.log_time
        result.start_ns = t if result.start_ns is None else min(result.start_ns, t)
        result.end_ns = t if result.end_ns is None else max(result.end_ns, t)
    if result.orphans:
        result.error = result.error or f"{result.orphans} messages whose channel record was lost"


def _describe_lost(mm: mmap.mmap, result: ScanResult, summary: Summary | None) -> None:
    """Chunk numbers, message counts and times of each lost region (summary and message indexes)."""
    indexes: list[ChunkIndex] = sorted(
        summary.chunk_indexes if summary is not None else [], key=lambda c: c.chunk_start_offset
    )
    good_starts = {g.start for g in result.good}
    if indexes:  # the summary numbers the chunks: renumber the intact ones by it
        number = {c.chunk_start_offset: i for i, c in enumerate(indexes)}
        for g in result.good:
            g.number = number.get(g.start, g.number)
    for region in result.lost:
        inside = [
            (i, c)
            for i, c in enumerate(indexes)
            if region.start <= c.chunk_start_offset < region.end and c.chunk_start_offset not in good_starts
        ]
        if inside:
            region.chunks = [i for i, _ in inside]
            counts = [_index_counts(mm, c, result.size) for _, c in inside]
            region.messages = None if any(n is None for n, _, _ in counts) else sum(n or 0 for n, _, _ in counts)
            region.start_ns = min(c.message_start_time for _, c in inside)
            region.end_ns = max(c.message_end_time for _, c in inside)
            continue
        before = [g for g in result.good if g.end <= region.start]
        after = [g for g in result.good if g.start >= region.end]
        region.after_chunk = before[-1].number if before else None
        region.start_ns, region.end_ns = _chunk_times(mm, before[-1] if before else None, after[0] if after else None)


def _chunk_times(mm: mmap.mmap, before: GoodChunk | None, after: GoodChunk | None) -> tuple[int | None, int | None]:
    """The last log time of the intact chunk before and the first of the one after (the lost span's bounds)."""
    lo = struct.unpack_from("<Q", mm, before.start + 9 + 8)[0] if before else None
    hi = struct.unpack_from("<Q", mm, after.start + 9)[0] if after else None
    return lo, hi
