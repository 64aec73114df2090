"""MCAP storage: indexed reading via the summary, a bounded linear scan when the summary is missing.

Every read is bounded by the file size, so a damaged file ends in BagCorruptError (file + offset),
never in a hang or an unbounded allocation.
"""

from __future__ import annotations

import heapq
import io
import struct
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Message, Metadata, MetadataIndex, Schema, Statistics
from mcap.stream_reader import breakup_chunk

from dextacwam_ros.bagio.errors import BagCorruptError
from dextacwam_ros.bagio.records import TopicInfo

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 20  # opcode, length, (summary_start, summary_offset_start, crc)

RawItem = tuple[int, int, str, bytes]  # (log_time_ns, publish_time_ns, topic, cdr bytes)


class _NoSummary(Exception):
    """The summary section is absent or unreadable (falls back to a linear scan)."""


def _parse(record_cls: Any, content: bytes, length: int | None = None) -> Any:
    stream = ReadDataStream(io.BytesIO(content))
    return record_cls.read(stream, length) if length is not None else record_cls.read(stream)


class McapSource:
    """One .mcap file: topics, counts, metadata records and messages in log-time order."""

    def __init__(self, path: Path, recover: bool = False) -> None:
        self.path = Path(path)
        self.recover = recover
        self.size = self.path.stat().st_size
        self._f = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: Counter[int] = Counter()
        self.metadata: dict[str, dict[str, str]] = {}
        self.start_ns = 0
        self.end_ns = 0
        self.indexed = False
        self.defect: BagCorruptError | None = None  # first damage found while opening (recover mode)
        self.skipped_chunks: list[BagCorruptError] = []  # damaged chunks skipped while reading (recover mode)
        self._chunk_indexes: list[ChunkIndex] = []
        self._linear_items: list[tuple[int, int]] = []  # (offset, opcode) of Chunk/Message records
        head = self._read_at(0, min(8, self.size))
        if head != MAGIC:
            raise BagCorruptError(self.path, 0, f"not an MCAP file (magic {head[:8].hex()!r})")
        try:
            self._load_summary()
            self.indexed = True
        except _NoSummary:
            self._scan_linear()

    # -- low-level, bounded reads ------------------------------------------------------------
    def _read_at(self, offset: int, n: int) -> bytes:
        self._f.seek(offset)
        return self._f.read(n)

    def _records(self, start: int, end: int) -> Iterator[tuple[int, int, bytes]]:
        """(offset, opcode, content) for every record in [start, end); raises on truncation."""
        off = start
        while off < end:
            if off + 9 > end:
                raise BagCorruptError(self.path, off, f"truncated record header ({end - off} of 9 bytes; file size {self.size})")
            opcode, length = struct.unpack("<BQ", self._read_at(off, 9))
            if off + 9 + length > end:
                name = Opcode(opcode).name if opcode in Opcode._value2member_map_ else f"0x{opcode:02x}"
                raise BagCorruptError(
                    self.path, off, f"truncated {name} record: needs {length} bytes, {end - off - 9} remain (file size {self.size})"
                )
            yield off, opcode, self._read_at(off + 9, length)
            off += 9 + length

    # -- indexed path ---------------------------------------------------------------------------
    def _load_summary(self) -> None:
        if self.size < 8 + _FOOTER_LEN + 8 or self._read_at(self.size - 8, 8) != MAGIC:
            raise _NoSummary("no closing magic")
        footer_off = self.size - 8 - _FOOTER_LEN
        opcode, length = struct.unpack("<BQ", self._read_at(footer_off, 9))
        if opcode != Opcode.FOOTER or length != 20:
            raise _NoSummary("no footer")
        summary_start, _, _ = struct.unpack("<QQI", self._read_at(footer_off + 9, 20))
        if summary_start == 0 or summary_start >= footer_off:
            raise _NoSummary("no summary section")
        stats: Statistics | None = None
        meta_idx: list[MetadataIndex] = []
        try:
            for _, op, content in self._records(summary_start, footer_off):
                if op == Opcode.SCHEMA:
                    s = _parse(Schema, content)
                    self.schemas[s.id] = s
                elif op == Opcode.CHANNEL:
                    c = _parse(Channel, content)
                    self.channels[c.id] = c
                elif op == Opcode.CHUNK_INDEX:
                    self._chunk_indexes.append(_parse(ChunkIndex, content))
                elif op == Opcode.STATISTICS:
                    stats = _parse(Statistics, content)
                elif op == Opcode.METADATA_INDEX:
                    meta_idx.append(_parse(MetadataIndex, content))
        except Exception as exc:  # noqa: BLE001 - truncation, struct.error, EndOfFile, bad UTF-8: all mean "no summary"
            raise _NoSummary(f"summary unreadable: {exc}") from exc
        if stats is None or not self._chunk_indexes and stats.message_count:
            raise _NoSummary("summary lacks statistics or chunk indexes")
        for ci in self._chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length > summary_start:
                raise _NoSummary("chunk index points past the data section")
        self.counts.update(stats.channel_message_counts)
        self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        for mi in meta_idx:
            for _, op, content in self._records(mi.offset, mi.offset + mi.length):
                if op == Opcode.METADATA:
                    m = _parse(Metadata, content)
                    self.metadata[m.name] = dict(m.metadata)
        self._chunk_indexes.sort(key=lambda c: (c.message_start_time, c.chunk_start_offset))

    def _chunk_records(self, offset: int) -> list[Any]:
        """Decompressed, CRC-checked records of the Chunk at `offset`."""
        try:
            opcode, length = struct.unpack("<BQ", self._read_at(offset, 9))
            if opcode != Opcode.CHUNK or offset + 9 + length > self.size:
                raise ValueError(f"expected a Chunk record of {length} bytes")
            chunk = _parse(Chunk, self._read_at(offset + 9, length))
            return breakup_chunk(chunk, validate_crc=True)
        except BagCorruptError:
            raise
        except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors, CRC mismatch, EndOfFile, struct.error
            raise BagCorruptError(self.path, offset, f"corrupted Chunk record ({type(exc).__name__}: {exc})") from exc

    # -- linear path ----------------------------------------------------------------------------
    def _scan_linear(self) -> None:
        """Walk every record from the start; register schemas/channels, count, find the first defect."""
        times: list[int] = []
        try:
            for off, op, content in self._records(8, self.size):
                if op == Opcode.FOOTER:
                    break
                if op == Opcode.SCHEMA:
                    s = _parse(Schema, content)
                    self.schemas[s.id] = s
                elif op == Opcode.CHANNEL:
                    c = _parse(Channel, content)
                    self.channels[c.id] = c
                elif op == Opcode.MESSAGE:
                    m = _parse(Message, content, len(content))
                    self.counts[m.channel_id] += 1
                    times.append(m.log_time)
                    self._linear_items.append((off, op))
                elif op == Opcode.CHUNK:
                    for r in self._chunk_records(off):
                        if isinstance(r, Schema):
                            self.schemas[r.id] = r
                        elif isinstance(r, Channel):
                            self.channels[r.id] = r
                        elif isinstance(r, Message):
                            self.counts[r.channel_id] += 1
                            times.append(r.log_time)
                    self._linear_items.append((off, op))
                elif op == Opcode.METADATA:
                    m = _parse(Metadata, content)
                    self.metadata[m.name] = dict(m.metadata)
            else:
                raise BagCorruptError(self.path, self.size, "file ends without the MCAP footer (truncated)")
        except BagCorruptError as exc:
            if not self.recover:
                raise
            self.defect = exc
        except Exception as exc:  # noqa: BLE001 - a record body that does not parse
            err = BagCorruptError(self.path, None, f"malformed record ({type(exc).__name__}: {exc})")
            if not self.recover:
                raise err from exc
            self.defect = err
        if times:
            self.start_ns, self.end_ns = min(times), max(times)

    # -- public ---------------------------------------------------------------------------------
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> TopicInfo (channels of the same topic are merged)."""
        out: dict[str, TopicInfo] = {}
        for cid, ch in sorted(self.channels.items()):
            schema = self.schemas.get(ch.schema_id)
            prev = out.get(ch.topic)
            count = self.counts.get(cid, 0) + (prev.count if prev else 0)
            out[ch.topic] = TopicInfo(
                name=ch.topic,
                msgtype=schema.name if schema else (prev.msgtype if prev else ""),
                count=count,
                serialization_format=ch.message_encoding,
                schema_encoding=schema.encoding if schema else "",
                schema_text=schema.data.decode("utf-8", "replace") if schema else "",
                offered_qos_profiles=ch.metadata.get("offered_qos_profiles", ""),
            )
        return out

    def _messages_of(self, records: list[Any], wanted: set[int] | None) -> list[tuple[int, int, int, bytes]]:
        out = []
        for r in records:
            if isinstance(r, Message) and (wanted is None or r.channel_id in wanted):
                out.append((r.log_time, r.publish_time, r.channel_id, r.data))
        return out

    def iter_raw(self, topics: set[str] | None = None) -> Iterator[RawItem]:
        """(log_time_ns, publish_time_ns, topic, data) in log-time order (file order for ties)."""
        wanted = None if topics is None else {cid for cid, c in self.channels.items() if c.topic in topics}
        if wanted is not None and not wanted:
            return
        names = {cid: c.topic for cid, c in self.channels.items()}
        if self.indexed:
            yield from self._iter_indexed(wanted, names)
        else:
            yield from self._iter_linear(wanted, names)

    def _iter_indexed(self, wanted: set[int] | None, names: dict[int, str]) -> Iterator[RawItem]:
        chunks = [
            ci for ci in self._chunk_indexes
            if wanted is None or not ci.message_index_offsets or wanted & set(ci.message_index_offsets)
        ]
        heap: list[tuple[int, int, int, int, int, bytes]] = []
        i = 0
        while i < len(chunks) or heap:
            while i < len(chunks) and (not heap or chunks[i].message_start_time <= heap[0][0]):
                ci = chunks[i]
                i += 1
                try:
                    records = self._chunk_records(ci.chunk_start_offset)
                except BagCorruptError as exc:
                    if not self.recover:
                        raise
                    self.skipped_chunks.append(exc)  # recover: lose this chunk's messages, keep going
                    continue
                for k, (t, pt, cid, data) in enumerate(self._messages_of(records, wanted)):
                    heapq.heappush(heap, (t, ci.chunk_start_offset, k, pt, cid, data))
            if not heap:
                break
            t, _, _, pt, cid, data = heapq.heappop(heap)
            yield t, pt, names.get(cid, ""), data

    def _iter_linear(self, wanted: set[int] | None, names: dict[int, str]) -> Iterator[RawItem]:
        for off, op in self._linear_items:
            if op == Opcode.CHUNK:
                items = sorted(self._messages_of(self._chunk_records(off), wanted), key=lambda x: x[0])
            else:
                content = self._read_at(off + 9, struct.unpack("<Q", self._read_at(off + 1, 8))[0])
                items = self._messages_of([_parse(Message, content, len(content))], wanted)
            for t, pt, cid, data in items:
                yield t, pt, names.get(cid, ""), data

    def close(self) -> None:
        self._f.close()
