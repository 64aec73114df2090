"""core.shm_prefault: a mapped shared-memory segment becomes resident in full once polled, only once, and the
mappings it looks for are the /dev/shm files of its prefix."""

from __future__ import annotations

import mmap
import os
import sys
import uuid
from pathlib import Path

import pytest

from dextacwam_ros.core.shm_prefault import ShmPrefault, shm_mappings

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or not Path("/dev/shm").is_dir(),
                                reason="Linux /proc and /dev/shm")


def _shmem_mib() -> float:
    for line in Path(f"/proc/{os.getpid()}/status").read_text().splitlines():
        if line.startswith("RssShmem:"):
            return int(line.split()[1]) / 1024
    return 0.0


def test_a_new_segment_is_populated_once_and_others_are_left_alone():
    prefix = f"dextacwam_test_{uuid.uuid4().hex[:8]}_"
    paths = [Path("/dev/shm") / f"{prefix}a", Path("/dev/shm") / f"other_{uuid.uuid4().hex[:8]}"]
    size = 8 * 2**20
    maps, files = [], []
    try:
        for p in paths:
            fh = p.open("wb+")
            fh.truncate(size)
            files.append(fh)
            maps.append(mmap.mmap(fh.fileno(), size))
        maps[0][:size] = b"\x02" * size  # the writer's segment in full, through another mapping below
        reader = mmap.mmap(files[0].fileno(), size)  # the reader's mapping: none of its pages is mapped yet
        found = shm_mappings(prefix)
        assert [(n, path) for _, n, path in found] == [(size, str(paths[0]))] * 2  # the writer's and the reader's
        pf = ShmPrefault(prefix)
        base = _shmem_mib()
        assert pf.poll() == 2 * size and pf.failures == 0 and pf.why_not == ""
        assert 7.5 <= _shmem_mib() - base <= 8.5  # the reader's 8 MiB; the writer's were resident already
        assert pf.poll() == 0  # seen: not again
        assert reader[size - 1] == 2  # the same pages
        reader.close()
    finally:
        for m in maps:
            m.close()
        for fh in files:
            fh.close()
        for p in paths:
            p.unlink(missing_ok=True)


def test_no_mappings_in_an_unreadable_maps_file(tmp_path):
    assert shm_mappings(maps=str(tmp_path / "missing")) == []
    fake = tmp_path / "maps"
    fake.write_text("7f00-7f10 rw-s 00000000 00:1c 1 /dev/shm/fastdds_x\n"
                    "7f10-7f20 rw-p 00000000 00:1c 2 /dev/shm/fastdds_private\n"  # not shared
                    "7f20-7f30 rw-s 00000000 00:1c 3 /dev/shm/fastdds_gone (deleted)\n"
                    "7f30-7f40 rw-s 00000000 00:1c 4 /dev/shm/lttng-ust-wait\n")
    assert shm_mappings(maps=str(fake)) == [(0x7F00, 0x10, "/dev/shm/fastdds_x")]
