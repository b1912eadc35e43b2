"""Nothing lost silently: count every message a bag's index promises against what was read.

A bag's index says how many messages each connection holds (metadata.yaml for ROS 2, the
chunk index for ROS 1, MCAP's chunk indexes). :class:`MessageAccount` wraps the reader's
message stream, counts what arrives per topic, records messages that could not be decoded
and a read error that ends the stream early (an unreadable chunk), and then says how many
messages were lost and where: the recording-time span they are missing from and, for MCAP,
the chunk. ``mapless replay`` refuses a bag with losses unless ``--allow-partial`` is given
(then summary.json's ``data_loss`` records them); ``mapless contract --bag`` reports them.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapless.runtime.replay.mcap_crc import BadChunk, mcap_files, verify_mcap_chunks

logger = logging.getLogger(__name__)

#: A gap between two messages of a topic counts as missing messages when it is longer than
#: this many times the topic's median period.
GAP_FACTOR = 1.5
#: At most this many recording times of undecodable messages are kept per topic.
KEEP_TIMES = 5


@dataclass
class TopicAccount:
    """One topic's messages: promised by the index, read, and undecodable."""

    topic: str
    expected: int
    read: int = 0
    undecodable: int = 0
    times: list[int] = field(default_factory=list)  # recording times of messages read
    undecodable_times: list[int] = field(default_factory=list)

    @property
    def missing(self) -> int:
        """Messages the index promises that never arrived."""
        return max(self.expected - self.read, 0)

    @property
    def lost(self) -> int:
        """Messages missing or undecodable."""
        return self.missing + self.undecodable


def _s(t_ns: int, t0_ns: int) -> str:
    return f"{(t_ns - t0_ns) * 1e-9:.2f} s"


class MessageAccount:
    """Counts the messages of ``connections`` as :meth:`messages` yields them.

    Args:
        reader: an open rosbags AnyReader.
        connections: the connections to read.
        bag: the bag's path (named in the report).
    """

    def __init__(self, reader: Any, connections: list[Any], bag: Path) -> None:
        self.reader = reader
        self.connections = connections
        self.bag = bag
        self.topics: dict[str, TopicAccount] = {}
        for c in connections:
            acc = self.topics.setdefault(c.topic, TopicAccount(c.topic, 0))
            acc.expected += int(getattr(c, "msgcount", 0) or 0)
        self.read_error: str | None = None
        self._chunk_notes: list[str] = []
        #: MCAP chunks whose CRC does not match, found by one pass before reading.
        self.bad_chunks: list[BadChunk] = []
        for path in mcap_files(list(getattr(reader, "paths", []))):
            try:
                self.bad_chunks += verify_mcap_chunks(path)
            except OSError as exc:  # the reader reports an unreadable file itself
                logger.debug("MCAP chunk CRCs of %s not checked: %s", path, exc)
        self.last_t_ns: int | None = None
        try:
            self.start_ns, self.end_ns = int(reader.start_time), int(reader.end_time)
        except Exception:  # an empty or index-less bag has no times
            self.start_ns = self.end_ns = 0

    def messages(self) -> Iterator[tuple[Any, int, Any]]:
        """The reader's messages, counted; a read error (an unreadable chunk: bad
        compression, a broken record) ends the stream and is recorded, not raised.

        Only the reader's own failures are caught here: an exception in the caller's loop
        body is not raised inside this generator."""
        times = {c.topic: self.topics[c.topic].times for c in self.connections}
        t_ns = None
        try:
            for conn, t_ns, raw in self.reader.messages(connections=self.connections):
                times[conn.topic].append(t_ns)
                yield conn, t_ns, raw
        except Exception as exc:  # whatever the storage library raises for damaged data
            text = " ".join(str(exc).split()) or "no detail"
            self.read_error = f"{type(exc).__name__}: {text[:300]}"
            logger.debug("reading %s stopped: %s", self.bag, self.read_error)
        finally:
            self._finish(t_ns)

    def record(self, times: dict[str, list[int]], last_t_ns: int | None) -> None:
        """Count messages read another way than :meth:`messages` (a ROS 1 bag read column
        by column): ``times`` per topic, in read order, and the last recording time."""
        for topic, acc in self.topics.items():
            acc.times.extend(times.get(topic, ()))
        self._finish(last_t_ns)

    def _finish(self, last_t_ns: int | None) -> None:
        self.last_t_ns = last_t_ns
        for acc in self.topics.values():
            acc.read = len(acc.times)
        if any(a.missing for a in self.topics.values()):
            self._chunk_notes = self._mcap_chunks()  # while the reader is open

    def undecodable(self, topic: str, t_ns: int) -> None:
        """Count a message that was read but could not be decoded."""
        acc = self.topics[topic]
        acc.undecodable += 1
        if len(acc.undecodable_times) < KEEP_TIMES:
            acc.undecodable_times.append(t_ns)

    @property
    def lost(self) -> int:
        """Messages lost in all: missing or undecodable."""
        return sum(a.lost for a in self.topics.values())

    @property
    def complete(self) -> bool:
        """Whether every promised message was read and decoded, without a read error or a
        damaged chunk."""
        return self.lost == 0 and self.read_error is None and not self.bad_chunks

    def _missing_span(self, acc: TopicAccount) -> str:
        """Where a topic's missing messages were: its largest gap, or the end or start."""
        t0 = self.start_ns
        if not acc.times:
            return "none of them could be read"
        t = np.asarray(acc.times, dtype=np.int64)
        gaps = np.diff(t)
        period = float(np.median(gaps)) if gaps.size else 0.0
        spans: list[tuple[float, str]] = []
        if gaps.size and period > 0:
            k = int(np.argmax(gaps))
            if gaps[k] > GAP_FACTOR * period:
                spans.append(
                    (float(gaps[k]), f"between {_s(int(t[k]), t0)} and {_s(int(t[k + 1]), t0)}")
                )
        if self.end_ns - int(t[-1]) > GAP_FACTOR * period:
            spans.append(
                (
                    float(self.end_ns - t[-1]),
                    f"after {_s(int(t[-1]), t0)} (the bag ends at {_s(self.end_ns, t0)})",
                )
            )
        if int(t[0]) - t0 > GAP_FACTOR * period:
            spans.append((float(t[0] - t0), f"before {_s(int(t[0]), t0)}"))
        if not spans:
            return "at no single place (scattered)"
        return "missing " + max(spans)[1] + " of the recording"

    def _mcap_chunks(self) -> list[str]:
        """MCAP chunks whose index promises more messages than were read in their time span
        (best effort, from rosbags' reader while it is open; empty where that is not
        available)."""
        out: list[str] = []
        try:
            wanted = {c.topic for c in self.connections}
            for reader in self.reader.readers:
                for storage in reader.storage.storages:
                    names = {c.id: c.topic for c in storage.connections}
                    name = Path(str(getattr(storage, "path", "") or "")).name
                    for chunk in getattr(storage, "chunks", None) or []:
                        a, b = chunk.message_start_time, chunk.message_end_time
                        short = []
                        for cid, count in sorted(chunk.channel_count.items()):
                            topic = names.get(cid)
                            if topic is None or topic not in wanted:
                                continue
                            t = np.asarray(self.topics[topic].times, dtype=np.int64)
                            got = int(((t >= a) & (t <= b)).sum())
                            if got < count:
                                short.append(f"{got} of its {count} {topic}")
                        if short:
                            out.append(
                                f"MCAP chunk at byte {chunk.chunk_start_offset}"
                                + (f" of {name}" if name else "")
                                + f" ({_s(a, self.start_ns)} to {_s(b, self.start_ns)}) gave "
                                + ", ".join(short)
                                + " messages"
                            )
        except Exception as exc:  # internals of another rosbags version: no chunk detail
            logger.debug("no MCAP chunk detail: %s", exc)
        return out

    def problems(self) -> list[str]:
        """One sentence per loss (empty when complete)."""
        lines: list[str] = []
        t0 = self.start_ns
        for acc in self.topics.values():
            if acc.missing:
                lines.append(
                    f"{acc.topic}: {acc.missing} of {acc.expected} messages the index lists "
                    f"were not read ({acc.read} read), {self._missing_span(acc)}"
                )
            if acc.undecodable:
                at = ", ".join(_s(t, t0) for t in acc.undecodable_times)
                more = ", ..." if acc.undecodable > len(acc.undecodable_times) else ""
                lines.append(
                    f"{acc.topic}: {acc.undecodable} message(s) could not be decoded "
                    f"(damaged data) at {at}{more}"
                )
        lines += [c.describe(t0) for c in self.bad_chunks]
        lines += self._chunk_notes
        if self.read_error is not None:
            after = (
                f"after {_s(self.last_t_ns, t0)} of the recording"
                if self.last_t_ns is not None
                else "before the first message"
            )
            lines.append(f"reading stopped {after}: {self.read_error}")
        return lines

    def summary(self) -> str:
        """One line: how many messages were lost and where."""
        expected = sum(a.expected for a in self.topics.values())
        where = "; ".join(self.problems())
        if self.read_error is not None or self.bad_chunks:
            head = f"cannot read all of bag {str(self.bag)!r}: it looks corrupt or truncated"
        else:
            head = f"bag {str(self.bag)!r} is incomplete"
        return f"{head}: lost {self.lost} of {expected} messages: {where}"

    def to_json(self) -> dict[str, Any] | None:
        """What summary.json's ``data_loss`` holds: None when complete."""
        if self.complete:
            return None
        return {
            "lost": self.lost,
            "read_error": self.read_error,
            "bad_chunks": [
                {
                    "file": c.file.name,
                    "index": c.index,
                    "offset": c.offset,
                    "start_ns": c.start_ns,
                    "end_ns": c.end_ns,
                    "messages": c.messages,
                    "detail": c.detail,
                }
                for c in self.bad_chunks
            ],
            "topics": [
                {
                    "topic": a.topic,
                    "expected": a.expected,
                    "read": a.read,
                    "missing": a.missing,
                    "undecodable": a.undecodable,
                }
                for a in self.topics.values()
            ],
            "where": self.problems(),
        }
