"""FrameDataset / load_frame / collate_frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from dipp_til.data.dataset import FrameDataset, FrameLoadError, collate_frames, load_frame
from dipp_til.data.frame_factory import random_frame


@pytest.fixture
def frame_dir(tmp_path: Path) -> Path:
    for i, name in enumerate(["sc_b_30", "sc_a_20", "sc_a_30"]):
        save = np.savez_compressed if i % 2 else np.savez  # both formats must load
        save(tmp_path / f"{name}.npz", **random_frame(i))
    (tmp_path / ".sc_c_20.npz.tmp").write_bytes(b"partial")  # a writer's temp file is not a frame
    (tmp_path / "notes.txt").write_text("not a frame")
    return tmp_path


def test_dataset_sorted_and_items_exact(frame_dir: Path) -> None:
    ds = FrameDataset(frame_dir)
    assert ds.frame_ids == ["sc_a_20", "sc_a_30", "sc_b_30"]
    item = ds[2]  # sc_b_30 was written first, with seed 0, uncompressed
    assert item["frame_id"] == "sc_b_30"
    for k, v in random_frame(0).items():
        np.testing.assert_array_equal(item[k], v)
    np.testing.assert_array_equal(ds[0]["ego"], random_frame(1)["ego"])  # compressed file


def test_file_list_keeps_given_order(frame_dir: Path) -> None:
    files = [frame_dir / "sc_b_30.npz", frame_dir / "sc_a_20.npz"]
    assert FrameDataset(files).frame_ids == ["sc_b_30", "sc_a_20"]


def test_missing_folder_raises(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nowhere"):
        FrameDataset(tmp_path / "nowhere")


def test_collate_builds_batch(frame_dir: Path) -> None:
    ds = FrameDataset(frame_dir)
    batch = collate_frames([ds[0], ds[2]])
    assert batch.frame_ids == ["sc_a_20", "sc_b_30"] and len(batch) == 2
    assert batch.map_lanes.shape == (2, 11, 6, 100, 17) and batch.map_lanes.dtype == torch.float32
    assert batch.ground_truth.shape == (2, 11, 50, 5)
    f = random_frame(0)
    torch.testing.assert_close(batch.current_state[1, 0], torch.from_numpy(f["ego"][-1]))
    torch.testing.assert_close(batch.current_state[1, 1:], torch.from_numpy(f["neighbors"][:, -1, :8]))
    torch.testing.assert_close(batch.ref_line[1], torch.from_numpy(f["ref_line"]))


def test_dataloader_with_collate(frame_dir: Path) -> None:
    loader = DataLoader(FrameDataset(frame_dir), batch_size=2, shuffle=False, collate_fn=collate_frames)
    batches = list(loader)
    assert [b.frame_ids for b in batches] == [["sc_a_20", "sc_a_30"], ["sc_b_30"]]


def _bad(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"bad_{kind}.npz"
    frame = random_frame(5)
    if kind == "truncated":
        np.savez_compressed(path, **frame)
        path.write_bytes(path.read_bytes()[:5000])
    elif kind == "garbage":
        path.write_bytes(b"\x00not an npz file at all" * 10)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "missing_key":
        frame.pop("ref_line")
        np.savez(path, **frame)
    elif kind == "shape":
        frame["neighbors"] = frame["neighbors"][:5]
        np.savez(path, **frame)
    elif kind == "dtype":
        frame["ego"] = frame["ego"].astype(np.float64)
        np.savez(path, **frame)
    elif kind == "pickled":
        frame["ego"] = np.array([{"a": 1}], dtype=object)
        np.savez(path, **frame)
    return path


@pytest.mark.parametrize(
    "kind, reason",
    [
        ("truncated", "unreadable"),
        ("garbage", "unreadable"),
        ("empty", "unreadable"),
        ("missing_key", "missing keys \\['ref_line'\\]"),
        ("shape", "neighbors has shape \\(5, 20, 9\\)"),
        ("dtype", "ego has dtype float64"),
        ("pickled", "unreadable"),
    ],
)
def test_bad_frame_names_file(tmp_path: Path, kind: str, reason: str) -> None:
    path = _bad(tmp_path, kind)
    with pytest.raises(FrameLoadError, match=reason) as err:
        load_frame(path)
    assert err.value.path == str(path) and str(path) in str(err.value)
    with pytest.raises(FrameLoadError):
        FrameDataset([path])[0]


def test_error_rebuilds_from_message() -> None:  # how DataLoader workers re-raise
    err = FrameLoadError("Caught FrameLoadError in worker: cannot load frame x.npz")
    assert "x.npz" in str(err)
