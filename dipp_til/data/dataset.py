"""Frame dataset and collate (docs/FRAME_FORMAT.md "Loading").

A frame is one `{scenario_id}_{t}.npz` file with DIPP's keys, shapes and float32 dtype
(`dipp_til.types.FRAME_SHAPES`); both `np.savez` (upstream) and compressed (ours: `npz.npz_bytes`, the
format of `np.savez_compressed`) files load.
Frames are untrusted input: every member's declared sizes (zip directory and npy header) are checked
before anything is decompressed, only the expected number of bytes is ever read, and non-finite values
are rejected. `FrameDataset(skip_bad=True)` + `FrameLoader` turn a bad frame into a counted, named skip.
"""

from __future__ import annotations

import logging
import math
import os
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import DataLoader, Dataset

from dipp_til.types import FRAME_SHAPES, ScenarioBatch
from dipp_til.workers import die_with_parent

log = logging.getLogger(__name__)
FRAME_DTYPE = np.float32
_NPY_HEADER_MAX = 1 << 16  # bytes of an .npy header we accept (ours are ~128)


class FrameLoadError(Exception):
    """A frame file is unreadable, corrupt, or does not match the frame contract."""

    def __init__(self, path: str | os.PathLike, reason: str | None = None) -> None:
        # One-argument form (message only) lets torch's DataLoader re-raise it from a worker.
        self.path = str(path)
        self.reason = reason
        super().__init__(self.path if reason is None else f"cannot load frame {self.path}: {reason}")


def _read_member(zf: zipfile.ZipFile, key: str, shape: tuple[int, ...], path) -> np.ndarray:
    """One `key.npy` member, checked against `shape` / float32 from its headers before reading its data."""
    expected = math.prod(shape) * np.dtype(FRAME_DTYPE).itemsize
    info = zf.getinfo(f"{key}.npy")
    if info.file_size > expected + _NPY_HEADER_MAX:
        raise FrameLoadError(path, f"{key} declares {info.file_size} bytes, a {shape} float32 array "
                                   f"needs {expected}")  # fmt: skip
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version not in ((1, 0), (2, 0), (3, 0)):
            raise FrameLoadError(path, f"{key} has unsupported npy version {version}")
        fmt = np.lib.format
        reader = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        got_shape, fortran, dtype = reader(fh, max_header_size=_NPY_HEADER_MAX)
        if dtype.hasobject:
            raise FrameLoadError(path, f"unreadable ({key} is a pickled object array; pickles are refused)")
        if tuple(got_shape) != shape:
            raise FrameLoadError(path, f"{key} has shape {tuple(got_shape)}, expected {shape}")
        if dtype != np.dtype("<f4"):
            raise FrameLoadError(path, f"{key} has dtype {dtype}, expected float32")
        data = fh.read(expected)
        if len(data) != expected:
            raise FrameLoadError(path, f"{key} is truncated ({len(data)} of {expected} bytes)")
        if fh.read(1):  # also makes zipfile verify the member's CRC
            raise FrameLoadError(path, f"{key} has trailing data")
    arr = np.frombuffer(data, dtype=FRAME_DTYPE).reshape(shape, order="F" if fortran else "C")
    return np.ascontiguousarray(arr).copy() if fortran else arr.copy()


def load_frame(path: str | os.PathLike, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Load one frame `.npz` and check it against `FRAME_SHAPES` (keys, shapes, float32, all finite).

    keys: the contract keys to read (default all). Returns key -> array. Raises `FrameLoadError`
    naming the file for anything else (bad zip, bad compression, lying sizes, NaN / inf, ...);
    no allocation exceeds the contract's sizes, whatever the file declares.
    """
    keys = list(FRAME_SHAPES) if keys is None else list(keys)
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            missing = [k for k in keys if f"{k}.npy" not in names]
            if missing:
                have = sorted(n.removesuffix(".npy") for n in names)
                raise FrameLoadError(path, f"missing keys {missing} (has {have})")
            arrays = {k: _read_member(zf, k, FRAME_SHAPES[k], path) for k in keys}
    except FrameLoadError:
        raise
    except Exception as exc:  # noqa: BLE001 - any decoding failure of an untrusted file is a bad frame
        raise FrameLoadError(path, f"unreadable ({type(exc).__name__}: {exc})") from exc
    for key, arr in arrays.items():
        bad = arr.size - int(np.isfinite(arr).sum())
        if bad:
            raise FrameLoadError(path, f"{key} has {bad} non-finite values (NaN / inf)")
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
    skip_bad: a bad frame gives `{"frame_id", "path", "error"}` instead of raising `FrameLoadError`
    (`collate_checked` / `FrameLoader` drop and count it).
    """

    def __init__(
        self, root_or_files: str | os.PathLike | Sequence[str | os.PathLike], skip_bad: bool = False
    ) -> None:
        if isinstance(root_or_files, (str, os.PathLike)):
            self.files = list_frames(root_or_files)
        else:
            self.files = [Path(p) for p in root_or_files]
        self.skip_bad = skip_bad

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> dict[str, Any]:
        path = self.files[index]
        try:
            item: dict[str, Any] = dict(load_frame(path))
        except FrameLoadError as exc:
            if not self.skip_bad:
                raise
            return {"frame_id": path.stem, "path": str(path), "error": exc.reason or str(exc)}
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


def collate_checked(items: Sequence[dict[str, Any]]) -> tuple[ScenarioBatch | None, list[tuple[str, str]]]:
    """(batch of the good items or None, [(path, reason)] of the bad ones), for `FrameDataset(skip_bad=True)`
    items."""
    bad = [(str(it["path"]), str(it["error"])) for it in items if "error" in it]
    good = [it for it in items if "error" not in it]
    return (collate_frames(good) if good else None), bad


class FrameLoader:
    """A DataLoader over frames that skips bad ones: yields `ScenarioBatch`es, counts and names each skip.

    dataset: a `FrameDataset(skip_bad=True)` (or a Subset of one); loader_kwargs go to `DataLoader`
    (its collate is `collate_checked`; workers die with the parent). `skipped`: {path: reason}, each bad
    file once however many epochs met it; each is logged once as a warning.
    """

    def __init__(self, dataset: Dataset, **loader_kwargs: Any) -> None:
        if loader_kwargs.get("num_workers", 0) > 0:
            loader_kwargs.setdefault("worker_init_fn", die_with_parent)
        self.loader = DataLoader(dataset, collate_fn=collate_checked, **loader_kwargs)
        self.skipped: dict[str, str] = {}

    def __iter__(self) -> Iterator[ScenarioBatch]:
        for batch, bad in self.loader:
            for path, reason in bad:
                if path not in self.skipped:
                    log.warning("skipping frame %s: %s", path, reason)
                    self.skipped[path] = reason
            if batch is not None:
                yield batch

    def __len__(self) -> int:
        return len(self.loader)

    @property
    def sampler(self):
        return self.loader.sampler

    @property
    def dataset(self) -> Dataset:
        return self.loader.dataset
