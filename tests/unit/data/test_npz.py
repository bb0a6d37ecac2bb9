"""Frame files from `npz.npz_bytes`: standard compressed npz, arrays read back bit-identical."""

import io
import zipfile
import zlib

import numpy as np
import pytest

from dipp_til.data import npz
from dipp_til.types import FRAME_SHAPES


def _frame(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for key, shape in FRAME_SHAPES.items():
        a = rng.normal(size=shape).astype(np.float32)
        a[rng.random(shape) < 0.5] = 0.0  # padding zeros, as in real frames
        out[key] = a
    out["ego"][0, 0] = np.float32(-0.0)  # the sign of zero survives
    return out


@pytest.mark.parametrize("backend", ["default", "zlib"])
def test_npz_bytes_round_trip(monkeypatch, backend):
    if backend == "zlib":
        monkeypatch.setattr(npz, "_deflate_lib", zlib)
    arrays = _frame()
    data = npz.npz_bytes(arrays)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        assert zf.testzip() is None  # every member's CRC checks
        assert [i.filename for i in zf.infolist()] == [f"{k}.npy" for k in FRAME_SHAPES]
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zf.infolist())
    with np.load(io.BytesIO(data)) as back:
        assert back.files == list(FRAME_SHAPES)
        for key, a in arrays.items():
            assert back[key].dtype == a.dtype and back[key].shape == a.shape
            assert back[key].tobytes() == a.tobytes(), key
    assert len(data) < 0.8 * sum(a.nbytes for a in arrays.values())  # compressed


def test_npz_bytes_is_deterministic_and_reads_like_savez_compressed():
    arrays = _frame(1)
    assert npz.npz_bytes(arrays) == npz.npz_bytes({k: v.copy() for k, v in arrays.items()})
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    buf.seek(0)
    with np.load(buf) as ref, np.load(io.BytesIO(npz.npz_bytes(arrays))) as ours:
        assert ref.files == ours.files
        for key in ref.files:
            np.testing.assert_array_equal(ours[key], ref[key])


def test_npy_member_is_numpys_own_format():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    buf = io.BytesIO()
    np.save(buf, a)
    assert npz.npy_bytes(a) == buf.getvalue()
    assert zlib.decompress(npz.deflate(npz.npy_bytes(a)), -15) == buf.getvalue()
