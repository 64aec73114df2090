"""A ROS 2 profile MCAP file writer with large zstd chunks (long window: repeated sensor frames compress well).

Layout: magic, Header, Schema/Channel records, Chunks (each followed by its MessageIndex records),
Metadata, DataEnd; summary (schemas, channels, Statistics, ChunkIndex, MetadataIndex) with
SummaryOffset records; Footer; magic.
"""

from __future__ import annotations

import zlib
from collections import Counter, defaultdict
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message, MessageIndex, Metadata, MetadataIndex, Schema,
    Statistics, SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"


class McapFileWriter:
    """Write one .mcap file; chunks are closed at `chunk_bytes` of uncompressed messages."""

    def __init__(self, path: Path, chunk_bytes: int = 16 << 20, zstd_level: int = 3, window_log: int = 24,
                 library: str = "dextacwam_ros.bagio") -> None:
        self.path = Path(path)
        self._f = open(self.path, "xb")  # noqa: SIM115 - closed in finish()
        self.chunk_bytes = chunk_bytes
        params = zstandard.ZstdCompressionParameters.from_level(zstd_level, window_log=window_log) if window_log else None
        self._zstd = zstandard.ZstdCompressor(compression_params=params) if params else zstandard.ZstdCompressor(level=zstd_level)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.counts: Counter[int] = Counter()
        self.start_ns: int | None = None
        self.end_ns = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._meta_indexes: list[MetadataIndex] = []
        self._reset_chunk()
        self._f.write(MAGIC)
        self._emit(Header(profile="ros2", library=library))

    def _emit(self, record: object) -> int:
        """Write a record at the current position; returns its offset."""
        b = RecordBuilder()
        record.write(b)  # type: ignore[attr-defined]
        off = self._f.tell()
        self._f.write(b.end())
        return off

    def _reset_chunk(self) -> None:
        self._chunk = RecordBuilder()
        self._chunk_index: dict[int, list[tuple[int, int]]] = defaultdict(list)
        self._chunk_t = [2**63, 0]

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self.schemas) + 1
        self.schemas[sid] = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._emit(self.schemas[sid])
        return sid

    def add_channel(self, topic: str, schema_id: int, message_encoding: str = "cdr", metadata: dict[str, str] | None = None) -> int:
        cid = len(self.channels) + 1
        self.channels[cid] = Channel(id=cid, topic=topic, message_encoding=message_encoding, metadata=dict(metadata or {}), schema_id=schema_id)
        self._emit(self.channels[cid])
        return cid

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None) -> None:
        pt = log_time_ns if publish_time_ns is None else publish_time_ns
        self._chunk_index[channel_id].append((log_time_ns, self._chunk.count))
        Message(channel_id=channel_id, log_time=log_time_ns, data=data, publish_time=pt,
                sequence=self.counts[channel_id]).write(self._chunk)
        self.counts[channel_id] += 1
        self._chunk_t = [min(self._chunk_t[0], log_time_ns), max(self._chunk_t[1], log_time_ns)]
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = max(self.end_ns, log_time_ns)
        if self._chunk.count >= self.chunk_bytes:
            self._close_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = Metadata(name=name, metadata={str(k): str(v) for k, v in data.items()})
        off = self._emit(rec)
        self._meta_indexes.append(MetadataIndex(offset=off, length=self._f.tell() - off, name=name))

    def _close_chunk(self) -> None:
        if not self._chunk_index:
            return
        raw = self._chunk.end()
        comp = self._zstd.compress(raw)
        chunk = Chunk(compression="zstd", data=comp, message_start_time=self._chunk_t[0], message_end_time=self._chunk_t[1],
                      uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw))
        start = self._emit(chunk)
        length = self._f.tell() - start
        idx_start = self._f.tell()
        offsets = {}
        for cid, recs in sorted(self._chunk_index.items()):
            offsets[cid] = self._emit(MessageIndex(channel_id=cid, records=recs))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
            chunk_start_offset=start, chunk_length=length, message_index_offsets=offsets,
            message_index_length=self._f.tell() - idx_start, compression="zstd", compressed_size=len(comp),
            uncompressed_size=len(raw),
        ))
        self._reset_chunk()

    def flush(self) -> None:
        """Close the current chunk and push it to the OS: a crash after this loses nothing written so far."""
        self._close_chunk()
        self._f.flush()

    def finish(self) -> None:
        """Flush the last chunk, write the summary and footer, close the file."""
        self._close_chunk()
        self._emit(DataEnd(data_section_crc=0))
        summary_start = self._f.tell()
        groups: list[tuple[int, int, int]] = []

        def group(opcode: int, records: list[object]) -> None:
            if records:
                s = self._f.tell()
                for r in records:
                    self._emit(r)
                groups.append((opcode, s, self._f.tell() - s))

        group(Opcode.SCHEMA, list(self.schemas.values()))
        group(Opcode.CHANNEL, list(self.channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            message_count=sum(self.counts.values()), schema_count=len(self.schemas), channel_count=len(self.channels),
            attachment_count=0, metadata_count=len(self._meta_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self.start_ns or 0, message_end_time=self.end_ns,
            channel_message_counts=dict(self.counts),
        )])
        group(Opcode.CHUNK_INDEX, list(self._chunk_indexes))
        group(Opcode.METADATA_INDEX, list(self._meta_indexes))
        offset_start = self._f.tell()
        for opcode, s, n in groups:
            self._emit(SummaryOffset(group_opcode=opcode, group_start=s, group_length=n))
        self._emit(Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=0))
        self._f.write(MAGIC)
        self._f.close()
