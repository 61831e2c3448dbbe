"""Recover damaged bags: cut short (recorder SIGKILL-ed, power loss, full disk) or corrupted on disk.

:func:`repair_bag` reads every ``.mcap`` file of a bag chunk by chunk with CRC checks
(:func:`rock_tracking.bag.mcapscan.scan_file`): a file that reads back intact is left alone; any
other is rewritten with every intact chunk — before *and after* a corrupt stretch — and a full
summary, and ``metadata.yaml`` is rebuilt from all files. The report says, per file, what was lost,
why and where (byte offsets, chunk numbers, message counts, log-time range). The originals are kept
as ``<name>.mcap.broken`` unless ``in_place`` is asked for; a repair never drops a chunk that read
back intact.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer
from tqdm import tqdm

from rock_tracking.bag.errors import BagError
from rock_tracking.bag.mcapscan import LostRegion, ScanResult, scan_file, split_index
from rock_tracking.bag.reader import bag_files, inspect_file
from rock_tracking.bag.writer import LIBRARY, build_metadata

__all__ = ["FileRepair", "RepairReport", "ScanResult", "repair_bag", "rewrite_file", "scan_file"]


@dataclass
class FileRepair:
    """What the repair did to one file: ``ok`` (read back intact), ``repaired`` (rewritten) or ``empty``
    (nothing readable: moved aside, or removed with ``in_place``)."""

    path: str
    status: str  # "ok" | "repaired" | "empty"
    messages: int
    lost_bytes: int
    error: str = ""
    last_log_time_ns: int | None = None
    lost: list[LostRegion] = field(default_factory=list)
    lost_messages: int | None = 0
    kept_as: str = ""  # where the original went ("" = not kept or untouched)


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

    @property
    def lost_messages(self) -> int | None:
        """Messages known lost over all files (None when some file cannot say)."""
        counts = [f.lost_messages for f in self.files]
        return None if any(c is None for c in counts) else sum(c or 0 for c in counts)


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
        for _schema, _channel, record in scan.messages():
            if record.channel_id in chan_map:
                w.add_message(
                    channel_id=chan_map[record.channel_id],
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
        w.finish()  # type: ignore[no-untyped-call]  # mcap's Writer.finish is unannotated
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


def _aside(f: Path) -> Path:
    """A free name for the original of ``f``: ``<name>.broken``, else ``<name>.broken.1``, ``.2``…"""
    cand = f.with_name(f.name + ".broken")
    n = 1
    while cand.exists():
        cand = f.with_name(f"{f.name}.broken.{n}")
        n += 1
    return cand


def repair_bag(
    path: str | os.PathLike[str], *, in_place: bool = False, progress: bool = False, backup: bool | None = None
) -> RepairReport:
    """Make the bag at ``path`` readable again: rewrite damaged ``.mcap`` files, rebuild ``metadata.yaml``.

    Files that read back intact (every chunk's CRC right, a complete summary) are left untouched. The
    original of every rewritten or emptied file is kept as ``<name>.mcap.broken`` unless ``in_place``
    (``backup=False`` is the old spelling of ``in_place=True``). Raises :class:`BagError` when nothing
    at all can be recovered (an empty file, no readable chunk), with the reason.
    """
    if backup is not None:
        in_place = not backup
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such bag (expected a rosbag2 directory or an .mcap file)")
    directory = p if p.is_dir() else None
    files = sorted(p.glob("*.mcap"), key=split_index) if directory else [p]
    if not files:
        raise BagError(f"{p}: no .mcap files to repair")
    results: list[FileRepair] = []
    kept: list[Path] = []
    iterator = files
    if progress:
        iterator = tqdm(files, desc="repair", unit="file")
    for f in iterator:
        scan = scan_file(f)
        if scan.healthy:
            try:
                info = inspect_file(f)
            except BagError:
                pass
            else:
                results.append(FileRepair(f.name, "ok", info.message_count, 0, "", info.end_ns or None))
                kept.append(f)
                continue
        if scan.message_count == 0:
            why = scan.error or "no intact chunk"
            if directory is None or len(files) == 1:
                raise BagError(
                    f"{f}: nothing can be recovered ({why}; {scan.size} bytes, no intact chunk with messages); "
                    "the original is left as it was" + (": it is empty, delete it" if scan.size == 0 else "")
                )
            aside = ""
            if in_place:
                f.unlink()
            else:
                aside = str(_aside(f))
                f.replace(aside)
            results.append(
                FileRepair(f.name, "empty", 0, scan.size, why, None, scan.lost, scan.lost_messages, Path(aside).name)
            )
            continue
        tmp = f.with_name(f.name + ".repair.tmp")
        rewrite_file(scan, tmp)
        aside = ""
        if not in_place:
            aside = str(_aside(f))
            os.link(f, aside)
        tmp.replace(f)
        results.append(
            FileRepair(
                f.name,
                "repaired",
                scan.message_count,
                scan.lost_bytes,
                scan.error,
                scan.end_ns,
                scan.lost,
                scan.lost_messages,
                Path(aside).name if aside else "",
            )
        )
        kept.append(f)
    wrote = False
    if directory is not None:
        if not kept:
            raise BagError(f"{p}: no readable messages in any .mcap file; nothing could be recovered")
        needs_meta = any(r.status != "ok" for r in results) or not (p / "metadata.yaml").is_file()
        if not needs_meta:
            try:
                bag_files(p)
            except BagError:
                needs_meta = True
        if needs_meta:
            write_metadata_for(p, kept)
            wrote = True
    return RepairReport(str(p), results, wrote)
