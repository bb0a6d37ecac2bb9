"""Hostile TFRecord framing: crafted lengths with valid CRCs, vectorised resynchronisation."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from dipp_til.data import tfrecord
from dipp_til.data.tfrecord import CorruptRecordError, encode_record, masked_crc32c, scan_records

PAYLOADS = [b"alpha" * 20, b"beta" * 30, b"gamma" * 40, b"delta"]


def _header(length: int) -> bytes:
    """A header whose length CRC is valid (what a crafted or bit-rotted-but-checksummed length looks like)."""
    raw = struct.pack("<Q", length)
    return raw + struct.pack("<I", masked_crc32c(raw))


def _scan(path: Path) -> list:
    return [(o, x if isinstance(x, bytes) else "E:" + x.reason) for o, x in scan_records(path)]


def _brute_candidates(buf: bytes, limit: int, max_length: int) -> list[int]:
    out = []
    for i in range(min(limit, len(buf) - 11)):
        length = struct.unpack_from("<Q", buf, i)[0]
        if length <= max_length and tfrecord._header_ok(buf, i):
            out.append(i)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_header_candidates_match_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    buf = bytearray(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    buf[100:1100] = bytes(1000)  # a zero run (one distinct length)
    for at, length in ((5, 7), (1200, 0), (2001, 123), (2003, 99)):  # overlapping plants too
        buf[at : at + 12] = _header(length)
    buf = bytes(buf)
    got = tfrecord.header_candidates(buf, len(buf), 10_000).tolist()
    assert got == _brute_candidates(buf, len(buf), 10_000)
    assert 5 in got and 1200 in got and 2003 in got
    assert tfrecord.header_candidates(buf, 1000, 10_000).tolist() == [p for p in got if p < 1000]


def test_crafted_length_past_end_resynchronises(tmp_path: Path) -> None:
    recs = [encode_record(p) for p in PAYLOADS]
    bad = _header(10**12) + b"junk"  # valid length CRC, length far beyond the file
    path = tmp_path / "x.tfrecord"
    path.write_bytes(recs[0] + bad + recs[1] + recs[2])
    got = _scan(path)
    assert [x for _, x in got if isinstance(x, bytes)] == PAYLOADS[:3]
    errors = [x for _, x in got if isinstance(x, str)]
    assert len(errors) == 1 and "past the end of the file" in errors[0]


def test_crafted_length_swallowing_records_loses_none(tmp_path: Path) -> None:
    recs = [encode_record(p) for p in PAYLOADS]
    swallowed = len(recs[1]) + len(recs[2])
    crafted = _header(swallowed) + recs[1] + recs[2][:-4]  # its "data" are two intact records
    path = tmp_path / "x.tfrecord"
    path.write_bytes(recs[0] + crafted + b"\0\0\0\0" + recs[3])
    got = _scan(path)
    assert [x for _, x in got if isinstance(x, bytes)][:2] == PAYLOADS[:2]
    assert PAYLOADS[3] in [x for _, x in got]
    assert sum(isinstance(x, str) for _, x in got) >= 1


def test_resync_over_large_garbage_finds_next_record(tmp_path: Path) -> None:
    garbage = np.random.default_rng(0).integers(0, 256, 3 << 20, dtype=np.uint8).tobytes() + bytes(1 << 20)
    path = tmp_path / "g.tfrecord"
    path.write_bytes(encode_record(b"a") + b"\x01" + garbage + encode_record(b"b"))
    got = _scan(path)
    assert [x for _, x in got if isinstance(x, bytes)] == [b"a", b"b"]
    assert got[1] == (17, "E:length CRC mismatch")


def test_only_declared_error_type(tmp_path: Path) -> None:
    path = tmp_path / "t.tfrecord"
    path.write_bytes(_header(5) + b"ab")  # truncated after a valid header
    (item,) = [x for _, x in scan_records(path)]
    assert isinstance(item, CorruptRecordError) and "truncated file" in item.reason


def test_two_damaged_payloads_in_a_row_are_reported_separately(tmp_path: Path) -> None:
    recs = [bytearray(encode_record(p)) for p in PAYLOADS]
    recs[1][14] ^= 1
    recs[2][20] ^= 1
    path = tmp_path / "d.tfrecord"
    path.write_bytes(b"".join(recs))
    got = _scan(path)
    offs = np.cumsum([0] + [len(r) for r in recs]).tolist()
    assert got == [(offs[0], PAYLOADS[0]), (offs[1], "E:data CRC mismatch"), (offs[2], "E:data CRC mismatch"),
                   (offs[3], PAYLOADS[3])]  # fmt: skip
