"""Issue 25 §2: corrupt bags never pass as healthy; repair keeps every intact chunk and says what was lost.

Cases (each on a copy of the committed ``bags/front`` or on a small bag written here): 4 KB of flipped
bytes in the middle, 200 KB of random bytes in the middle, a zero-length ``.mcap``, and a file both
corrupted and cut short. The truth is taken from the undamaged file: the chunks whose bytes the damage
did not touch, and the messages they hold.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from rock_msgs_py.contract import QOS_IMU
from rock_tracking.bag import BagError, BagWriter, open_bag, repair_bag, scan_file
from rockar_tools import cli_bag_info as cli_info
from rockar_tools import cli_bag_play as cli_play
from rockar_tools import cli_bag_repair as cli_repair

REPO = Path(__file__).resolve().parents[4]
FRONT = REPO / "bags" / "front"
T0 = 1_700_000_000_000_000_000


def _chunks(path: Path) -> list[tuple[int, int, list[tuple[int, bytes]]]]:
    """Per chunk of an intact file: (start, end) byte offsets of its record and its messages (log time, data)."""
    out = []
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
        assert summary is not None
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            msgs = [(r.log_time, bytes(r.data)) for r in breakup_chunk(chunk, True) if isinstance(r, Message)]
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs))
    return out


def _intact(chunks: list, damaged: list[tuple[int, int]], size: int) -> set[tuple[int, bytes]]:
    """Messages of the chunks no damaged byte range [a, b) touches and that end within ``size``."""
    keep: set[tuple[int, bytes]] = set()
    for start, end, msgs in chunks:
        if end <= size and all(end <= a or start >= b for a, b in damaged):
            keep |= set(msgs)
    return keep


def _copy_front(tmp_path: Path, name: str) -> tuple[Path, Path, list]:
    bag = tmp_path / name
    shutil.copytree(FRONT, bag)
    mcap = next(bag.glob("*.mcap"))
    return bag, mcap, _chunks(mcap)


def _read_all(bag: Path) -> set[tuple[int, bytes]]:
    return {(m.log_time_ns, bytes(m.data)) for m in open_bag(bag, verify=True).messages()}


def _info(bag: Path, verify: bool = True) -> int:
    return cli_info.run(argparse.Namespace(bag=str(bag), json=False, truncated=False, verify=verify))


def test_flipped_bytes_are_found_and_repair_keeps_every_intact_chunk(tmp_path: Path, capsys) -> None:
    bag, mcap, chunks = _copy_front(tmp_path, "flip")
    data = bytearray(mcap.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 4096] = bytes(b ^ 0xFF for b in data[mid : mid + 4096])
    mcap.write_bytes(bytes(data))
    total = sum(len(m) for _, _, m in chunks)

    # the summary survived, so the bag opens, but it is not healthy: verify, info --verify and play say so
    with pytest.raises(BagError, match=r"front_0\.mcap.*messages lost.*chunk #\d.*bag repair"):
        open_bag(bag, verify=True)
    assert _info(bag) == 2
    assert "front_0.mcap" in capsys.readouterr().err
    play = argparse.Namespace(bag=str(bag))
    assert cli_play.run(play) == 2
    assert "crc" in capsys.readouterr().err.lower()
    # reading without verify stops at the corrupt chunk with an error instead of yielding damaged data
    with pytest.raises(BagError, match="corrupt MCAP data"):
        for _ in open_bag(bag).messages():
            pass

    expected = _intact(chunks, [(mid, mid + 4096)], len(data))
    assert 0 < len(expected) < total
    assert cli_repair.run(argparse.Namespace(bag=str(bag), in_place=False)) == 0
    out = capsys.readouterr().out
    lost = total - len(expected)
    assert f"lost {lost} messages" in out and "chunk #" in out and "bytes" in out
    assert _read_all(bag) == expected  # nothing readable was lost, nothing damaged came back
    assert (bag / "front_0.mcap.broken").read_bytes() == bytes(data)  # the original is kept
    assert _info(bag) == 0


def test_random_bytes_repair_recovers_the_chunks_after_the_damage(tmp_path: Path) -> None:
    bag, mcap, chunks = _copy_front(tmp_path, "random")
    data = bytearray(mcap.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 200_000] = np.random.default_rng(0).integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    mcap.write_bytes(bytes(data))
    expected = _intact(chunks, [(mid, mid + 200_000)], len(data))
    after = _intact([c for c in chunks if c[0] > mid + 200_000], [], len(data))
    assert after, "the damage must leave intact chunks after it"

    report = repair_bag(bag)
    f = report.files[0]
    assert f.status == "repaired" and f.messages == len(expected)
    assert f.lost_messages == sum(len(m) for _, _, m in chunks) - len(expected)
    assert f.lost and all(r.start <= mid and r.end >= mid + 200_000 for r in f.lost[:1])
    assert f.lost[0].chunks and f.lost[0].start_ns is not None
    got = _read_all(bag)
    assert got == expected and after <= got


def test_zero_length_mcap_is_a_clear_error_everywhere(tmp_path: Path, capsys) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for command in (
        lambda: _info(empty, verify=False),
        lambda: cli_repair.run(argparse.Namespace(bag=str(empty), in_place=False)),
        lambda: cli_play.run(argparse.Namespace(bag=str(empty))),
    ):
        assert command() == 2
        err = capsys.readouterr().err
        assert "empty.mcap" in err and "empty file (0 bytes)" in err and "nothing to repair" not in err
    assert empty.exists()  # the original is kept
    # in a bag directory beside intact files, the empty file is set aside and the rest stays readable
    bag = tmp_path / "split"
    with BagWriter(bag, split_duration_s=0.2, chunk_size=2048) as w:
        w.add_topic("imu/data_raw", "sensor_msgs/msg/Imu", QOS_IMU)
        for i in range(200):
            w.write("imu/data_raw", i.to_bytes(4, "little") * 8, T0 + i * 5_000_000)
    files = sorted(bag.glob("*.mcap"))
    assert len(files) >= 2
    kept = sum(open_bag(f).message_count for f in files[:-1])
    files[-1].write_bytes(b"")
    report = repair_bag(bag)
    assert {f.status for f in report.files} == {"ok", "empty"}
    assert open_bag(bag, verify=True).message_count == kept
    assert (bag / (files[-1].name + ".broken")).exists()


def test_corrupt_and_cut_short_keeps_chunks_between(tmp_path: Path) -> None:
    """No summary (cut short) and a corrupt stretch before the cut: the chunks between are recovered."""
    bag = tmp_path / "small"
    with BagWriter(bag, chunk_size=4096) as w:
        w.add_topic("imu/data_raw", "sensor_msgs/msg/Imu", QOS_IMU)
        rng = np.random.default_rng(7)
        for i in range(2000):
            w.write("imu/data_raw", rng.integers(0, 256, 120, dtype=np.uint8).tobytes(), T0 + i * 5_000_000)
    mcap = next(bag.glob("*.mcap"))
    chunks = _chunks(mcap)
    assert len(chunks) > 20
    data = bytearray(mcap.read_bytes())
    a = chunks[3][0] + 100
    data[a : a + 3000] = bytes(3000)  # zeros over the middle of chunk 3
    cut = (chunks[-5][0] + chunks[-5][1]) // 2
    damaged = bytes(data[:cut])
    mcap.write_bytes(damaged)
    (bag / "metadata.yaml").unlink()
    expected = _intact(chunks, [(a, a + 3000)], cut)
    assert len(expected) > sum(len(m) for _, _, m in chunks[:3])  # more than the prefix before the damage

    scan = scan_file(mcap)
    assert not scan.healthy and len(scan.lost) == 2
    assert scan.lost[0].start <= a and scan.lost[-1].end == cut
    report = repair_bag(bag, in_place=True)
    assert report.files[0].status == "repaired" and report.metadata_written
    assert _read_all(bag) == expected
    assert not list(bag.glob("*.broken"))  # --in-place keeps no original
    again = repair_bag(bag)
    assert [f.status for f in again.files] == ["ok"] and not again.repaired


def test_healthy_bag_verifies_and_needs_no_repair(tmp_path: Path, capsys) -> None:
    bag = tmp_path / "front"
    shutil.copytree(FRONT, bag)
    assert _info(bag) == 0
    assert "every chunk intact" in capsys.readouterr().out
    assert cli_repair.run(argparse.Namespace(bag=str(bag), in_place=False)) == 0
    assert "nothing to repair" in capsys.readouterr().out
    assert not list(bag.glob("*.broken"))
