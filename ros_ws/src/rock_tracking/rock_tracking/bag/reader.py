"""Read rosbag2 MCAP bags: a directory with ``metadata.yaml`` or a bare ``.mcap`` file.

:func:`open_bag` checks every file up front (MCAP magic, ``ros2`` profile,
a complete summary, ``ros2msg`` / ``cdr`` encodings) and raises a
:class:`BagError` naming the file and the problem, so a bad bag fails at once
rather than half-way through a replay.  :meth:`BagReader.messages` yields the
recorded CDR bytes in log-time order across split files.

A bag cut short (recorder killed, power loss) has no summary in its last file
and often no up-to-date ``metadata.yaml``: ``open_bag`` says so and points to
``rockar bag repair``; ``open_bag(path, allow_truncated=True)`` instead reads
what the intact chunks hold.

Every chunk read is CRC checked: a corrupt chunk met while reading raises
:class:`BagError` instead of yielding damaged data. ``open_bag(path, verify=True)``
reads every chunk up front (:func:`rock_tracking.bag.mcapscan.scan_file`) and
refuses a bag with any unreadable stretch, saying where and what was lost.
"""

from __future__ import annotations

import heapq
import importlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from rclpy.serialization import deserialize_message

from rock_msgs_py.contract import QosSpec
from rock_tracking.bag.errors import BagError
from rock_tracking.bag.mcapscan import MCAP_MAGIC, FileInfo, ScanResult, scan_file, split_index
from rock_tracking.bag.msgdef import normalize_msgtype, qos_from_yaml, split_msgtype
from rock_tracking.bag.writer import topic_key

KNOWN_SCHEMA_ENCODINGS = ("ros2msg", "ros2idl")


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: absolute topic name, ``pkg/msg/Type``, log time [ns since epoch], CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int = 0


@dataclass(frozen=True)
class TopicInfo:
    """What a bag holds for one topic."""

    name: str
    msgtype: str
    count: int
    qos: QosSpec | None
    offered_qos_profiles: str


def _channel_qos_yaml(channel: Channel) -> str:
    return str(channel.metadata.get("offered_qos_profiles", "") or "")


def _check_head(path: Path, head: bytes) -> None:
    if len(head) == 0:
        raise BagError(
            f"{path}: empty file (0 bytes): nothing was ever written to it (the recorder stopped before its "
            "first chunk); it holds no messages and cannot be repaired: delete it"
        )
    if len(head) < 8:
        raise BagError(f"{path}: not an MCAP file (only {len(head)} bytes; an MCAP file starts with 8 magic bytes)")
    if head[:8] != MCAP_MAGIC:
        raise BagError(f"{path}: not an MCAP file (starts with {head[:8]!r}, expected {MCAP_MAGIC!r})")


def _check_channel(path: Path, channel: Channel, schemas: dict[int, Schema]) -> None:
    if channel.message_encoding != "cdr":
        raise BagError(
            f"{path}: topic {channel.topic} has message encoding {channel.message_encoding!r}; "
            "rosbag2 bags hold 'cdr' messages"
        )
    schema = schemas.get(channel.schema_id)
    if schema is None:
        raise BagError(
            f"{path}: topic {channel.topic} refers to schema id {channel.schema_id} which is not in the file"
        )
    if schema.encoding not in KNOWN_SCHEMA_ENCODINGS:
        raise BagError(
            f"{path}: topic {channel.topic} has unknown schema encoding {schema.encoding!r} "
            f"(schema {schema.name!r}); expected one of {KNOWN_SCHEMA_ENCODINGS}"
        )
    try:
        split_msgtype(schema.name)
    except BagError:
        raise BagError(
            f"{path}: topic {channel.topic} has schema name {schema.name!r}, not a ROS type like 'pkg/msg/Type'"
        ) from None


def inspect_file(path: Path) -> FileInfo:
    """Validate one complete ``.mcap`` file and read its summary (raises :class:`BagError`)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            _check_head(path, head)
            if size < 8 + 9 + 8:
                raise BagError(f"{path}: truncated MCAP file ({size} bytes); run `rockar bag repair` on the bag")
            f.seek(size - 8)
            if f.read(8) != MCAP_MAGIC:
                raise BagError(
                    f"{path}: truncated MCAP file (no footer magic at the end, {size} bytes): the recording was "
                    "cut short; run `rockar bag repair` on the bag to recover the completed chunks"
                )
            f.seek(0)
            reader = SeekingReader(f)
            header = reader.get_header()
            if header.profile != "ros2":
                raise BagError(f"{path}: MCAP profile is {header.profile!r}, not 'ros2' (not a rosbag2 recording)")
            summary = reader.get_summary()
    except BagError:
        raise
    except (McapError, OSError, ValueError, EOFError, KeyError, IndexError) as exc:
        raise BagError(f"{path}: unreadable or corrupt MCAP file ({type(exc).__name__}: {exc})") from exc
    if summary is None:
        raise BagError(f"{path}: MCAP file has no summary section; run `rockar bag repair` on the bag")
    for channel in summary.channels.values():
        _check_channel(path, channel, summary.schemas)
    stats = summary.statistics
    counts = dict(stats.channel_message_counts) if stats is not None else {}
    return FileInfo(
        path=path,
        channels=dict(summary.channels),
        schemas=dict(summary.schemas),
        counts=counts,
        start_ns=stats.message_start_time if stats is not None else 0,
        end_ns=stats.message_end_time if stats is not None else 0,
        message_count=stats.message_count if stats is not None else sum(counts.values()),
    )


def bag_files(path: str | os.PathLike[str]) -> tuple[Path, list[Path], dict[str, Any] | None]:
    """The bag root, its ``.mcap`` files in order and its parsed ``metadata.yaml`` (None for a bare file)."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag (expected a rosbag2 directory or an .mcap file)")
    if p.is_file():
        if p.name == "metadata.yaml":
            return bag_files(p.parent)
        return p, [p], None
    meta_path = p / "metadata.yaml"
    mcaps = sorted(p.glob("*.mcap"), key=split_index)
    if not meta_path.is_file():
        if mcaps:
            raise BagError(
                f"{p}: no metadata.yaml next to {len(mcaps)} .mcap file(s): the recording was interrupted; "
                f"run `rockar bag repair {p}`"
            )
        raise BagError(f"{p}: not a rosbag2 directory (no metadata.yaml and no .mcap files)")
    try:
        meta = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"{meta_path}: cannot parse metadata.yaml ({exc})") from exc
    info = meta.get("rosbag2_bagfile_information") if isinstance(meta, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta_path}: no 'rosbag2_bagfile_information' mapping; not a rosbag2 metadata file")
    storage = info.get("storage_identifier")
    if storage != "mcap":
        raise BagError(f"{meta_path}: storage_identifier is {storage!r}; only 'mcap' bags are supported")
    if info.get("compression_mode"):
        raise BagError(
            f"{meta_path}: rosbag2 file/message compression ({info.get('compression_mode')!r}) is not supported; "
            "re-record with MCAP chunk compression (`--compression zstd`)"
        )
    rel = info.get("relative_file_paths") or []
    files = [p / r for r in rel]
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise BagError(f"{meta_path}: lists {missing[0].name} which does not exist; run `rockar bag repair {p}`")
    extra = [m for m in mcaps if m not in files]
    if extra:
        raise BagError(
            f"{p}: {extra[0].name} is not listed in metadata.yaml (recording interrupted after a split?); "
            f"run `rockar bag repair {p}`"
        )
    if not files:
        raise BagError(f"{meta_path}: lists no .mcap files")
    return p, files, info


class BagReader:
    """A validated bag.  Use :func:`open_bag`."""

    def __init__(self, path: str | os.PathLike[str], *, allow_truncated: bool = False, verify: bool = False) -> None:
        self.path, self.files, self.metadata = bag_files(path) if not allow_truncated else _lenient_files(path)
        self._infos: list[FileInfo] = []
        self._scans: dict[Path, ScanResult] = {}
        for f in self.files:
            try:
                self._infos.append(inspect_file(f))
            except BagError:
                if not allow_truncated:
                    raise
                scan = self._scans[f] = scan_file(f)
                self._infos.append(scan.as_file_info())
        if verify:
            for f in self.files:
                scan = self._scans.get(f) or scan_file(f)
                self._scans[f] = scan
                if not scan.healthy and not allow_truncated:
                    raise BagError(verify_message(scan))
        topics: dict[str, TopicInfo] = {}
        for info in self._infos:
            for cid, channel in info.channels.items():
                schema = info.schemas[channel.schema_id]
                name = channel.topic
                old = topics.get(name)
                count = info.counts.get(cid, 0)
                if old is None:
                    qos_yaml = _channel_qos_yaml(channel)
                    topics[name] = TopicInfo(name, schema.name, count, qos_from_yaml(qos_yaml), qos_yaml)
                else:
                    if old.msgtype != schema.name:
                        raise BagError(f"{info.path}: topic {name} is {schema.name} here but {old.msgtype} before")
                    topics[name] = TopicInfo(name, old.msgtype, old.count + count, old.qos, old.offered_qos_profiles)
        self.topic_info = topics
        with_msgs = [i for i in self._infos if i.message_count > 0]
        self.start_ns = min((i.start_ns for i in with_msgs), default=0)
        self.end_ns = max((i.end_ns for i in with_msgs), default=0)

    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        return None

    @property
    def topics(self) -> dict[str, tuple[str, int]]:
        """``{topic: (msgtype, message count)}``; topic names are absolute (``/camera/image_raw``)."""
        return {name: (t.msgtype, t.count) for name, t in self.topic_info.items()}

    @property
    def duration_ns(self) -> int:
        """Last minus first log time [ns]."""
        return max(0, self.end_ns - self.start_ns)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topic_info.values())

    @property
    def size_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files)

    @property
    def truncated(self) -> bool:
        return any(i.truncated for i in self._infos)

    def find_topics(self, name: str) -> list[str]:
        """The bag's topics a name means: an absolute name itself; a relative name ``camera/image_raw``
        ``/camera/image_raw`` if the bag has it, else every ``/<namespace>/camera/image_raw``."""
        key = topic_key(name)
        if name.startswith("/") or key in self.topic_info:
            return [key]
        return sorted(t for t in self.topic_info if t.endswith(key))

    def resolve_topics(self, topics: Iterable[str] | None) -> set[str] | None:
        """Absolute names of ``topics`` (see :meth:`find_topics`); unknown names are simply absent."""
        if topics is None:
            return None
        if isinstance(topics, str):
            topics = [topics]
        out: set[str] = set()
        for t in topics:
            out.update(self.find_topics(t) or [topic_key(t)])
        return out

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages of ``topics`` (all when None) in log-time order across all files."""
        wanted = self.resolve_topics(topics)
        iters = [self._file_messages(info, wanted) for info in self._infos]
        if len(iters) == 1:
            yield from iters[0]
        else:
            yield from heapq.merge(*iters, key=lambda m: m.log_time_ns)

    def scan(self, path: Path) -> ScanResult:
        """The chunk-by-chunk CRC-checked read of one of the bag's files (cached)."""
        if path not in self._scans:
            self._scans[path] = scan_file(path)
        return self._scans[path]

    def _file_messages(self, info: FileInfo, wanted: set[str] | None) -> Iterator[BagMessage]:
        if info.truncated:
            for schema, channel, m in self.scan(info.path).messages():
                if wanted is None or channel.topic in wanted:
                    yield BagMessage(channel.topic, schema.name if schema else "", m.log_time, m.data, m.publish_time)
            return
        names = None if wanted is None else [c.topic for c in info.channels.values() if c.topic in wanted]
        if names is not None and not names:
            return
        try:
            with open(info.path, "rb") as f:
                reader = SeekingReader(f, validate_crcs=True)
                for schema, channel, message in reader.iter_messages(topics=names, log_time_order=True):
                    yield BagMessage(
                        channel.topic,
                        schema.name if schema is not None else "",
                        message.log_time,
                        message.data,
                        message.publish_time,
                    )
        except (McapError, OSError, ValueError, EOFError) as exc:
            raise BagError(
                f"{info.path}: corrupt MCAP data while reading ({type(exc).__name__}: {exc}); "
                f"`rockar bag info --verify {self.path}` says where, `rockar bag repair {self.path}` recovers the "
                "intact chunks"
            ) from exc


def _lenient_files(path: str | os.PathLike[str]) -> tuple[Path, list[Path], dict[str, Any] | None]:
    p = Path(path)
    if p.is_dir():
        mcaps = sorted(p.glob("*.mcap"), key=split_index)
        if not mcaps:
            raise BagError(f"{p}: no .mcap files in this directory")
        return p, mcaps, None
    return bag_files(p)


def open_bag(path: str | os.PathLike[str], *, allow_truncated: bool = False, verify: bool = False) -> BagReader:
    """Open a rosbag2 MCAP bag (directory with ``metadata.yaml``, or a bare ``.mcap`` file).

    Raises :class:`BagError` for a missing path, a file that is not MCAP, a profile
    other than ``ros2``, a truncated file (unless ``allow_truncated``), or a
    schema / message encoding other than ``ros2msg`` / ``cdr``; with ``verify``, also for any chunk that
    fails its CRC or cannot be read (every chunk is read once).
    """
    return BagReader(path, allow_truncated=allow_truncated, verify=verify)


def verify_message(scan: ScanResult) -> str:
    """A one-paragraph error for a file that did not read back intact: what, where, and the fix."""
    lost = scan.lost_messages
    head = f"{scan.path}: {len(scan.lost)} unreadable stretch(es), {scan.lost_bytes} bytes"
    head += f", {lost} messages lost" if lost is not None else ", an unknown number of messages lost"
    head += f" ({scan.message_count} messages in {scan.chunks} intact chunks read back)"
    if scan.orphans:
        head += f"; {scan.orphans} messages of intact chunks have no channel record left"
    if not scan.complete and not scan.lost:
        head += "; no footer (the recording was cut short)"
    regions = "; ".join(r.describe() for r in scan.lost[:5]) + (" …" if len(scan.lost) > 5 else "")
    return f"{head}: {regions}; run `rockar bag repair` on the bag to keep the intact chunks"


def message_class(msgtype: str) -> type:
    """The rosidl Python class of ``msgtype`` (``sensor_msgs/msg/Image`` -> ``sensor_msgs.msg.Image``)."""
    pkg, name = split_msgtype(msgtype)
    try:
        module = importlib.import_module(f"{pkg}.msg")
        cls: type = getattr(module, name)
        return cls
    except (ImportError, AttributeError) as exc:
        raise BagError(
            f"unknown message type {msgtype!r}: cannot import {pkg}.msg.{name} ({exc}); "
            "call rock_msgs_py.rosenv.apply() and install the interface package"
        ) from exc


def raw_endpoint_type(msgtype: str) -> type:
    """The message type for a raw publisher or subscription of ``msgtype`` (CDR bytes in and out): the type
    support alone (:func:`rock_msgs_py.raw_types.raw_message_type`), without the package's Python message
    modules (and numpy, which many of them import); :class:`BagError` when it is not installed."""
    from rock_msgs_py.raw_types import raw_message_type

    try:
        return raw_message_type(normalize_msgtype(msgtype))
    except (ImportError, AttributeError, ValueError) as exc:
        raise BagError(
            f"unknown message type {msgtype!r}: no C type support for it ({exc}); "
            "call rock_msgs_py.rosenv.apply() and install the interface package"
        ) from exc


def decode(message: BagMessage) -> Any:
    """The rclpy message object of a :class:`BagMessage` (``rclpy.serialization.deserialize_message``)."""
    cls = message_class(message.msgtype)
    try:
        return deserialize_message(message.data, cls)
    except Exception as exc:
        raise BagError(
            f"topic {message.topic} at {message.log_time_ns} ns: cannot deserialize {len(message.data)} bytes "
            f"as {message.msgtype} ({exc})"
        ) from exc
