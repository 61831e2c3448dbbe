"""``rosenv.orphan_shm_files`` on a fake ``/dev/shm`` and a fake ``/proc``: the Fast DDS leftovers that
``fastdds shm clean`` misses are listed, and nothing a process maps or holds open, nothing with its lock
file and nothing just created is."""

from __future__ import annotations

import os
from pathlib import Path

from rock_msgs_py.rosenv import orphan_shm_files, remove_orphans_since, shm_names

SEG_A, SEG_B, SEG_C = "fastrtps_0123456789abcdef", "fastrtps_1111111111111111", "fastrtps_2222222222222222"


def _tree(tmp_path: Path) -> tuple[Path, Path]:
    shm, proc = tmp_path / "shm", tmp_path / "proc"
    shm.mkdir()
    files = [
        SEG_A,  # no lock file, nobody maps it: orphan
        # locked segment: fastdds shm clean decides
        SEG_B,
        f"{SEG_B}_el",
        SEG_C,  # no lock file but mapped by pid 10: in use
        "fastrtps_port7411",  # no lock file: orphan ...
        "sem.fastrtps_port7411_mutex",  # ... and so its mutex
        # a live port
        "fastrtps_port7413",
        "fastrtps_port7413_el",
        "sem.fastrtps_port7413_mutex",
        "sem.fastrtps_port7415_mutex",  # mutex of a port long gone, but held open by pid 11
        "sem.fastrtps_port7417_mutex",  # mutex of a port long gone: orphan
        "fastrtps_port7419",  # no lock file, but younger than min_age_s
        "unrelated_file",
    ]
    for name in files:
        (shm / name).write_bytes(b"")
        if name != "fastrtps_port7419":
            os.utime(shm / name, (1000.0, 1000.0))
    (proc / "10").mkdir(parents=True)
    (proc / "10" / "maps").write_text(
        f"7f00-7f10 rw-s 00000000 00:1a 12 {shm}/{SEG_C}\n7f20-7f30 r-xp 00000000 08:01 99 /usr/lib/libc.so.6\n"
    )
    (proc / "11" / "fd").mkdir(parents=True)
    (proc / "11" / "fd" / "3").symlink_to(shm / "sem.fastrtps_port7415_mutex")
    (proc / "self").mkdir()  # not a pid: skipped
    return shm, proc


def test_orphans_are_listed_and_files_in_use_are_not(tmp_path: Path) -> None:
    shm, proc = _tree(tmp_path)
    now = (shm / "fastrtps_port7419").stat().st_mtime + 5.0
    found = {p.name for p in orphan_shm_files(shm, proc, min_age_s=30.0, now=now)}
    assert found == {SEG_A, "fastrtps_port7411", "sem.fastrtps_port7411_mutex", "sem.fastrtps_port7417_mutex"}
    # later, the young port counts too
    found = {p.name for p in orphan_shm_files(shm, proc, min_age_s=30.0, now=now + 60.0)}
    assert "fastrtps_port7419" in found


def test_missing_directory_lists_nothing(tmp_path: Path) -> None:
    assert orphan_shm_files(tmp_path / "none", tmp_path) == []


def test_a_run_removes_only_the_orphans_it_left(tmp_path: Path) -> None:
    """``rockar test`` after pytest: the orphans created during the run go (whatever their age), the ones
    that were there before and everything in use stay."""
    shm, proc = _tree(tmp_path)
    before = shm_names(shm) - {"fastrtps_port7411", "sem.fastrtps_port7411_mutex", "fastrtps_port7419"}
    removed = {p.name for p in remove_orphans_since(before, shm, proc)}
    assert removed == {"fastrtps_port7411", "sem.fastrtps_port7411_mutex", "fastrtps_port7419"}
    left = shm_names(shm)
    assert SEG_A in left and "sem.fastrtps_port7417_mutex" in left  # orphans from before the run
    assert {SEG_B, SEG_C, "sem.fastrtps_port7415_mutex", "fastrtps_port7413"} <= left  # locked / in use
    assert shm_names(tmp_path / "none") == set()
