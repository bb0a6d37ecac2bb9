"""TFRecord framing without TensorFlow (SPEC §3.1).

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


def _resync(f, start: int, size: int, chunk: int = 1 << 20) -> int | None:
    """Offset of the next position >= `start` where a fully valid record begins (None if none).

    A false match needs both a 32-bit header CRC and a 32-bit data CRC to agree by chance.
    """
    pos = start
    while pos + _HEADER.size + _FOOTER.size <= size:
        f.seek(pos)
        buf = f.read(chunk + _HEADER.size)
        for i in range(max(0, min(chunk, len(buf) - _HEADER.size + 1))):
            if _header_ok(buf, i) and _record_ok(f, pos + i, size):
                return pos + i
        pos += chunk
    return None


def scan_records(path: str | os.PathLike) -> Iterator[tuple[int, bytes | CorruptRecordError]]:
    """Stream `(byte offset, payload or CorruptRecordError)` over a TFRecord file, never raising for damage.

    A data-CRC mismatch is reported and reading goes on with the next record (the length is protected
    by its own CRC, so the framing is intact). A length-CRC mismatch is reported and reading resumes at
    the next offset where a fully valid record starts. A truncated file is reported at the last record.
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
            if not _header_ok(head):
                yield offset, CorruptRecordError(path, offset, "length CRC mismatch")
                nxt = _resync(f, offset + 1, size)
                if nxt is None:
                    return
                logger.warning("%s: resynchronised at byte %d after corrupt header at %d", path, nxt, offset)
                offset = nxt
                continue
            length = _HEADER.unpack(head)[0]
            end = offset + _HEADER.size + length + _FOOTER.size
            if end > size:
                reason = f"truncated file: record of {length} bytes needs {end} bytes, file has {size}"
                yield offset, CorruptRecordError(path, offset, reason)
                return
            data = f.read(length)
            if masked_crc32c(data) != _FOOTER.unpack(f.read(_FOOTER.size))[0]:
                yield offset, CorruptRecordError(path, offset, "data CRC mismatch")
            else:
                yield offset, data
            offset = end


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
