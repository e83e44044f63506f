"""Open a bag with `rosbags`, list its topics and read single messages by index, without reading the rest.

A `BagSource` keeps the bag open. Opening reads only the bag's index (ROS 1 chunk indexes, MCAP message
indexes, sqlite3 timestamps): no message is decoded until `read(topic, i)` asks for it, and that reads the one
chunk or row holding it. Timestamps are bag (log) times in nanoseconds.

Accepted paths: a ROS 1 `.bag` file (RealSense Viewer recordings are ROS 1 bags), a ROS 2 bag folder (with
`metadata.yaml`, sqlite3 or MCAP storage), or a bare `.mcap` / `.db3` file.
"""

from __future__ import annotations

import bisect
import struct
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from backend.errors import CorruptFrameError, DatasetError

__all__ = ["BAG_SUFFIXES", "is_bag_path", "Topic", "BagSource"]

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def is_bag_path(path: str | Path) -> bool:
    """Cheap detector: a `.bag` / `.mcap` / `.db3` file, or a folder with a ROS 2 `metadata.yaml`."""
    p = Path(path)
    if p.is_file():
        return p.suffix in BAG_SUFFIXES
    return p.is_dir() and (p / "metadata.yaml").is_file()


@dataclass(frozen=True)
class Topic:
    """One topic of a bag: its name, message type (`sensor_msgs/msg/Image`) and message count."""

    name: str
    msgtype: str
    count: int


def _mcap_times(storage: Any, conn_id: int) -> list[int] | None:
    """Log times of one channel from an indexed MCAP's MessageIndex records (no chunk is decompressed)."""
    chunks = getattr(storage, "chunks", None)
    bio = getattr(storage, "bio", None)
    if not chunks or bio is None:
        return None
    times: list[int] = []
    for chunk in chunks:
        off = chunk.message_index_offsets.get(conn_id)
        if off is None:
            continue
        bio.seek(off)
        op, length = struct.unpack("<BQ", bio.read(9))
        if op != 0x07:
            return None
        rec = bio.read(length)
        (n_bytes,) = struct.unpack_from("<I", rec, 2)
        times.extend(t for t, _ in struct.iter_unpack("<QQ", rec[6:6 + n_bytes]))
    return sorted(times)


def _index_times(conn: Any) -> list[int] | None:
    """Timestamps of a connection from the bag's own index, or None when this storage has none we can read."""
    owner = conn.owner
    if hasattr(owner, "indexes"):  # ROS 1 reader: sorted IndexData per connection id
        return [e.time for e in owner.indexes.get(conn.id, [])]
    storage = getattr(owner, "storage", owner)  # a Reader2, or (rosbags >= 0.10) its storage itself
    storages = getattr(storage, "storages", None) or [storage]
    times: list[int] = []
    for st in storages:
        ids = [c.id for c in st.connections if c.topic == conn.topic and c.msgtype == conn.msgtype]
        if not ids:
            continue
        if getattr(st, "dbconn", None) is not None:  # sqlite3
            rows = st.dbconn.cursor().execute(
                "SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY timestamp", (ids[0],)).fetchall()
            times.extend(r[0] for r in rows)
        else:
            got = _mcap_times(st, ids[0])
            if got is None:
                return None
            times.extend(got)
    return sorted(times)


class BagSource:
    """An open bag: topics, per-topic timestamps (from the index) and message-by-index reading.

    Thread-safe (one lock around the reader). Use as a context manager or call `close()`.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser()
        if not self.path.exists():
            raise DatasetError(f"recording {self.path} does not exist: check the path")
        if not is_bag_path(self.path):
            raise DatasetError(f"{self.path} is not a recording: expected a .bag / .mcap / .db3 file or a ROS 2 "
                               "bag folder with metadata.yaml")
        self._lock = threading.Lock()
        try:
            self._reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self._reader.open()
        except Exception as e:  # rosbags raises its own errors, struct/EOF errors on truncated files
            raise DatasetError(f"recording {self.path} could not be opened ({type(e).__name__}: {e}); the file "
                               "is truncated or corrupt: re-record it, or for ROS 1 try `rosbag reindex`") from None
        self.kind = "ros1" if not self._reader.is2 else (
            "mcap" if self.path.suffix == ".mcap" or any(self.path.glob("*.mcap")) else "ros2")
        self._conns: dict[str, Any] = {}
        for c in self._reader.connections:
            self._conns.setdefault(c.topic, c)
        self._times: dict[Any, list[int]] = {}  # topic -> bag times; ("header", topic) -> header stamps

    def __enter__(self) -> "BagSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        with self._lock:
            if self._reader.stack is not None:
                self._reader.close()

    @property
    def topics(self) -> dict[str, Topic]:
        """Every topic of the bag, by name."""
        return {n: Topic(n, c.msgtype, len(self.times(n))) for n, c in sorted(self._conns.items())}

    def msgtype(self, topic: str) -> str:
        return self._conn(topic).msgtype

    def _conn(self, topic: str) -> Any:
        if topic not in self._conns:
            raise DatasetError(f"recording {self.path} has no topic {topic!r}; it has: "
                               f"{', '.join(sorted(self._conns))}")
        return self._conns[topic]

    def times(self, topic: str) -> list[int]:
        """Bag timestamps (ns, sorted) of every message of `topic`, read from the index (cached)."""
        if topic not in self._times:
            conn = self._conn(topic)
            with self._lock:
                try:
                    times = _index_times(conn)
                    if times is None:  # unindexed storage: one pass over the raw bytes, nothing deserialised
                        times = [t for _, t, _ in self._reader.messages(connections=[conn])]
                except Exception as e:
                    raise DatasetError(f"recording {self.path}: the index of topic {topic!r} could not be read "
                                       f"({type(e).__name__}: {e}); the file is truncated or corrupt") from None
            self._times[topic] = times
        return self._times[topic]

    def read(self, topic: str, index: int) -> tuple[int, Any]:
        """Deserialise message `index` of `topic` (0-based, in time order); returns (bag time ns, message).

        Raises `CorruptFrameError` naming the topic and index when that message can't be read.
        """
        times = self.times(topic)
        if not 0 <= index < len(times):
            raise DatasetError(f"topic {topic!r} has {len(times)} messages; index {index} is out of range")
        t = times[index]
        conn = self._conn(topic)
        same_before = index - bisect.bisect_left(times, t)  # messages sharing this timestamp, earlier in order
        try:
            with self._lock:
                for k, (_, _, raw) in enumerate(self._reader.messages(connections=[conn], start=t, stop=t + 1)):
                    if k == same_before:
                        return t, self._reader.deserialize(raw, conn.msgtype)
        except Exception as e:
            raise CorruptFrameError(f"recording {self.path}: message {index} of topic {topic!r} (t = {t} ns) could "
                                    f"not be read ({type(e).__name__}: {e}); the bag is truncated or corrupt") from None
        raise CorruptFrameError(f"recording {self.path}: message {index} of topic {topic!r} is in the index but not "
                                "in the data; the bag is truncated or corrupt")

    def header_stamps(self, topic: str) -> list[int]:
        """`header.stamp` (ns) of every message of `topic`, in index order, read from the raw bytes (the header
        leads every stamped message: ROS 1 `seq, secs, nsecs`; CDR `encapsulation, sec, nanosec`).

        Unlike `times`, this reads every message of the topic once (no message is deserialised)."""
        if ("header", topic) not in self._times:
            conn = self._conn(topic)
            ros1 = not self._reader.is2
            stamps: list[int] = []
            with self._lock:
                for k, (_, _, raw) in enumerate(self._reader.messages(connections=[conn])):
                    if len(raw) < 12:
                        raise CorruptFrameError(f"recording {self.path}: message {k} of topic {topic!r} is too short "
                                                "to hold a header")
                    if ros1:
                        sec, nsec = struct.unpack_from("<II", raw, 4)
                    else:
                        sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
                    stamps.append(int(sec) * 10**9 + int(nsec))
            self._times[("header", topic)] = stamps  # type: ignore[index]
        return self._times[("header", topic)]  # type: ignore[index]

    def read_first(self, topic: str) -> Any | None:
        """The first message of `topic`, or None when the topic is absent or empty."""
        if topic not in self._conns or not self.times(topic):
            return None
        return self.read(topic, 0)[1]
