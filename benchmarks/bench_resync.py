"""TFRecord resynchronisation benchmark: scanning damaged bytes for the next valid record.

Baseline (same run): the byte-by-byte search (one masked-CRC32C call on the 8 length bytes per position,
the old reader). New: `tfrecord.header_candidates` (numpy, vectorised per byte
phase). Both scan the same buffers (random bytes and zeros) and must find the same candidates; the
full reader is also timed on a file with the damaged region between two records.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dipp_til.data import tfrecord


def _baseline(buf: bytes, max_length: int) -> list[int]:
    out = []
    for i in range(len(buf) - 11):
        if tfrecord._header_ok(buf, i) and int.from_bytes(buf[i : i + 8], "little") <= max_length:
            out.append(i)
    return out


def _mib_s(nbytes: int, seconds: float) -> float:
    return nbytes / 2**20 / seconds if seconds > 0 else float("inf")


def run(quick: bool = False) -> dict[str, Any]:
    base_mib = 1 if quick else 4
    new_mib = 16 if quick else 64
    result: dict[str, Any] = {"crc32c_backend": tfrecord.CRC32C_BACKEND}
    rng = np.random.default_rng(0)
    for kind in ("random", "zeros"):
        make = (lambda n: rng.integers(0, 256, n, dtype=np.uint8).tobytes()) if kind == "random" else bytes
        small = make(base_mib << 20)
        t = time.perf_counter()
        expect = _baseline(small, len(small))
        t_base = time.perf_counter() - t
        t = time.perf_counter()
        got = tfrecord.header_candidates(small, len(small), len(small)).tolist()
        t_new = time.perf_counter() - t
        assert got == expect, "vectorised search disagrees with the byte-by-byte baseline"
        result[kind] = {
            "baseline_MiB_s": _mib_s(len(small), t_base),
            "new_MiB_s": _mib_s(len(small), t_new),
            "speedup": t_base / t_new if t_new > 0 else float("inf"),
            "bytes": len(small),
        }
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "g.tfrecord"
        garbage = rng.integers(0, 256, new_mib << 20, dtype=np.uint8).tobytes()
        path.write_bytes(tfrecord.encode_record(b"a") + b"\x01" + garbage + tfrecord.encode_record(b"b"))
        t = time.perf_counter()
        good = [x for _, x in tfrecord.scan_records(path) if isinstance(x, bytes)]
        dt = time.perf_counter() - t
        assert good == [b"a", b"b"]
        result["reader"] = {"garbage_MiB": new_mib, "seconds": dt, "MiB_s": _mib_s(len(garbage), dt)}
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=2))
