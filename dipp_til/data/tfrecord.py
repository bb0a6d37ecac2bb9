"""TFRecord framing without TensorFlow (docs/ARCHITECTURE.md).

Each record is `uint64 length (LE) | uint32 masked_crc32c(length bytes) | data | uint32 masked_crc32c(data)`
with `mask(c) = ((c >> 15) | (c << 17)) + 0xa282ead8 (mod 2**32)`. Both checksums are verified on read.
CRC32C uses `google_crc32c` when importable and a table-driven pure-Python fallback otherwise.
"""

from __future__ import annotations

import logging
import os
import struct
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

_MASK_DELTA = 0xA282EAD8
_U32 = 0xFFFFFFFF
_HEADER = struct.Struct("<QI")  # length, masked crc of the length
_FOOTER = struct.Struct("<I")  # masked crc of the data


def _make_table() -> list[int]:
    """Byte table of the reflected Castagnoli polynomial 0x82F63B78."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_TABLE = _make_table()
_NP_TABLE = np.array(_TABLE, dtype=np.uint32)


def crc32c_python(data: bytes) -> int:
    """CRC32C (Castagnoli) of `data`, pure Python (slow: ~10 MB/s)."""
    crc = _U32
    table = _TABLE
    for b in data:
        crc = table[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ _U32


try:  # pragma: no branch - depends on the environment
    import google_crc32c as _gcrc

    def crc32c(data: bytes) -> int:
        """CRC32C (Castagnoli) of `data` (google-crc32c)."""
        return _gcrc.value(data)

    CRC32C_BACKEND = "google_crc32c"
except ImportError:  # pragma: no cover
    crc32c = crc32c_python
    CRC32C_BACKEND = "python"


def masked_crc32c(data: bytes) -> int:
    """TFRecord's masked CRC32C of `data`."""
    crc = crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & _U32) + _MASK_DELTA) & _U32


class CorruptRecordError(Exception):
    """A TFRecord file is damaged at byte `offset` (start of the bad record)."""

    def __init__(self, path: str | os.PathLike, offset: int, reason: str) -> None:
        self.path = str(path)
        self.offset = int(offset)
        self.reason = reason
        super().__init__(f"corrupt TFRecord {self.path} at byte offset {self.offset}: {reason}")

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.path, self.offset, self.reason))


def _header_ok(head: bytes, at: int = 0) -> bool:
    return masked_crc32c(head[at : at + 8]) == _FOOTER.unpack_from(head, at + 8)[0]


def _record_ok(f, offset: int, size: int) -> bool:
    """Whether a complete record with both CRCs valid starts at `offset`."""
    f.seek(offset)
    head = f.read(_HEADER.size)
    if len(head) != _HEADER.size or not _header_ok(head):
        return False
    length = _HEADER.unpack(head)[0]
    if offset + _HEADER.size + length + _FOOTER.size > size:
        return False
    data = f.read(length)
    return masked_crc32c(data) == _FOOTER.unpack(f.read(_FOOTER.size))[0]


def _masked_crc8(rows: np.ndarray) -> np.ndarray:
    """Masked CRC32C (M,) uint32 of M 8-byte rows (M, 8) uint8, vectorised over the rows."""
    crc = np.full(len(rows), _U32, dtype=np.uint32)
    for k in range(8):
        crc = _NP_TABLE[(crc ^ rows[:, k]) & 0xFF] ^ (crc >> 8)
    crc ^= np.uint32(_U32)
    return ((crc >> 15) | (crc << 17)) + np.uint32(_MASK_DELTA)  # uint32 arithmetic wraps mod 2**32


def _crc_matches(lengths: np.ndarray, stored: np.ndarray) -> np.ndarray:
    """Bool mask: masked CRC32C of each uint64 length == its stored uint32 (few distinct lengths: one CRC
    per distinct value, e.g. a run of zeros; otherwise vectorised over all rows)."""
    uniq = lengths[:1] if (lengths == lengths[0]).all() else np.unique(lengths)
    if len(uniq) > 16:
        return _masked_crc8(lengths.astype("<u8").view(np.uint8).reshape(-1, 8)) == stored
    ok = np.zeros(len(lengths), dtype=bool)
    for value, crc in zip(uniq, _masked_crc8(uniq.astype("<u8").view(np.uint8).reshape(-1, 8))):
        ok |= (lengths == value) & (stored == crc)
    return ok


def header_candidates(buf: bytes, limit: int, max_length: int) -> np.ndarray:
    """Positions i < `limit` (ascending) where `buf[i:i+12]` is a header with a valid length CRC and a
    length <= `max_length`.

    Vectorised per byte phase r (positions r, r+8, ...): the buffer is read as little-endian uint64
    lengths and uint32 CRCs without copying; the length filter removes almost every position of random
    bytes, and the CRC is computed once per distinct surviving length, so damaged bytes are scanned at
    numpy speed instead of one CRC call per byte.
    """
    n = min(limit, len(buf) - _HEADER.size + 1)
    found = []
    for r in range(min(8, max(n, 0))):
        count = (n - r + 7) // 8
        lengths = np.frombuffer(buf, dtype="<u8", count=count, offset=r)
        stored = np.frombuffer(buf, dtype="<u4", count=2 * count - 1, offset=r + 8)[::2]
        plausible = lengths <= max_length
        if plausible.all():  # e.g. a run of zeros: no index arrays needed
            found.append(np.flatnonzero(_crc_matches(lengths, stored)) * 8 + r)
        elif plausible.any():
            keep = np.flatnonzero(plausible)
            found.append(keep[_crc_matches(lengths[keep], stored[keep])] * 8 + r)
    return np.sort(np.concatenate(found)) if found else np.zeros(0, dtype=np.int64)


def _resync(f, start: int, size: int, chunk: int = 1 << 20) -> int | None:
    """Offset of the next position >= `start` where a fully valid record begins (None if none).

    Candidates (valid length CRC) are found with `header_candidates`; each is confirmed by its data CRC.
    A false match needs both a 32-bit header CRC and a 32-bit data CRC to agree by chance.
    """
    pos = start
    while pos + _HEADER.size + _FOOTER.size <= size:
        f.seek(pos)
        buf = f.read(chunk + _HEADER.size - 1)
        for i in header_candidates(buf, chunk, size - pos - _HEADER.size - _FOOTER.size):
            if _record_ok(f, pos + int(i), size):
                return pos + int(i)
        pos += chunk
    return None


def scan_records(path: str | os.PathLike) -> Iterator[tuple[int, bytes | CorruptRecordError]]:
    """Stream `(byte offset, payload or CorruptRecordError)` over a TFRecord file, never raising for damage.

    Any damaged record (length-CRC mismatch, data-CRC mismatch, or a length that runs past the end of
    the file, e.g. a crafted length with a valid CRC) is reported once and reading resumes at the next
    offset after its start where a fully valid record begins, so no intact record is lost behind a bad
    length. A damaged tail with no valid record after it is reported as a truncated file (last item).
    """
    path = str(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        offset = 0
        while offset < size:
            f.seek(offset)
            head = f.read(_HEADER.size)
            if len(head) != _HEADER.size:
                yield offset, CorruptRecordError(path, offset, f"truncated file: {len(head)}-byte header")
                return
            reason = None
            if not _header_ok(head):
                reason = "length CRC mismatch"
            else:
                length = _HEADER.unpack(head)[0]
                end = offset + _HEADER.size + length + _FOOTER.size
                if end > size:
                    reason = f"truncated file: record of {length} bytes needs {end} bytes, file has {size}"
                else:
                    data = f.read(length)
                    if masked_crc32c(data) == _FOOTER.unpack(f.read(_FOOTER.size))[0]:
                        yield offset, data
                        offset = end
                        continue
                    reason = "data CRC mismatch"
            nxt = _resync(f, offset + 1, size)
            if nxt is not None and reason.startswith("truncated"):
                reason = f"length runs past the end of the file ({reason[len('truncated file: ') :]})"
            yield offset, CorruptRecordError(path, offset, reason)
            if reason == "data CRC mismatch" and _next_header_ok(f, end, nxt, size):
                offset = end  # the next record is damaged too: report it on its own
                continue
            if nxt is None:
                return
            if nxt != _end_of(head, offset):
                logger.warning("%s: resynchronised at byte %d after a bad record at %d", path, nxt, offset)
            offset = nxt


def _next_header_ok(f, end: int, nxt: int | None, size: int) -> bool:
    """Whether a header with a valid length CRC starts at `end`, before the next fully valid record."""
    if end + _HEADER.size > size or (nxt is not None and nxt <= end):
        return False
    f.seek(end)
    return _header_ok(f.read(_HEADER.size))


def _end_of(head: bytes, offset: int) -> int:
    """Where the record with header `head` at `offset` would end if its length were right."""
    return offset + _HEADER.size + _HEADER.unpack(head)[0] + _FOOTER.size


def read_records(path: str | os.PathLike) -> Iterator[tuple[int, bytes]]:
    """Stream `(byte offset of the record, payload)` from a TFRecord file, verifying both CRCs.

    Raises `CorruptRecordError(path, offset, reason)` at the first damaged record (the records before
    it have been yielded). Use `scan_records` to report damage and keep reading.
    """
    for offset, item in scan_records(path):
        if isinstance(item, CorruptRecordError):
            raise item
        yield offset, item


def encode_record(payload: bytes) -> bytes:
    """One framed TFRecord record holding `payload`."""
    length = struct.pack("<Q", len(payload))
    return (
        length
        + struct.pack("<I", masked_crc32c(length))
        + payload
        + struct.pack("<I", masked_crc32c(payload))
    )


def write_records(path: str | os.PathLike, payloads: Iterable[bytes]) -> int:
    """Write `payloads` as a TFRecord file atomically (temp file in the same folder + rename).

    Returns the number of records written. The target never exists half-written.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    count = 0
    try:
        with os.fdopen(fd, "wb") as f:
            for payload in payloads:
                f.write(encode_record(bytes(payload)))
                count += 1
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    logger.debug("wrote %d records to %s", count, target)
    return count
