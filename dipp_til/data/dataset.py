"""Frame dataset and collate (SPEC §3.4).

A frame is one `{scenario_id}_{t}.npz` file with DIPP's keys, shapes and float32 dtype
(`dipp_til.types.FRAME_SHAPES`); both `np.savez` (upstream) and `np.savez_compressed` (ours) files load.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import Dataset

from dipp_til.types import FRAME_SHAPES, ScenarioBatch

FRAME_DTYPE = np.float32


class FrameLoadError(Exception):
    """A frame file is unreadable, corrupt, or does not match the frame contract."""

    def __init__(self, path: str | os.PathLike, reason: str | None = None) -> None:
        # One-argument form (message only) lets torch's DataLoader re-raise it from a worker.
        self.path = str(path)
        self.reason = reason
        super().__init__(self.path if reason is None else f"cannot load frame {self.path}: {reason}")


def load_frame(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Load one frame `.npz` and check it against `FRAME_SHAPES` (keys, shapes, float32).

    Returns a dict key -> array (only the contract keys). Raises `FrameLoadError` naming the file.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in FRAME_SHAPES if k not in data.files]
            if missing:
                raise FrameLoadError(path, f"missing keys {missing} (has {sorted(data.files)})")
            arrays = {k: data[k] for k in FRAME_SHAPES}
    except FrameLoadError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise FrameLoadError(path, f"unreadable ({type(exc).__name__}: {exc})") from exc
    for key, shape in FRAME_SHAPES.items():
        arr = arrays[key]
        if arr.shape != shape:
            raise FrameLoadError(path, f"{key} has shape {arr.shape}, expected {shape}")
        if arr.dtype != FRAME_DTYPE:
            raise FrameLoadError(path, f"{key} has dtype {arr.dtype}, expected float32")
    return arrays


def list_frames(root: str | os.PathLike) -> list[Path]:
    """Sorted frame files directly inside `root` (hidden temp files excluded)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"frame folder not found: {root}")
    return sorted(p for p in root.glob("*.npz") if not p.name.startswith("."))


class FrameDataset(Dataset):
    """Frames of a folder (sorted by file name, deterministic) or of an explicit list of files.

    Item: dict of the six frame arrays (numpy, float32) plus `"frame_id"` (the file stem).
    """

    def __init__(self, root_or_files: str | os.PathLike | Sequence[str | os.PathLike]) -> None:
        if isinstance(root_or_files, (str, os.PathLike)):
            self.files = list_frames(root_or_files)
        else:
            self.files = [Path(p) for p in root_or_files]

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> dict[str, Any]:
        path = self.files[index]
        item: dict[str, Any] = dict(load_frame(path))
        item["frame_id"] = path.stem
        return item

    @property
    def frame_ids(self) -> list[str]:
        return [p.stem for p in self.files]


def collate_frames(items: Sequence[dict[str, Any]]) -> ScenarioBatch:
    """Stack dataset items into a `ScenarioBatch` (B = len(items)); keeps frame ids in order."""
    if not items:
        raise ValueError("collate_frames needs at least one item")
    arrays = {k: np.stack([it[k] for it in items]) for k in FRAME_SHAPES}
    return ScenarioBatch.from_arrays(arrays, frame_ids=[str(it["frame_id"]) for it in items])
