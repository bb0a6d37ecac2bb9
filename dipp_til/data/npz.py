"""Frame `.npz` bytes: a standard ZIP of `.npy` members, DEFLATE-compressed (what `np.savez_compressed`
writes, readable by `np.load` and any ZIP reader).

Compression is the costliest step of writing a frame (450 KB of `map_lanes` per frame): `np.savez_compressed`
runs zlib at level 6 (~5 ms per frame). Here members are deflated at level 1 with ISA-L (`isal`, ~0.5 ms
per frame, files as small as zlib level 1 ones) when it is installed, otherwise with zlib at level 1
(~3 ms, ~5 % larger files than level 6). Both produce ordinary raw DEFLATE streams; the arrays read back
are bit-identical. Members carry a fixed timestamp (1980-01-01), so the same arrays give the same bytes.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Mapping

import numpy as np

try:  # pragma: no branch - depends on the environment
    from isal import isal_zlib as _deflate_lib

    DEFLATE_BACKEND = "isal"
except ImportError:  # pragma: no cover
    _deflate_lib = zlib
    DEFLATE_BACKEND = "zlib"

LEVEL = 1
_DOS_DATE = (0 << 9) | (1 << 5) | 1  # 1980-01-01, the ZIP epoch
_DOS_TIME = 0
_LOCAL = struct.Struct("<IHHHHHIIIHH")  # local file header
_CENTRAL = struct.Struct("<IHHHHHHIIIHHHHHII")  # central directory header
_END = struct.Struct("<IHHHHIIH")  # end of central directory record
_VERSION = 20  # 2.0: DEFLATE
_DEFLATED = 8
_MAX = 0xFFFFFFFF


def deflate(data: bytes) -> bytes:
    """Raw DEFLATE stream (no zlib header) of `data` at `LEVEL`."""
    c = _deflate_lib.compressobj(LEVEL, _deflate_lib.DEFLATED, -15)
    return c.compress(data) + c.flush()


def npy_bytes(array: np.ndarray) -> bytes:
    """The `.npy` file bytes of an array (numpy's own format writer)."""
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asanyarray(array), allow_pickle=False)
    return buf.getvalue()


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """A compressed `.npz` holding `arrays` as members `<key>.npy`, in mapping order."""
    out = io.BytesIO()
    central = []
    for key, array in arrays.items():
        name = f"{key}.npy".encode()
        raw = npy_bytes(array)
        packed = deflate(raw)
        crc = _deflate_lib.crc32(raw)
        if len(raw) >= _MAX or len(packed) >= _MAX or out.tell() >= _MAX:
            raise ValueError(f"{key}: too large for a ZIP without ZIP64 extensions")
        offset = out.tell()
        stamp = (_DEFLATED, _DOS_TIME, _DOS_DATE, crc, len(packed), len(raw), len(name))
        out.write(_LOCAL.pack(0x04034B50, _VERSION, 0, *stamp, 0))
        out.write(name)
        out.write(packed)
        central.append(_CENTRAL.pack(0x02014B50, _VERSION, _VERSION, 0, *stamp, 0, 0, 0, 0, 0, offset) + name)
    start = out.tell()
    for entry in central:
        out.write(entry)
    size = out.tell() - start
    out.write(_END.pack(0x06054B50, 0, 0, len(central), len(central), size, start, 0))
    return out.getvalue()
