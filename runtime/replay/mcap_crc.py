"""Verify the CRC32 of every chunk of an MCAP file (rosbags' MCAP reader does not).

An MCAP file is its magic, then records: opcode (u8), content length (u64 LE), content. A
Chunk record (opcode 0x06) holds message_start_time u64, message_end_time u64,
uncompressed_size u64, uncompressed_crc u32 (CRC32 of the uncompressed records; 0 means "not
computed"), compression (u32-length-prefixed string) and its records (u64-length-prefixed
bytes). The Message Index records (0x07) after a chunk list its messages per channel.

One pass over the file, chunk by chunk: a chunk's content is read, every other record is
skipped with a seek, so the cost is reading the chunks once (stdlib ``zlib.crc32``).
Compressed chunks (lz4, zstd) are decompressed when their module is importable, otherwise
skipped with a debug log. A file that ends early or whose record structure breaks ends the
pass quietly: the bag reader reports those.
"""

from __future__ import annotations

import dataclasses
import logging
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

logger = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER = 0x02
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
#: Fixed part of a chunk's content: three u64 and the u32 CRC.
_CHUNK_HEAD = struct.Struct("<QQQI")


@dataclass(frozen=True)
class BadChunk:
    """A chunk whose records do not match its CRC.

    Attributes:
        file: the MCAP file.
        index: the chunk's number in the file (0 = first).
        offset: byte offset of the chunk record in the file.
        start_ns, end_ns: recording-time span of its messages (as its header says).
        messages: messages its Message Index records list (0 when it has none).
        detail: what was wrong (the CRCs, or why it could not be checked).
    """

    file: Path
    index: int
    offset: int
    start_ns: int
    end_ns: int
    messages: int
    detail: str

    def describe(self, t0_ns: int) -> str:
        """One sentence: which chunk, where, what is wrong."""

        def s(t: int) -> str:
            return f"{(t - t0_ns) * 1e-9:.2f} s"

        listed = f", {self.messages} messages" if self.messages else ""
        return (
            f"MCAP chunk {self.index} at byte {self.offset} of {self.file.name} "
            f"({s(self.start_ns)} to {s(self.end_ns)}{listed}) is damaged: {self.detail}"
        )


def _decompressor(name: str) -> Callable[[bytes, int], bytes] | None:
    """A function (data, uncompressed size) -> bytes for ``name``, or None when no module
    for it can be imported."""
    if name == "lz4":
        try:
            import lz4.frame
        except ImportError:
            return None
        return lambda data, _size: bytes(lz4.frame.decompress(data))
    if name == "zstd":
        for module in ("compression.zstd", "backports.zstd"):
            try:
                zstd: Any = __import__(module, fromlist=["decompress"])
            except ImportError:
                continue
            return lambda data, _size: bytes(zstd.decompress(data))
        try:
            import zstandard
        except ImportError:
            return None
        return lambda data, size: bytes(
            zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        )
    return None


def _check(content: bytes) -> tuple[int, int, str | None]:
    """(message start time, end time, problem or None) of one chunk's content."""
    start, end, size, crc = _CHUNK_HEAD.unpack_from(content, 0)
    pos = _CHUNK_HEAD.size
    (n_name,) = struct.unpack_from("<I", content, pos)
    name = content[pos + 4 : pos + 4 + n_name].decode("utf-8", "replace")
    pos += 4 + n_name
    (n_records,) = struct.unpack_from("<Q", content, pos)
    pos += 8
    if pos + n_records != len(content):
        return (
            start,
            end,
            (
                f"its records length ({n_records} bytes) does not fit its record "
                f"({len(content) - pos} bytes): the chunk header is damaged"
            ),
        )
    if crc == 0:  # "not computed"
        return start, end, None
    records = memoryview(content)[pos:]
    if name:
        decompress = _decompressor(name)
        if decompress is None:
            logger.debug("MCAP chunk CRC not checked: no module for compression %r", name)
            return start, end, None
        try:
            data = decompress(bytes(records), size)
        except Exception as exc:  # whatever the codec raises for damaged data
            return start, end, f"its {name} data cannot be decompressed ({exc})"
        if len(data) != size:
            return start, end, (f"it decompresses to {len(data)} bytes, its header says {size}")
        actual = zlib.crc32(data)
    else:
        actual = zlib.crc32(records)
    if actual != crc:
        return (
            start,
            end,
            (f"CRC32 of its records is {actual:#010x}, the chunk records {crc:#010x}"),
        )
    return start, end, None


def _read_exact(f: BinaryIO, n: int) -> bytes | None:
    data = f.read(n)
    return data if len(data) == n else None


def verify_mcap_chunks(path: Path) -> list[BadChunk]:
    """The chunks of the MCAP file ``path`` whose CRC does not match (empty when all do).

    Reads the file once, one chunk at a time. Chunks with CRC 0 are accepted; compressed
    chunks whose codec cannot be imported are not checked. A non-MCAP or truncated file
    gives what was found up to where its structure ends (the reader reports the rest).
    """
    bad: list[BadChunk] = []
    size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            return bad
        index = 0
        pending: tuple[BadChunk, list[int]] | None = None  # a bad chunk and its index counts
        while True:
            offset = f.tell()
            header = _read_exact(f, 9)
            if header is None:
                break
            op, length = header[0], struct.unpack_from("<Q", header, 1)[0]
            if offset + 9 + length > size:
                break
            if op == OP_MESSAGE_INDEX and pending is not None:
                content = _read_exact(f, length)
                if content is not None and length >= 6:
                    (n_bytes,) = struct.unpack_from("<I", content, 2)
                    pending[1].append(n_bytes // 16)  # (timestamp u64, offset u64) pairs
                continue
            if pending is not None:
                chunk, counts = pending
                bad.append(_with_messages(chunk, sum(counts)))
                pending = None
            if op == OP_FOOTER:
                break
            if op != OP_CHUNK:
                f.seek(length, 1)
                continue
            content = _read_exact(f, length)
            if content is None:
                break
            try:
                start, end, problem = _check(content)
            except struct.error:
                start = end = 0
                problem = "its header is cut short: the chunk is damaged"
            if problem is not None:
                pending = (BadChunk(path, index, offset, start, end, 0, problem), [])
            index += 1
        if pending is not None:
            bad.append(_with_messages(pending[0], sum(pending[1])))
    return bad


def write_chunk_crcs(path: Path) -> int:
    """Fill in the CRC of every chunk of the MCAP file ``path`` that records none (0), as
    ``ros2 bag record`` does (rosbags' writer leaves it 0, i.e. no checksum). In place, one
    chunk at a time; returns how many CRCs were written. Compressed chunks whose codec cannot
    be imported are left as they are."""
    written = 0
    size = path.stat().st_size
    with path.open("r+b") as f:
        if f.read(len(MAGIC)) != MAGIC:
            return 0
        while True:
            offset = f.tell()
            header = _read_exact(f, 9)
            if header is None:
                break
            op, length = header[0], struct.unpack_from("<Q", header, 1)[0]
            if op == OP_FOOTER or offset + 9 + length > size:
                break
            if op != OP_CHUNK:
                f.seek(length, 1)
                continue
            content = _read_exact(f, length)
            if content is None:
                break
            crc = _records_crc(content)
            if crc is not None:
                f.seek(offset + 9 + 24)  # the u32 after the three u64
                f.write(struct.pack("<I", crc))
                f.seek(offset + 9 + length)
                written += 1
    return written


def _records_crc(content: bytes) -> int | None:
    """The CRC32 of a chunk's uncompressed records when its CRC field is 0 and it can be
    computed, else None."""
    _, _, size, crc = _CHUNK_HEAD.unpack_from(content, 0)
    if crc != 0:
        return None
    pos = _CHUNK_HEAD.size
    (n_name,) = struct.unpack_from("<I", content, pos)
    name = content[pos + 4 : pos + 4 + n_name].decode("utf-8", "replace")
    records = memoryview(content)[pos + 4 + n_name + 8 :]
    if not name:
        return zlib.crc32(records)
    decompress = _decompressor(name)
    return None if decompress is None else zlib.crc32(decompress(bytes(records), size))


def _with_messages(chunk: BadChunk, n: int) -> BadChunk:
    return dataclasses.replace(chunk, messages=n)


def damaged_chunks_note(paths: list[Path], t0_ns: int) -> str:
    """``"; MCAP chunk ... is damaged: ..."`` for every chunk of the bags ``paths`` whose CRC
    does not match, or "" (to explain an error that a damaged chunk may have caused)."""
    bad = [c for mcap in mcap_files(paths) for c in verify_mcap_chunks(mcap)]
    return "".join(f"; {c.describe(t0_ns)}" for c in bad)


def mcap_files(paths: list[Path]) -> list[Path]:
    """The MCAP files of bags ``paths`` (a ROS 2 bag folder's ``*.mcap``, or the file)."""
    out: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            out += sorted(p.glob("*.mcap"))
        elif p.suffix == ".mcap":
            out.append(p)
    return out
