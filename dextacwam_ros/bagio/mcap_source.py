"""MCAP storage through the `mcap` package: indexed via the summary, or one validating linear pass.

What is added to the library: every read goes through `_BoundedFile`, which refuses a read past the
end of the file before allocating anything, and each chunk's declared sizes are checked before it is
decompressed. A damaged file therefore ends in BagCorruptError (file + byte offset), never in a hang
or an unbounded allocation. With recover=True reading stops at the first damage instead of raising:
the linear pass keeps what is stored before it, the indexed read what it yielded before the damaged chunk.
"""

from __future__ import annotations

import heapq
import io
import os
import zlib
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary

from dextacwam_ros.bagio.errors import BagCorruptError
from dextacwam_ros.bagio.records import TopicInfo

MAGIC = b"\x89MCAP0\r\n"
FOOTER_BYTES = 1 + 8 + 20  # opcode, length, (summary_start, summary_offset_start, summary_crc)
MAX_CHUNK_BYTES = 1 << 30  # a chunk declaring more uncompressed bytes than this is treated as damage

RawItem = tuple[int, int, str, bytes]  # (log_time_ns, publish_time_ns, topic, cdr bytes)


class _BoundedFile:
    """A read-only file for the mcap readers: a read longer than the rest of the file raises BagCorruptError."""

    def __init__(self, path: Path, name: str) -> None:
        self._f = open(path, "rb")  # noqa: SIM115 - closed in close()
        self.size = os.fstat(self._f.fileno()).st_size
        self.name = name
        self.last_seek = 0

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._f.tell()

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._f.tell(), io.SEEK_END: self.size}[whence]
        if base + offset < 0:
            raise BagCorruptError(self.name, 0, f"file too short for an MCAP file ({self.size} bytes)")
        self.last_seek = self._f.seek(base + offset)
        return self.last_seek

    def read(self, n: int | None = -1) -> bytes:
        pos = self._f.tell()
        left = max(0, self.size - pos)
        if n is None or n < 0:
            raise BagCorruptError(self.name, pos, "negative length (damaged length field)")
        if n > left:
            what = "file ends here" if not left else f"{n} bytes declared, {left} remain"
            raise BagCorruptError(self.name, pos, f"{what} (file size {self.size})")
        return self._f.read(n)

    def close(self) -> None:
        self._f.close()


class _Reader(SeekingReader):
    """The library's reader; a summary rebuilt by the linear pass stands in for a missing or damaged one."""

    rebuilt: Summary | None = None

    def get_summary(self) -> Summary | None:
        return self.rebuilt if self.rebuilt is not None else super().get_summary()


def check_chunk(compression: str, uncompressed_size: int, data_head: bytes, data_len: int) -> None:
    """Refuse a chunk whose declared sizes would make decompression allocate more than it can hold."""
    if compression not in ("", "zstd", "lz4"):
        raise ValueError(f"unknown chunk compression {compression[:20]!r}")
    if uncompressed_size > MAX_CHUNK_BYTES:
        raise ValueError(f"declares {uncompressed_size} uncompressed bytes (limit {MAX_CHUNK_BYTES})")
    if compression == "zstd":
        declared = zstandard.frame_content_size(data_head)  # ZstdError: not a zstd frame
    elif compression == "lz4":
        declared = lz4.frame.get_frame_info(data_head)["content_size"] or -1  # RuntimeError: not an lz4 frame
    else:
        declared = data_len
    if declared not in (-1, uncompressed_size):
        raise ValueError(f"frame holds {declared} bytes, chunk declares {uncompressed_size}")


class McapSource:
    """One .mcap file: topics, counts, metadata records and messages in log-time order."""

    def __init__(self, path: Path, recover: bool = False, name: str | Path | None = None) -> None:
        self.path = Path(name or path)
        self.recover = recover
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: Counter[int] = Counter()
        self.metadata: dict[str, dict[str, str]] = {}
        self.start_ns = 0
        self.end_ns = 0
        self.indexed = False
        self.defect: BagCorruptError | None = None  # the first damage (recover=True: reading stops there)
        self.read_defects: list[BagCorruptError] = []  # damage met while reading (recover=True)
        self.chunk_indexes: list[ChunkIndex] = []
        self._loose: list[tuple[int, int, int]] = []  # (log_time, offset, channel) of Message records outside chunks
        self._f = _BoundedFile(Path(path), str(self.path))
        try:
            try:
                self._reader = _Reader(self._f, validate_crcs=True, record_size_limit=self._f.size)
            except Exception as exc:  # noqa: BLE001 - mcap's InvalidMagic
                self._f.seek(0)
                head = self._f.read(min(8, self._f.size))
                raise BagCorruptError(self.path, 0, f"not an MCAP file (magic {head.hex()!r})") from exc
            if not self._load_summary():
                self._scan()
        except BaseException:
            self.close()
            raise

    # -- opening ------------------------------------------------------------------------------------
    def _load_summary(self) -> bool:
        """Use the summary section when it is present, CRC-intact and consistent; False means scan instead."""
        f = self._f
        try:
            f.seek(-(FOOTER_BYTES + len(MAGIC)), io.SEEK_END)
            footer = next(StreamReader(f, skip_magic=True, record_size_limit=f.size).records)
            if not isinstance(footer, Footer) or f.read(len(MAGIC)) != MAGIC or not footer.summary_start:
                return False
            if footer.summary_crc:
                f.seek(footer.summary_start)
                body = f.read(f.size - len(MAGIC) - 4 - footer.summary_start)  # summary + footer up to its crc
                if zlib.crc32(body) != footer.summary_crc:
                    return False
            s = self._reader.get_summary()
            if s is None or s.statistics is None or (s.statistics.message_count and not s.chunk_indexes):
                return False  # no statistics, or messages outside chunks: the linear pass finds them
            for ci in s.chunk_indexes:
                if ci.chunk_start_offset + ci.chunk_length > footer.summary_start or not set(ci.message_index_offsets) <= set(s.channels):
                    return False
                self._check_chunk_at(ci.chunk_start_offset)
            if any(c.schema_id and c.schema_id not in s.schemas for c in s.channels.values()):
                return False
            self.metadata = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
        except Exception:  # noqa: BLE001 - any damage in the summary: fall back to the linear pass
            return False
        self.schemas, self.channels, self.chunk_indexes = s.schemas, s.channels, list(s.chunk_indexes)
        self.counts.update(s.statistics.channel_message_counts)
        self.start_ns, self.end_ns = s.statistics.message_start_time, s.statistics.message_end_time
        self.indexed = True
        return True

    def _check_chunk_at(self, offset: int) -> None:
        """Read a Chunk record's header (not its data) and check its declared sizes."""
        self._f.seek(offset)
        s = ReadDataStream(self._f)
        if s.read1() != Opcode.CHUNK:
            raise ValueError(f"no Chunk record at {offset}")
        s.read(8 + 8 + 8)  # record length, message start and end times
        usize, _crc = s.read8(), s.read4()
        compression = str(s.read(s.read4()), "utf-8")
        n = s.read8()
        check_chunk(compression, usize, s.read(min(n, 32)), n)

    def _scan(self) -> None:
        """One pass over every record: schemas, channels, counts, chunk indexes; stops at the first damage."""
        f = self._f
        f.seek(0)
        records = StreamReader(f, emit_chunks=True, record_size_limit=f.size).records
        times: list[int] = []
        start, in_data = 0, True
        try:
            while True:
                start = f.tell()
                try:
                    rec = next(records)
                except StopIteration:
                    break
                if isinstance(rec, Chunk):
                    check_chunk(rec.compression, rec.uncompressed_size, rec.data[:32], len(rec.data))
                    n = len(times)
                    self._scan_records(breakup_chunk(rec, validate_crc=True), times)
                    if len(times) == n:
                        continue
                    self.chunk_indexes.append(ChunkIndex(  # times from the messages: the header's are not CRC-checked
                        message_start_time=min(times[n:]), message_end_time=max(times[n:]),
                        chunk_start_offset=start, chunk_length=f.tell() - start, message_index_offsets={},
                        message_index_length=0, compression=rec.compression, compressed_size=len(rec.data),
                        uncompressed_size=rec.uncompressed_size,
                    ))
                elif isinstance(rec, Message):
                    self._scan_records([rec], times)
                    self._loose.append((rec.log_time, start, rec.channel_id))
                elif isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, DataEnd):
                    in_data = False  # the summary's copies are not what the messages were written with
                elif in_data:
                    self._scan_records([rec], times)
        except Exception as exc:  # noqa: BLE001 - BagCorruptError from the file, mcap errors, CRC, zstd/lz4, utf-8
            err = self._damage(start, exc)
            if not self.recover:
                raise err from exc
            self.defect = err
        summary = Summary()
        summary.schemas, summary.channels, summary.chunk_indexes = self.schemas, self.channels, self.chunk_indexes
        self._reader.rebuilt = summary
        self._loose.sort()
        if times:
            self.start_ns, self.end_ns = min(times), max(times)

    def _scan_records(self, records: list[Any], times: list[int]) -> None:
        for r in records:
            if isinstance(r, Schema):
                self.schemas[r.id] = r
            elif isinstance(r, Channel):
                if r.schema_id and r.schema_id not in self.schemas:
                    raise ValueError(f"channel {r.id} ({r.topic[:80]!r}) names schema {r.schema_id}, which is not defined")
                self.channels[r.id] = r
            elif isinstance(r, Message):
                if r.channel_id not in self.channels:
                    raise ValueError(f"message on channel {r.channel_id}, which is not defined")
                self.counts[r.channel_id] += 1
                times.append(r.log_time)

    def _damage(self, offset: int, exc: BaseException, what: str | None = None) -> BagCorruptError:
        """BagCorruptError for the record at `offset` (its kind read from the file), the cause in the detail."""
        if what is None:
            self._f.seek(min(offset, self._f.size))
            op = self._f.read(1) if offset < self._f.size else b""
            what = Opcode(op[0]).name.title().replace("_", "") if op and op[0] in Opcode._value2member_map_ else "record"
        if isinstance(exc, BagCorruptError):
            cause = f"{exc.detail} at {exc.offset}"
        else:
            cause = f"{type(exc).__name__}: {exc}"
        if offset >= self._f.size:
            return BagCorruptError(self.path, offset, "file ends without the MCAP footer (truncated)")
        return BagCorruptError(self.path, offset, f"corrupted {what} record ({cause})")

    # -- reading ------------------------------------------------------------------------------------
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> TopicInfo (channels of the same topic are merged)."""
        out: dict[str, TopicInfo] = {}
        for cid, ch in sorted(self.channels.items()):
            schema = self.schemas.get(ch.schema_id)
            prev = out.get(ch.topic)
            out[ch.topic] = TopicInfo(
                name=ch.topic,
                msgtype=schema.name if schema else (prev.msgtype if prev else ""),
                count=self.counts.get(cid, 0) + (prev.count if prev else 0),
                serialization_format=ch.message_encoding,
                schema_encoding=schema.encoding if schema else "",
                schema_text=schema.data.decode("utf-8", "replace") if schema else "",
                offered_qos_profiles=ch.metadata.get("offered_qos_profiles", ""),
            )
        return out

    def iter_raw(self, topics: set[str] | None = None) -> Iterator[RawItem]:
        """(log_time_ns, publish_time_ns, topic, data) in log-time order (file order for ties)."""
        parts = []
        if self.chunk_indexes:
            parts.append(self._iter_chunks(topics))
        if self._loose:
            parts.append(self._iter_loose(topics))
        yield from parts[0] if len(parts) == 1 else heapq.merge(*parts, key=lambda x: x[0])

    def _iter_chunks(self, topics: set[str] | None) -> Iterator[RawItem]:
        try:
            for _, channel, m in self._reader.iter_messages(topics, log_time_order=True):
                yield m.log_time, m.publish_time, channel.topic, m.data
        except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors, CRC mismatch, EndOfFile, unknown channel
            pos = self.position()
            err = self._damage(pos, exc, "Chunk" if pos != self._f.last_seek else None)
            if not self.recover:
                raise err from exc
            self.read_defects.append(err)

    def position(self) -> int:
        """Offset of the Chunk record read last (the file position outside chunks), for errors about its contents."""
        pos = self._f.last_seek
        ci = next((c for c in self.chunk_indexes if c.chunk_start_offset <= pos < c.chunk_start_offset + c.chunk_length), None)
        return ci.chunk_start_offset if ci else pos

    def _iter_loose(self, topics: set[str] | None) -> Iterator[RawItem]:
        for _, off, cid in self._loose:
            ch = self.channels[cid]
            if topics is None or ch.topic in topics:
                self._f.seek(off)
                s = ReadDataStream(self._f)
                s.read1()
                m = Message.read(s, s.read8())
                yield m.log_time, m.publish_time, ch.topic, m.data

    def close(self) -> None:
        self._f.close()
