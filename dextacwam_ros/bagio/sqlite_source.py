"""rosbag2 sqlite3 storage (.db3), read-only through the standard library's sqlite3."""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from pathlib import Path

from dextacwam_ros.bagio.errors import BagCorruptError
from dextacwam_ros.bagio.records import TopicInfo

RawItem = tuple[int, int, str, bytes]


class Sqlite3Source:
    """One .db3 file of a rosbag2 bag."""

    def __init__(self, path: Path, recover: bool = False, name: str | Path | None = None) -> None:
        self.path = Path(name or path)
        self.recover = recover
        self.defect: BagCorruptError | None = None
        self.read_defects: list[BagCorruptError] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.indexed = True
        self._check_size(Path(path))
        try:
            self._db = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
            cur = self._db.cursor()
            tables = {r[0] for r in cur.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"topics", "messages"} <= tables:
                raise BagCorruptError(self.path, None, f"not a rosbag2 sqlite3 file (tables {sorted(tables)})")
            self._topics = {
                int(r[0]): (str(r[1]), str(r[2]), str(r[3]), r[4] if len(r) > 4 else "")
                for r in cur.execute("SELECT * FROM topics")
            }
            self._defs: dict[str, tuple[str, str]] = {}
            if "message_definitions" in tables:
                for _, typ, enc, text, *_rest in cur.execute("SELECT * FROM message_definitions"):
                    if text:
                        self._defs[str(typ)] = (str(enc), str(text))
            self._counts = dict(cur.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").fetchall())
            lo, hi = cur.execute("SELECT MIN(timestamp), MAX(timestamp) FROM messages").fetchone()
        except sqlite3.DatabaseError as exc:
            raise BagCorruptError(self.path, None, f"damaged or not an sqlite3 database ({exc})") from exc
        self.start_ns, self.end_ns = int(lo or 0), int(hi or 0)

    def _check_size(self, file: Path) -> None:
        """A file shorter than the page count its header declares is truncated (sqlite3 would only say 'malformed')."""
        with open(file, "rb") as f:
            head = f.read(100)
            size = f.seek(0, 2)
        if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
            return  # sqlite3 itself says it is not a database
        page = struct.unpack_from(">H", head, 16)[0]
        page = 65536 if page == 1 else page
        change, pages, valid_for = (struct.unpack_from(">I", head, 24)[0], struct.unpack_from(">I", head, 28)[0],
                                    struct.unpack_from(">I", head, 92)[0])
        if change == valid_for and page * pages > size:
            raise BagCorruptError(self.path, size, f"truncated: the header declares {pages} pages of {page} bytes, "
                                                   f"the file has {size} bytes")

    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> TopicInfo."""
        out = {}
        for tid, (name, typ, fmt, qos) in self._topics.items():
            enc, text = self._defs.get(typ, ("", ""))
            out[name] = TopicInfo(
                name=name, msgtype=typ, count=int(self._counts.get(tid, 0)), serialization_format=fmt,
                schema_encoding=enc if enc in ("ros2msg", "ros2idl") else "", schema_text=text, offered_qos_profiles=qos,
            )
        return out

    def iter_raw(self, topics: set[str] | None = None) -> Iterator[RawItem]:
        """(log_time_ns, 0, topic, data) ordered by timestamp, then row id."""
        ids = [tid for tid, t in self._topics.items() if topics is None or t[0] in topics]
        if not ids:
            return
        names = {tid: t[0] for tid, t in self._topics.items()}
        marks = ",".join("?" * len(ids))
        sql = f"SELECT id, topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) ORDER BY timestamp, id"
        row_id = None
        try:
            for row_id, tid, ts, data in self._db.execute(sql, ids):  # noqa: B007 - row_id is read by the except below
                yield int(ts), 0, names[tid], bytes(data)
        except sqlite3.DatabaseError as exc:
            err = BagCorruptError(self.path, None, f"damaged database after message row {row_id} ({exc})")
            if not self.recover:
                raise err from exc
            self.read_defects.append(err)

    def position(self) -> None:
        """sqlite3 does not say where a row is stored."""
        return None

    def close(self) -> None:
        self._db.close()
