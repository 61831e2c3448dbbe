"""Write rosbag2-compatible MCAP bags (a directory with ``metadata.yaml`` and ``.mcap`` files).

The layout follows what ``ros2 bag record -s mcap`` (Jazzy, metadata version 9)
writes, so rosbags (``AnyReader``, ``rosbag2.Reader``), ``mcap_ros2`` and the
ROS tools read it:

- MCAP header profile ``ros2``; one ``ros2msg`` schema per message type (the
  concatenated ``.msg`` definitions, :func:`rock_tracking.bag.msgdef.message_definition`);
  channels with ``cdr`` message encoding and channel metadata
  ``offered_qos_profiles`` (YAML) and ``topic_type_hash`` (RIHS01);
- files ``<bagname>_<i>.mcap`` split by size and/or duration;
- ``metadata.yaml`` rewritten (atomically) at every split and at close.

Crash safety: messages go into MCAP chunks; every completed chunk is flushed
to the operating system at once, and a chunk is closed after at most
``chunk_interval_s`` of recording, so a SIGKILL loses at most the open chunk.
``rockar bag repair`` rebuilds the summary and ``metadata.yaml`` of such a bag.

Not thread-safe: one thread owns a :class:`BagWriter` (the recorder node hands
messages to a writer thread through a queue).
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import yaml
from mcap.writer import CompressionType, Writer

from rock_msgs_py.contract import QosSpec
from rock_tracking.bag.errors import BagError
from rock_tracking.bag.msgdef import message_definition, normalize_msgtype, qos_to_yaml, type_hash

#: rosbag2 metadata.yaml version written (Jazzy).
METADATA_VERSION = 9
LIBRARY = "rockar-bag/1"


def topic_key(name: str) -> str:
    """The bag's spelling of a topic: absolute (``camera/image_raw`` -> ``/camera/image_raw``)."""
    name = name.strip()
    if not name:
        raise BagError("empty topic name")
    return name if name.startswith("/") else "/" + name


@dataclass
class _Topic:
    name: str
    msgtype: str
    qos: QosSpec | None
    qos_yaml: str
    schema_text: str
    hash: str
    count: int = 0


@dataclass
class _FileStats:
    path: str
    start_ns: int | None = None
    end_ns: int | None = None
    count: int = 0
    topic_counts: dict[str, int] = field(default_factory=dict)


class BagWriter:
    """Record CDR messages into a rosbag2 MCAP directory.

    ``directory`` must not exist yet (or be an empty directory).
    ``split_size_mb`` [MB of file] and ``split_duration_s`` [s of log time] start
    a new ``.mcap`` file when reached; ``compression`` ``"zstd"`` compresses the
    MCAP chunks (rosbag2's MCAP storage does the same; ``compression_mode`` in
    ``metadata.yaml`` stays empty because this is storage-level compression).
    ``chunk_size`` [bytes] and ``chunk_interval_s`` [s] bound what a crash can lose.
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        *,
        split_size_mb: float | None = None,
        split_duration_s: float | None = None,
        compression: str | None = None,
        chunk_size: int = 1 << 20,
        chunk_interval_s: float = 1.0,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        self.directory = Path(directory)
        if self.directory.exists() and (not self.directory.is_dir() or any(self.directory.iterdir())):
            raise BagError(f"{self.directory}: exists and is not an empty directory; choose a new bag path")
        if compression not in (None, "", "none", "zstd"):
            raise BagError(f"{self.directory}: compression {compression!r} is not supported; use None or 'zstd'")
        if split_size_mb is not None and split_size_mb <= 0:
            raise BagError(f"{self.directory}: split_size_mb must be > 0, got {split_size_mb}")
        if split_duration_s is not None and split_duration_s <= 0:
            raise BagError(f"{self.directory}: split_duration_s must be > 0, got {split_duration_s}")
        if chunk_size <= 0:
            raise BagError(f"{self.directory}: chunk_size must be > 0, got {chunk_size}")
        self.compression = "zstd" if compression == "zstd" else ""
        self.split_size_bytes = int(split_size_mb * 1e6) if split_size_mb else None
        self.split_duration_ns = int(split_duration_s * 1e9) if split_duration_s else None
        self.chunk_size = int(chunk_size)
        self.chunk_interval_s = float(chunk_interval_s)
        self.custom_data = dict(custom_data or {})
        self.directory.mkdir(parents=True, exist_ok=True)
        self._topics: dict[str, _Topic] = {}
        self._files: list[_FileStats] = []
        self._writer: Writer | None = None
        self._stream: BinaryIO | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._pending_bytes = 0
        self._chunk_opened = 0.0
        self._closed = False
        self._open_file()
        self._write_metadata()

    # ------------------------------------------------------------------ API
    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def files(self) -> list[Path]:
        """The ``.mcap`` files written so far (the last one may still be open)."""
        return [self.directory / f.path for f in self._files]

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    @property
    def topic_counts(self) -> dict[str, int]:
        return {name: t.count for name, t in self._topics.items()}

    @property
    def bytes_written(self) -> int:
        """Bytes on disk in finished files plus the open one (approximate while a chunk is open)."""
        total = 0
        for path in self.files[:-1]:
            with contextlib.suppress(OSError):
                total += path.stat().st_size
        return total + self._current_size()

    def add_topic(self, name: str, msgtype: str, qos: QosSpec | None = None) -> None:
        """Declare a topic before writing to it.

        ``name`` is stored absolute (``/camera/image_raw``); ``msgtype`` like
        ``sensor_msgs/msg/Image``; ``qos`` is the publisher's offered profile,
        stored in the channel metadata and ``metadata.yaml``.  Declaring a topic
        again with the same type is a no-op; with another type it is a BagError.
        """
        self._check_open()
        key = topic_key(name)
        msgtype = normalize_msgtype(msgtype)
        old = self._topics.get(key)
        if old is not None:
            if old.msgtype != msgtype:
                raise BagError(f"{self.directory}: topic {key} was added as {old.msgtype}, not {msgtype}")
            return
        self._topics[key] = _Topic(
            name=key,
            msgtype=msgtype,
            qos=qos,
            qos_yaml=qos_to_yaml(qos),
            schema_text=message_definition(msgtype),
            hash=type_hash(msgtype),
        )
        self._register(self._topics[key])

    def write(self, name: str, cdr_bytes: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized (CDR) message of topic ``name`` received at ``log_time_ns`` [ns since epoch]."""
        self._check_open()
        key = topic_key(name)
        topic = self._topics.get(key)
        if topic is None:
            raise BagError(f"{self.directory}: topic {key} was not added; call add_topic({key!r}, msgtype) first")
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f"{self.directory}: negative log time {log_time_ns} ns on {key}")
        self._maybe_split(log_time_ns)
        assert self._writer is not None and self._stream is not None
        stats = self._files[-1]
        if self._pending_bytes == 0:
            self._chunk_opened = time.monotonic()
        before = self._stream.tell()
        self._writer.add_message(
            channel_id=self._channel_ids[key],
            log_time=log_time_ns,
            data=bytes(cdr_bytes),
            publish_time=int(publish_time_ns if publish_time_ns is not None else log_time_ns),
            sequence=topic.count,
        )
        if self._stream.tell() != before:  # the mcap writer closed a chunk (size reached)
            self._pending_bytes = 0
            self._stream.flush()
        else:
            self._pending_bytes += len(cdr_bytes) + 31
            if time.monotonic() - self._chunk_opened >= self.chunk_interval_s:
                self.flush_chunk()
        topic.count += 1
        stats.count += 1
        stats.topic_counts[key] = stats.topic_counts.get(key, 0) + 1
        stats.start_ns = log_time_ns if stats.start_ns is None else min(stats.start_ns, log_time_ns)
        stats.end_ns = log_time_ns if stats.end_ns is None else max(stats.end_ns, log_time_ns)

    def flush_if_stale(self) -> bool:
        """Close the open chunk if it has been open ``chunk_interval_s`` or longer; True if it did.

        Call this periodically when messages may stop coming (the recorder's
        writer thread does), so a crash loses at most ``chunk_interval_s``.
        """
        if self._writer is None or self._pending_bytes == 0:
            return False
        if time.monotonic() - self._chunk_opened < self.chunk_interval_s:
            return False
        self.flush_chunk()
        return True

    def flush_chunk(self) -> None:
        """Close the open chunk now and hand it to the OS (what a crash can lose is then nothing)."""
        if self._writer is None:
            return
        self._writer.flush()  # type: ignore[no-untyped-call]  # mcap's Writer.flush is unannotated
        self._pending_bytes = 0

    def close(self) -> None:
        """Finish the open file (summary, footer) and write ``metadata.yaml``.  Idempotent."""
        if self._closed:
            return
        self._close_file()
        self._closed = True
        self._write_metadata()

    # ------------------------------------------------------------ internals
    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.directory}: bag writer is closed")

    def _current_size(self) -> int:
        if self._stream is None:
            return 0
        try:
            return int(self._stream.tell()) + self._pending_bytes
        except (OSError, ValueError):
            return 0

    def _open_file(self) -> None:
        index = len(self._files)
        name = f"{self.directory.name}_{index}.mcap"
        self._stream = open(self.directory / name, "wb")  # noqa: SIM115 - closed in _close_file
        self._writer = Writer(
            self._stream,
            chunk_size=self.chunk_size,
            compression=CompressionType.ZSTD if self.compression else CompressionType.NONE,
        )
        self._writer.start(profile="ros2", library=LIBRARY)
        self._stream.flush()
        self._schema_ids = {}
        self._channel_ids = {}
        self._pending_bytes = 0
        self._files.append(_FileStats(path=name))
        for topic in self._topics.values():
            self._register(topic)

    def _register(self, topic: _Topic) -> None:
        assert self._writer is not None
        schema_id = self._schema_ids.get(topic.msgtype)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=topic.msgtype, encoding="ros2msg", data=topic.schema_text.encode("utf-8")
            )
            self._schema_ids[topic.msgtype] = schema_id
        metadata = {"offered_qos_profiles": topic.qos_yaml}
        if topic.hash:
            metadata["topic_type_hash"] = topic.hash
        self._channel_ids[topic.name] = self._writer.register_channel(
            topic=topic.name, message_encoding="cdr", schema_id=schema_id, metadata=metadata
        )

    def _close_file(self) -> None:
        if self._writer is None or self._stream is None:
            return
        self._writer.add_metadata("rosbag2", {"serialized_metadata": self._metadata_text(for_file=True)})
        self._writer.finish()  # type: ignore[no-untyped-call]  # mcap's Writer.finish is unannotated
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._writer = None
        self._stream = None

    def _maybe_split(self, log_time_ns: int) -> None:
        stats = self._files[-1]
        if stats.count == 0:
            return
        by_size = self.split_size_bytes is not None and self._current_size() >= self.split_size_bytes
        by_time = (
            self.split_duration_ns is not None
            and stats.start_ns is not None
            and log_time_ns - stats.start_ns >= self.split_duration_ns
        )
        if by_size or by_time:
            self._close_file()
            self._open_file()
            self._write_metadata()

    def metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping of ``metadata.yaml``."""
        return build_metadata(
            [(f.path, f.start_ns, f.end_ns, f.count) for f in self._files],
            [(t.name, t.msgtype, t.qos_yaml, t.hash, t.count) for t in self._topics.values()],
            custom_data=self.custom_data,
        )

    def _metadata_text(self, for_file: bool = False) -> str:
        info = self.metadata()
        if for_file:
            return str(yaml.safe_dump(info, sort_keys=False)).strip()
        return str(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))

    def _write_metadata(self) -> None:
        tmp = self.directory / "metadata.yaml.tmp"
        tmp.write_text(self._metadata_text(), encoding="utf-8")
        tmp.replace(self.directory / "metadata.yaml")


def offered_qos_list(qos: str | list[dict[str, Any]] | None) -> list[dict[str, Any]]:
    """``offered_qos_profiles`` as metadata v9 stores it in ``metadata.yaml``: a YAML *sequence* of QoS
    mappings (rosbag2 Jazzy's reader rejects the string form at v9).  Takes the channel-metadata string
    (what the MCAP channels carry), an already parsed list, or ``None`` / ``""`` (no profile: ``[]``)."""
    if not qos:
        return []
    items = yaml.safe_load(qos) if isinstance(qos, str) else qos
    if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
        raise BagError(f"offered_qos_profiles {qos!r} is not a list of QoS mappings")
    return [dict(i) for i in items]


def build_metadata(
    files: list[tuple[str, int | None, int | None, int]],
    topics: list[tuple[str, str, str | list[dict[str, Any]] | None, str, int]],
    *,
    custom_data: dict[str, str] | None = None,
) -> dict[str, Any]:
    """rosbag2 v9 ``rosbag2_bagfile_information`` from per-file (path, start, end, count) and
    per-topic (name, msgtype, offered_qos (YAML string or list), type_hash, count) rows; times in ns since
    epoch.  The layout and key order are those of rosbag2 Jazzy's ``YAML::convert<BagMetadata>::encode``."""
    starts = [s for _, s, _, n in files if s is not None and n > 0]
    ends = [e for _, _, e, n in files if e is not None and n > 0]
    start = min(starts) if starts else 0
    duration = (max(ends) - start) if ends else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(sum(n for *_, n in files)),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": name,
                    "type": msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": offered_qos_list(qos_yaml),
                    "type_description_hash": thash,
                },
                "message_count": int(count),
            }
            for name, msgtype, qos_yaml, thash, count in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [p for p, *_ in files],
        "files": [
            {
                "path": p,
                "starting_time": {"nanoseconds_since_epoch": int(s or 0)},
                "duration": {"nanoseconds": int((e or 0) - (s or 0))},
                "message_count": int(n),
            }
            for p, s, e, n in files
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": "jazzy",
    }
