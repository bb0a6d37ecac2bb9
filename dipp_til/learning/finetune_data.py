"""Data side of PP-TIL fine-tuning: expert frames by class, user sets, the exact-proportion sampler.

Expert (source-domain) frames come from the training split, classified once by their ground truth
(cached as `expert_classes.json` in the run folder). A user is one user set per style class
(`dipp_til.data.users`), kept in memory with its feature expectation (mean GT features, (7,)).
Deviation from upstream (README deviations): every per-class batch holds exactly ⌊N·P⌋ expert frames and
N − ⌊N·P⌋ user frames (upstream fills the batch by chance).
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from dipp_til.atomic import atomic_write_text
from dipp_til.data.dataset import FrameLoadError, collate_frames, list_frames, load_frame
from dipp_til.data.users import load_user_set
from dipp_til.style.classify import STYLE_CLASSES, classify_ground_truth
from dipp_til.types import FRAME_SHAPES, FrameClass, ScenarioBatch

log = logging.getLogger(__name__)
CLASS_CACHE = "expert_classes.json"


def _read_gt(path: Path, skipped: dict[str, str] | None = None) -> np.ndarray | None:
    """The frame's `gt_future_states`; a bad frame raises `FrameLoadError`, or with `skipped` is
    recorded there ({path: reason}) and gives None."""
    try:
        return load_frame(path, keys=("gt_future_states",))["gt_future_states"]
    except FrameLoadError as exc:
        if skipped is None:
            raise
        log.warning("skipping expert frame %s: %s", path, exc.reason)
        skipped[str(path)] = str(exc.reason)
        return None


def classify_frames(
    files: list[Path], progress: bool = True, chunk: int = 256, skipped: dict[str, str] | None = None
) -> np.ndarray:
    """Ground-truth class (M,) int of each frame file (reads only `gt_future_states`).

    skipped: when given, bad frames are recorded there and left out (rows = the good files in order).
    """
    out = []
    for i in tqdm(range(0, len(files), chunk), desc="classify experts", disable=not progress):
        gts = [g for g in (_read_gt(p, skipped) for p in files[i : i + chunk]) if g is not None]
        if gts:
            out.append(classify_ground_truth(torch.from_numpy(np.stack(gts))).numpy())
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def expert_classes(
    train_set: str | os.PathLike, cache_dir: str | os.PathLike | None = None, progress: bool = True
) -> tuple[list[Path], np.ndarray]:
    """(files, classes) of the training split, reusing `cache_dir/expert_classes.json` when it matches
    (progress: the classification bar)."""
    files = list_frames(train_set)
    listed = [p.name for p in files]
    cache = Path(cache_dir) / CLASS_CACHE if cache_dir else None
    if cache is not None and cache.is_file():
        try:
            data = json.loads(cache.read_text())
        except (OSError, ValueError):  # a torn or foreign cache is recomputed
            data = {}
        if data.get("listed", data.get("files")) == listed:
            kept = [Path(train_set) / n for n in data["files"]]
            return kept, np.asarray(data["classes"], dtype=np.int64)
    skipped: dict[str, str] = {}
    classes = classify_frames(files, progress, skipped=skipped)
    if skipped:
        log.warning("%d of %d expert frames skipped as unusable", len(skipped), len(files))
        files = [p for p in files if str(p) not in skipped]
    if cache is not None:
        data = {
            "train_set": str(train_set),
            "listed": listed,
            "files": [p.name for p in files],
            "classes": classes.tolist(),
            "skipped": skipped,
        }
        atomic_write_text(cache, json.dumps(data))
    counts = {c.name.lower(): int((classes == int(c)).sum()) for c in FrameClass}
    log.info("expert frames by class: %s", counts)
    return files, classes


@dataclass
class UserClassData:
    """One user's frames of one class (all in memory) and its feature expectation (7,)."""

    batch: ScenarioBatch
    expectation: torch.Tensor
    features: torch.Tensor  # (n, 7) ground-truth features of the user frames


def load_user(users_root: str | os.PathLike, user: int) -> dict[FrameClass, UserClassData]:
    """The user's sets for straight and turn; FileNotFoundError naming a missing set."""
    out = {}
    for c in STYLE_CLASSES:
        arrays = load_user_set(users_root, c, user)
        batch = ScenarioBatch.from_arrays(
            {k: arrays[k] for k in FRAME_SHAPES}, frame_ids=[str(s) for s in arrays["frame_ids"]]
        )
        feats = torch.as_tensor(arrays["features"], dtype=torch.float32)
        out[c] = UserClassData(batch=batch, expectation=feats.mean(dim=0), features=feats)
    return out


def draw_indices(pool: int, n: int, generator: torch.Generator) -> torch.Tensor:
    """n indices into range(pool): distinct while n ≤ pool, otherwise concatenated permutations."""
    if n == 0:
        return torch.zeros(0, dtype=torch.long)
    if pool <= 0:
        raise ValueError(f"cannot draw {n} frames from an empty pool")
    reps = math.ceil(n / pool)
    return torch.cat([torch.randperm(pool, generator=generator) for _ in range(reps)])[:n]


class MixedBatchSampler:
    """Per class: exactly ⌊N·P⌋ expert frames of that class + N − ⌊N·P⌋ frames of the user's set.

    expert_index: {class: indices into the expert file list}; user_sizes: {class: frames in the user set}.
    """

    def __init__(
        self,
        expert_index: dict[FrameClass, np.ndarray],
        user_sizes: dict[FrameClass, int],
        batch_size: int,
        proportion: float,
        seed: int,
    ) -> None:
        self.n_expert = math.floor(batch_size * proportion + 1e-9)
        self.n_user = batch_size - self.n_expert
        self.expert_index = {c: np.asarray(v, dtype=np.int64) for c, v in expert_index.items()}
        self.user_sizes = dict(user_sizes)
        for c in STYLE_CLASSES:
            if self.n_expert and len(self.expert_index.get(c, ())) == 0:
                raise ValueError(f"no expert frames of class {c.name.lower()} in the training split")
        self.generator = torch.Generator().manual_seed(int(seed))

    def sample(self, frame_class: FrameClass) -> tuple[np.ndarray, np.ndarray]:
        """(expert file indices (⌊N·P⌋,), user-set row indices (N − ⌊N·P⌋,)) for one class step."""
        pool = self.expert_index[frame_class]
        e = draw_indices(len(pool), self.n_expert, self.generator).numpy()
        u = draw_indices(self.user_sizes[frame_class], self.n_user, self.generator).numpy()
        return pool[e], u


def mixed_batch(
    files: list[Path], expert_rows: np.ndarray, user: UserClassData, user_rows: np.ndarray
) -> ScenarioBatch:
    """Expert frames (loaded now) followed by user frames; frame ids kept."""
    parts = []
    if len(expert_rows):
        items = [{**load_frame(files[i]), "frame_id": files[i].stem} for i in expert_rows]
        parts.append(collate_frames(items))
    if len(user_rows):
        parts.append(user.batch.index(torch.as_tensor(user_rows)))
    return parts[0] if len(parts) == 1 else ScenarioBatch.concat(parts)
