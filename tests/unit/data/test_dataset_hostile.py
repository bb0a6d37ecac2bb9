"""Hostile frame files: non-finite values, decompression bombs, lying headers, bad zlib
streams; the skipping loader counts and names each bad frame and keeps the rest."""

from __future__ import annotations

import io
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from dipp_til.data.dataset import FrameDataset, FrameLoader, FrameLoadError, load_frame
from dipp_til.data.frame_factory import random_frame
from dipp_til.data.process_io import write_frame
from dipp_til.types import FRAME_SHAPES


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _frame_members(frame: dict[str, np.ndarray]) -> dict[str, bytes]:
    return {f"{k}.npy": _npy(v) for k, v in frame.items()}


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_frame_rejected_naming_key(tmp_path: Path, value: float) -> None:
    frame = random_frame(0)
    frame["gt_future_states"][3, 7, 1] = value
    path = tmp_path / "nan_20.npz"
    np.savez_compressed(path, **frame)
    with pytest.raises(FrameLoadError, match="gt_future_states has 1 non-finite") as err:
        load_frame(path)
    assert str(path) in str(err.value)


def test_bomb_rejected_from_declared_size_before_decompression(tmp_path: Path) -> None:
    members = _frame_members(random_frame(1))
    header = _npy(np.zeros(FRAME_SHAPES["map_lanes"], np.float32))[:128]
    members["map_lanes.npy"] = header + bytes(64 << 20)  # 64 MB of zeros: a ~64 KB member
    path = _zip(tmp_path / "bomb_20.npz", members)
    assert path.stat().st_size < 2 << 20
    tracemalloc.start()
    with pytest.raises(FrameLoadError, match="map_lanes declares"):
        load_frame(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 16 << 20


def test_lying_npy_header_rejected_before_reading(tmp_path: Path) -> None:
    members = _frame_members(random_frame(2))
    members["ego.npy"] = _npy(np.zeros((20000, 20000), np.float32)[:0].reshape(0, 20000))
    path = _zip(tmp_path / "lie_20.npz", members)
    with pytest.raises(FrameLoadError, match="ego has shape"):
        load_frame(path)


def test_member_longer_than_its_header_says(tmp_path: Path) -> None:
    members = _frame_members(random_frame(3))
    members["ego.npy"] += b"\0" * 64
    with pytest.raises(FrameLoadError, match="ego has trailing data"):
        load_frame(_zip(tmp_path / "long_20.npz", members))


def test_corrupt_deflate_stream_is_frame_error(tmp_path: Path) -> None:
    path = tmp_path / "z_20.npz"
    write_frame(path, random_frame(4))
    data = bytearray(path.read_bytes())
    for i in range(200, 260):
        data[i] ^= 0xA5  # inside the first member's compressed stream
    path.write_bytes(bytes(data))
    with pytest.raises(FrameLoadError, match="unreadable|non-finite|trailing|truncated"):
        load_frame(path)


def test_loader_skips_bad_frames_counts_and_names_them(tmp_path: Path) -> None:
    for i in range(6):
        write_frame(tmp_path / f"s_{i}.npz", random_frame(i))
    bad = random_frame(9)
    bad["ego"][0, 0] = np.nan
    write_frame(tmp_path / "s_nan.npz", bad)
    (tmp_path / "s_junk.npz").write_bytes(b"PK\x03\x04 not really")
    loader = FrameLoader(FrameDataset(tmp_path, skip_bad=True), batch_size=3, shuffle=False)
    ids = [fid for batch in loader for fid in batch.frame_ids]
    assert ids == [f"s_{i}" for i in range(6)]
    assert sorted(Path(p).name for p in loader.skipped) == ["s_junk.npz", "s_nan.npz"]
    assert "non-finite" in loader.skipped[str(tmp_path / "s_nan.npz")]
    list(loader)  # a second epoch does not count them twice
    assert len(loader.skipped) == 2
    with pytest.raises(FrameLoadError):
        FrameDataset(tmp_path)[6]  # default: still raises
