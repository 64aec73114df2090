"""Populate the page tables of the Fast DDS shared-memory segments a process maps, once they are mapped.

Each participant writes into its own segment (`/dev/shm/fastdds_<id>`, `segment_size` in params/fastdds.xml) and
maps the segment of every writer it receives from. A reader's page for an offset is faulted in the first time it
reads a sample there, and a writer's allocator reaches new offsets for minutes: a process's resident memory
(RssShmem) then rises for minutes while nothing is allocated (the pages exist in the writer's segment already),
bounded only by the size of the segments it maps (docs/benchmarks.md, "Soak"), and each first read is a page fault
on the message path. `ShmPrefault.poll` finds the mappings of such files in /proc/self/maps that it has not seen
and asks the kernel to populate them (`madvise(MADV_POPULATE_READ)`, Linux 5.14+): their pages are resident from
the moment the mapping is found, the resident size stays flat afterwards, and what still grows is the process's
own memory. A writer's own segment is resident in full (measured), so populating it in a reader allocates nothing;
a page no one has touched would be allocated in the segment file, so a segment costs at most its size once.

Standard library only; Linux only (elsewhere, and on an older kernel, `poll` does nothing and `why_not` says why).
"""

from __future__ import annotations

import ctypes
import errno
import os
import sys
from pathlib import Path

MADV_POPULATE_READ = 22  # <linux/mman.h>, Linux 5.14
SHM_DIR = "/dev/shm/"
FASTDDS_PREFIX = "fastdds_"


def shm_mappings(prefix: str = FASTDDS_PREFIX, maps: str = "/proc/self/maps") -> list[tuple[int, int, str]]:
    """(start, length, path) of every shared mapping of a /dev/shm file whose name starts with prefix."""
    out = []
    try:
        text = Path(maps).read_text()
    except OSError:
        return out
    for line in text.splitlines():
        parts = line.split(None, 5)
        if len(parts) < 6 or "s" not in parts[1]:
            continue
        path = parts[5].strip()
        if not path.startswith(SHM_DIR + prefix) or path.endswith(" (deleted)"):
            continue
        lo, _, hi = parts[0].partition("-")
        start, end = int(lo, 16), int(hi, 16)
        out.append((start, end - start, path))
    return out


class ShmPrefault:
    """Call `poll()` now and then (a node's timer): each new mapping is populated once. Not thread-safe."""

    def __init__(self, prefix: str = FASTDDS_PREFIX) -> None:
        self.prefix = prefix
        self.seen: set[tuple[int, int, str]] = set()
        self.populated_bytes = 0
        self.failures = 0
        self.why_not = ""
        self._madvise = None
        if not sys.platform.startswith("linux"):
            self.why_not = "not Linux: no /proc/self/maps or MADV_POPULATE_READ"
            return
        libc = ctypes.CDLL(None, use_errno=True)
        self._madvise = libc.madvise
        self._madvise.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
        self._madvise.restype = ctypes.c_int

    def poll(self) -> int:
        """Populate the mappings not seen before; returns the bytes populated by this call."""
        if self._madvise is None:
            return 0
        done = 0
        for m in shm_mappings(self.prefix):
            if m in self.seen:
                continue
            self.seen.add(m)
            start, length, path = m
            if self._madvise(start, length, MADV_POPULATE_READ) == 0:
                done += length
                continue
            err = ctypes.get_errno()
            if err == errno.EINVAL:  # a kernel before 5.14: nothing to do here, ever
                self.why_not = f"madvise(MADV_POPULATE_READ) not supported by this kernel ({os.uname().release})"
                self._madvise = None
                return done
            self.failures += 1  # e.g. a segment file truncated or removed by its writer: left as it is
            self.why_not = f"{path}: madvise: {os.strerror(err)}"
        self.populated_bytes += done
        return done
