"""Seeded fuzzing of untrusted inputs: corrupted TFRecords (real WOMD samples when present,
synthetic scenarios always) and corrupted frame files.

Asserted for every corruption: only the declared error type (`CorruptRecordError` items from
`scan_records`, `DecodeError` from the Scenario parser, `FrameLoadError` from `load_frame`), no hang
(an alarm per case), and every record the corruption did not touch is still read, at its offset.
"""

from __future__ import annotations

import signal
import struct
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError

from dipp_til.data import guards
from dipp_til.data.dataset import FrameLoadError, load_frame
from dipp_til.data.process_io import write_frame
from dipp_til.data.synth.convert import to_proto
from dipp_til.data.synth.scenario import generate
from dipp_til.data.tfrecord import (
    CorruptRecordError,
    encode_record,
    masked_crc32c,
    read_records,
    scan_records,
)
from dipp_til.data.womd import parse_scenario
from dipp_til.types import FRAME_SHAPES

KINDS = ("flip", "overwrite", "zeros", "truncate", "insert", "delete", "crafted")


@contextmanager
def no_hang(seconds: int = 20):
    def alarm(*_):
        raise TimeoutError(f"no result within {seconds} s: hang")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def corrupt(data: bytes, rng: np.random.Generator, kind: str) -> tuple[bytes, int, int, int]:
    """(new bytes, lo, hi, shift): bytes [lo, hi) of the original are damaged; bytes from hi on move by
    `shift` (insertions / deletions); truncation damages [lo, len)."""
    n = len(data)
    pos = int(rng.integers(0, n))
    if kind == "flip":
        out = bytearray(data)
        out[pos] ^= 1 << int(rng.integers(0, 8))
        return bytes(out), pos, pos + 1, 0
    if kind in ("overwrite", "zeros"):
        k = int(rng.integers(1, 65))
        fill = bytes(k) if kind == "zeros" else rng.integers(0, 256, k, dtype=np.uint8).tobytes()
        out = bytearray(data)
        out[pos : pos + k] = fill[: n - pos]
        return bytes(out), pos, min(n, pos + k), 0
    if kind == "truncate":
        return data[:pos], pos, n, 0
    if kind == "insert":
        junk = rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8).tobytes()
        return data[:pos] + junk + data[pos:], pos, pos, len(junk)
    if kind == "delete":
        k = int(rng.integers(1, 100))
        return data[:pos] + data[pos + k :], pos, min(n, pos + k), -min(k, n - pos)
    length = [0, 7, int(rng.integers(0, 2 * n)), 2**40, 2**64 - 1][int(rng.integers(0, 5))]
    raw = struct.pack("<Q", length)
    crafted = raw + struct.pack("<I", masked_crc32c(raw)) + rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
    return data[:pos] + crafted + data[pos:], pos, pos, len(crafted)


def intact(records: list[tuple[int, bytes]], lo: int, hi: int, shift: int) -> list[tuple[int, bytes]]:
    """(offset in the damaged file, payload) of each record whose bytes the damage did not touch."""
    out = []
    for off, payload in records:
        end = off + 16 + len(payload)
        if end <= lo:
            out.append((off, payload))
        elif off >= hi:
            out.append((off + shift, payload))
    return out


def check_file(path: Path, records: list[tuple[int, bytes]], lo: int, hi: int, shift: int) -> None:
    with no_hang():
        items = list(scan_records(path))
    for _, item in items:
        assert isinstance(item, (bytes, CorruptRecordError)), type(item)
        if isinstance(item, bytes):
            try:
                scenario = parse_scenario(item)
            except DecodeError:
                continue
            guards.scenario_rejection(scenario)  # never raises
    good = {(o, x) for o, x in items if isinstance(x, bytes)}
    missing = [o for o, p in intact(records, lo, hi, shift) if (o, p) not in good]
    assert not missing, f"intact records at {missing} not read (damage [{lo}, {hi}), shift {shift})"


def _fuzz(tmp_path: Path, payloads: list[bytes], cases: int, seed: int) -> None:
    data = b"".join(encode_record(p) for p in payloads)
    records, off = [], 0
    for p in payloads:
        records.append((off, p))
        off += 16 + len(p)
    rng = np.random.default_rng(seed)
    path = tmp_path / "fuzz.tfrecord"
    for case in range(cases):
        kind = KINDS[case % len(KINDS)]
        damaged, lo, hi, shift = corrupt(data, rng, kind)
        path.write_bytes(damaged)
        check_file(path, records, lo, hi, shift)


def synthetic_payloads(count: int = 4) -> list[bytes]:
    return [to_proto(generate(7, i, 2.0)).SerializeToString() for i in range(count)]


def test_fuzz_synthetic_tfrecords(tmp_path: Path) -> None:
    payloads = synthetic_payloads()
    _fuzz(tmp_path, payloads, cases=105, seed=14)


def test_fuzz_real_womd_tfrecords(tmp_path: Path, womd_dir: Path) -> None:
    real = [p for f in sorted(womd_dir.glob("*.tfrecord")) for _, p in read_records(f)]
    small = synthetic_payloads(2)
    for i, record in enumerate(real):  # each real record between two synthetic ones
        _fuzz(tmp_path, [small[0], record, small[1]], cases=35, seed=100 + i)


def test_fuzz_payloads_with_valid_framing(tmp_path: Path) -> None:
    """Damaged Scenario bytes re-framed with valid CRCs: parse errors are DecodeError only; the parsed
    ones pass the guards without raising."""
    rng = np.random.default_rng(5)
    base = synthetic_payloads(1)[0]
    for case in range(60):
        damaged = corrupt(base, rng, KINDS[case % 6])[0]
        try:
            scenario = parse_scenario(damaged)
        except DecodeError:
            continue
        guards.scenario_rejection(scenario)


def test_fuzz_frame_files(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    frame = {k: rng.standard_normal(s).astype(np.float32) for k, s in FRAME_SHAPES.items()}
    src = tmp_path / "f_20.npz"
    write_frame(src, frame)
    data = src.read_bytes()
    path = tmp_path / "bad_20.npz"
    outcomes = {"rejected": 0, "loaded": 0}
    for case in range(60):
        path.write_bytes(corrupt(data, rng, KINDS[case % 6])[0])
        with no_hang():
            try:
                arrays = load_frame(path)
            except FrameLoadError as exc:
                assert str(path) in str(exc)
                outcomes["rejected"] += 1
                continue
        assert all(arrays[k].shape == s and np.isfinite(arrays[k]).all() for k, s in FRAME_SHAPES.items())
        outcomes["loaded"] += 1
    assert outcomes["rejected"] > 0
