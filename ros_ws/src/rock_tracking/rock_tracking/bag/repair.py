"""Recover bags cut short (recorder SIGKILL-ed, power loss, full disk).

An MCAP file written by :class:`~rock_tracking.bag.writer.BagWriter` is a
sequence of records: header, then chunks (each holding schemas, channels and
messages) with their message indexes, then — only when closed cleanly — the
summary and footer.  :func:`scan_file` reads the records in order and stops at
the first incomplete or corrupt one (CRC checked), so everything up to the last
completed chunk is recovered.  :func:`repair_bag` rewrites such files with a
full summary and rebuilds ``metadata.yaml`` from all files of the bag, and
reports what was lost.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Header, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from .errors import BagError
from .msgdef import qos_from_yaml  # noqa: F401  (re-exported for info/repair users)
from .reader import MCAP_MAGIC, BagMessage, _FileInfo, _split_index, inspect_file
from .writer import LIBRARY, build_metadata


@dataclass
class ScanResult:
    """What the readable prefix of one ``.mcap`` file holds."""

    path: Path
    profile: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    message_count: int = 0
    chunks: int = 0
    compression: str = ""
    complete: bool = False  # a footer was reached
    good_bytes: int = 0  # offset just after the last record read completely
    size: int = 0
    error: str = ""

    @property
    def lost_bytes(self) -> int:
        return max(0, self.size - self.good_bytes) if not self.complete else 0

    def messages(self) -> Iterator[BagMessage]:
        """The recovered messages in file order (log-time order within a recorder's file)."""
        for record in _records(self.path, stop_at=self.good_bytes):
            if isinstance(record, Message):
                channel = self.channels.get(record.channel_id)
                if channel is None:
                    continue
                schema = self.schemas.get(channel.schema_id)
                yield BagMessage(
                    channel.topic, schema.name if schema else "", record.log_time, record.data, record.publish_time
                )

    def as_file_info(self) -> _FileInfo:
        return _FileInfo(
            path=self.path,
            channels=dict(self.channels),
            schemas=dict(self.schemas),
            counts=dict(self.counts),
            start_ns=self.start_ns or 0,
            end_ns=self.end_ns or 0,
            message_count=self.message_count,
            truncated=not self.complete,
        )


def _records(path: Path, stop_at: int | None = None, result: ScanResult | None = None) -> Iterator[object]:
    """Records of ``path`` in order, chunks broken up (CRC-checked); stops quietly at the first bad record."""
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=True, emit_chunks=True, record_size_limit=1 << 31)
        if f.read(8) != MCAP_MAGIC:
            if result is not None:
                result.error = "not an MCAP file (bad magic)"
            return
        it = reader.records
        while True:
            if stop_at is not None and f.tell() >= stop_at:
                return
            try:
                record = next(it)
            except StopIteration:
                return
            except (McapError, EOFError, ValueError, KeyError, IndexError, OSError, MemoryError) as exc:
                if result is not None:
                    result.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                return
            if isinstance(record, Chunk):
                try:
                    inner = list(breakup_chunk(record, validate_crc=True))
                except (McapError, EOFError, ValueError, KeyError, IndexError, OSError) as exc:
                    if result is not None:
                        result.error = f"corrupt chunk ({type(exc).__name__}: {exc})"
                    return
                if result is not None:
                    result.chunks += 1
                    result.compression = record.compression or result.compression
                yield from inner
            else:
                yield record
            if result is not None:
                result.good_bytes = f.tell()
            if isinstance(record, Footer):
                if result is not None:
                    result.complete = True
                return


def scan_file(path: str | os.PathLike[str]) -> ScanResult:
    """Read the readable prefix of one ``.mcap`` file (never raises for truncation; BagError if not MCAP)."""
    p = Path(path)
    result = ScanResult(path=p, size=p.stat().st_size)
    with open(p, "rb") as f:
        head = f.read(8)
    if head != MCAP_MAGIC:
        if result.size == 0:
            result.error = "empty file"
            return result
        raise BagError(f"{p}: not an MCAP file (starts with {head!r}); nothing to repair")
    for record in _records(p, result=result):
        if isinstance(record, Header):
            result.profile = record.profile
        elif isinstance(record, Schema):
            result.schemas[record.id] = record
        elif isinstance(record, Channel):
            result.channels[record.id] = record
        elif isinstance(record, Message):
            if record.channel_id not in result.channels:
                continue
            result.counts[record.channel_id] = result.counts.get(record.channel_id, 0) + 1
            result.message_count += 1
            t = record.log_time
            result.start_ns = t if result.start_ns is None else min(result.start_ns, t)
            result.end_ns = t if result.end_ns is None else max(result.end_ns, t)
    if result.good_bytes == 0 and result.size >= 8:
        result.good_bytes = 8
    if result.profile and result.profile != "ros2":
        raise BagError(f"{p}: MCAP profile is {result.profile!r}, not 'ros2'; not a rosbag2 recording")
    return result


@dataclass
class FileRepair:
    path: str
    status: str  # "ok" | "repaired" | "empty"
    messages: int
    lost_bytes: int
    error: str = ""
    last_log_time_ns: int | None = None


@dataclass
class RepairReport:
    bag: str
    files: list[FileRepair]
    metadata_written: bool

    @property
    def repaired(self) -> bool:
        return any(f.status != "ok" for f in self.files) or self.metadata_written

    @property
    def messages(self) -> int:
        return sum(f.messages for f in self.files)

    @property
    def lost_bytes(self) -> int:
        return sum(f.lost_bytes for f in self.files)


def rewrite_file(scan: ScanResult, out_path: Path) -> None:
    """Write the recovered content of ``scan`` as a complete MCAP file at ``out_path``."""
    compression = CompressionType.ZSTD if scan.compression == "zstd" else CompressionType.NONE
    with open(out_path, "wb") as f:
        w = Writer(f, compression=compression)
        w.start(profile="ros2", library=LIBRARY)
        schema_map: dict[int, int] = {}
        for sid, s in scan.schemas.items():
            schema_map[sid] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        chan_map: dict[int, int] = {}
        for cid, c in scan.channels.items():
            chan_map[cid] = w.register_channel(
                topic=c.topic,
                message_encoding=c.message_encoding,
                schema_id=schema_map.get(c.schema_id, 0),
                metadata=dict(c.metadata),
            )
        for record in _records(scan.path, stop_at=scan.good_bytes):
            if isinstance(record, Message) and record.channel_id in chan_map:
                w.add_message(
                    channel_id=chan_map[record.channel_id],
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
        w.finish()
        f.flush()
        os.fsync(f.fileno())


def _summary_rows(path: Path) -> tuple[tuple[str, int | None, int | None, int], dict[str, tuple[str, str, str, int]]]:
    info = inspect_file(path)
    topics: dict[str, tuple[str, str, str, int]] = {}
    for cid, ch in info.channels.items():
        schema = info.schemas[ch.schema_id]
        prev = topics.get(ch.topic)
        n = info.counts.get(cid, 0) + (prev[3] if prev else 0)
        topics[ch.topic] = (
            schema.name,
            str(ch.metadata.get("offered_qos_profiles", "")),
            str(ch.metadata.get("topic_type_hash", "")),
            n,
        )
    start = info.start_ns if info.message_count else None
    end = info.end_ns if info.message_count else None
    return (path.name, start, end, info.message_count), topics


def write_metadata_for(directory: Path, files: list[Path]) -> None:
    """(Re)build ``directory/metadata.yaml`` from the summaries of complete ``files``."""
    import yaml

    file_rows = []
    topics: dict[str, tuple[str, str, str, int]] = {}
    for f in files:
        row, t = _summary_rows(f)
        file_rows.append(row)
        for name, (msgtype, qos, h, n) in t.items():
            prev = topics.get(name)
            topics[name] = (msgtype, qos or (prev[1] if prev else ""), h, n + (prev[3] if prev else 0))
    info = build_metadata(
        file_rows, [(name, mt, qos, h, n) for name, (mt, qos, h, n) in topics.items()], custom_data=None
    )
    tmp = directory / "metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False), encoding="utf-8")
    tmp.replace(directory / "metadata.yaml")


def repair_bag(path: str | os.PathLike[str], *, backup: bool = False, progress: bool = False) -> RepairReport:
    """Make the bag at ``path`` readable again: rewrite truncated ``.mcap`` files, rebuild ``metadata.yaml``.

    Complete files are left untouched.  ``backup`` keeps each original broken
    file as ``<name>.mcap.broken``.  Empty files (killed before the first
    chunk) are removed from the bag (kept as ``.broken`` with ``backup``).
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag")
    directory = p if p.is_dir() else None
    files = sorted(p.glob("*.mcap"), key=_split_index) if directory else [p]
    if not files:
        raise BagError(f"{p}: no .mcap files to repair")
    results: list[FileRepair] = []
    kept: list[Path] = []
    iterator = files
    if progress:
        from tqdm import tqdm

        iterator = tqdm(files, desc="repair", unit="file")
    for f in iterator:
        try:
            info = inspect_file(f)
            results.append(FileRepair(f.name, "ok", info.message_count, 0, "", info.end_ns or None))
            kept.append(f)
            continue
        except BagError as exc:
            reason = str(exc)
        scan = scan_file(f)
        if scan.message_count == 0 and not scan.channels:
            results.append(FileRepair(f.name, "empty", 0, scan.size, scan.error or reason))
            if backup:
                f.replace(f.with_name(f.name + ".broken"))
            else:
                f.unlink()
            continue
        tmp = f.with_name(f.name + ".repair.tmp")
        rewrite_file(scan, tmp)
        if backup:
            f.replace(f.with_name(f.name + ".broken"))
        tmp.replace(f)
        results.append(FileRepair(f.name, "repaired", scan.message_count, scan.lost_bytes, scan.error, scan.end_ns))
        kept.append(f)
    wrote = False
    if directory is not None:
        if not kept:
            raise BagError(f"{p}: no readable messages in any .mcap file; nothing could be recovered")
        needs_meta = any(r.status != "ok" for r in results) or not (p / "metadata.yaml").is_file()
        if not needs_meta:
            try:
                from .reader import bag_files

                bag_files(p)
            except BagError:
                needs_meta = True
        if needs_meta:
            write_metadata_for(p, kept)
            wrote = True
    return RepairReport(str(p), results, wrote)


def verify_readable(path: str | os.PathLike[str]) -> int:
    """Message count of a repaired bag, reading every message (raises BagError if still unreadable)."""
    from .reader import open_bag

    bag = open_bag(path)
    n = 0
    for f in bag.files:
        with open(f, "rb") as fh:
            for _ in SeekingReader(fh).iter_messages():
                n += 1
    return n
