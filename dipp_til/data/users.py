"""Users by k-means over ground-truth style features (README "Users"): `python -m dipp_til.data users ...`.

1. sample `dataset_size` frames of the test split (seeded); 2. ground-truth features and classes;
3. per class (straight, turn): k-means (k-means++, restarts, seeded) on the raw 7 features;
4. user ids 1..k by ascending efficiency (speed-gap) feature of the centre; 5. per user keep exactly the
`frames_per_user` frames of that class nearest the centre (Euclidean, ties by frame order; a user set may
take a frame of a neighbouring cluster when its own cluster is smaller); 6. write one user set per
(class, user) `{class}_user{u}.npz` (frame arrays stacked, `frame_ids`, `features`, `center`, `distance`),
`user_expectations.json`, and the expectation table (`user_expectations.md` / `.csv`, paper layout).
Deviation from upstream (README deviations): k-means++ with restarts and the exact nearest frames.
Upstream's choices are options: `--sample first` (the first `dataset_size` frames in file order instead of
a seeded random sample), `--user_order cluster` (users in k-means label order instead of by efficiency),
`--nearest_from cluster` (up to `frames_per_user` frames of the centre's own cluster, so a set can be
smaller, instead of the class's nearest frames).
Bad frames (unreadable, NaN / inf) are skipped, named and counted; a style class with fewer frames than
users is an error. The whole output folder is built beside `save_path` and swapped in as a whole, so a
rerun or an interrupted run never leaves old user sets beside new ones.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from sklearn.cluster import KMeans
from tqdm import tqdm

from dipp_til.atomic import atomic_file, other_files, replace_folder
from dipp_til.data.dataset import FrameDataset, FrameLoader, list_frames, load_frame
from dipp_til.data.user_tables import write_tables
from dipp_til.entry import setup_entry_point
from dipp_til.style.classify import STYLE_CLASSES, classify_ground_truth
from dipp_til.style.features import FEATURE_NAMES, PAPER_LABELS, ground_truth_features
from dipp_til.types import FRAME_SHAPES, FrameClass

log = logging.getLogger(__name__)
EFFICIENCY = FEATURE_NAMES.index("speed_gap")
EXPECTATIONS_JSON = "user_expectations.json"
SAMPLES = ("random", "first")  # which `dataset_size` frames: a seeded random sample | the first in file order
USER_ORDERS = ("efficiency", "cluster")  # user ids: centres by ascending efficiency | k-means label order
NEAREST_FROM = ("class", "cluster")  # a user's frames: nearest of the whole class | of the centre's cluster


def class_name(frame_class: FrameClass | int) -> str:
    return FrameClass(int(frame_class)).name.lower()


def user_set_path(root: str | os.PathLike, frame_class: FrameClass | int, user: int) -> Path:
    """Path of the user set of (class, user), user 1-based."""
    return Path(root) / f"{class_name(frame_class)}_user{user}.npz"


class UserSetError(ValueError):
    """The test split cannot give the requested user sets (no usable frames, a class too small)."""


def frame_features(
    files: list[Path],
    batch_size: int = 64,
    num_workers: int = 0,
    progress: bool = True,
    skipped: dict[str, str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth features (M, 7) float64 and classes (M,) int of frame files.

    skipped: when given, bad frames are skipped and recorded there ({path: reason}); the rows are then
    those of the good files in order. Without it a bad frame raises `FrameLoadError`.
    """
    loader = FrameLoader(FrameDataset(files, skip_bad=skipped is not None), batch_size=batch_size,
                         shuffle=False, num_workers=num_workers)  # fmt: skip
    feats, classes = [], []
    with torch.no_grad():
        for batch in tqdm(loader, desc="features", disable=not progress):
            feats.append(ground_truth_features(batch.ground_truth, batch.ref_line, batch.current_state))
            classes.append(classify_ground_truth(batch.ground_truth))
    if skipped is not None:
        skipped.update(loader.skipped)
    if not feats:
        return np.zeros((0, len(FEATURE_NAMES))), np.zeros(0, dtype=np.int64)
    return torch.cat(feats).double().numpy(), torch.cat(classes).numpy()


def sample_files(files: list[Path], dataset_size: int, seed: int, sample: str = "random") -> list[Path]:
    """At most `dataset_size` of `files` (kept in order): a seeded random sample, or the first ones."""
    if sample not in SAMPLES:
        raise ValueError(f"sample must be one of {SAMPLES}, got {sample!r}")
    if len(files) <= dataset_size or sample == "first":
        return files[:dataset_size]
    rng = np.random.default_rng(seed)
    return [files[i] for i in np.sort(rng.choice(len(files), dataset_size, replace=False))]


def kmeans_centers(
    features: np.ndarray, k: int, seed: int, n_init: int = 10, user_order: str = "efficiency"
) -> np.ndarray:
    """k-means++ centres (k, 7) with `n_init` restarts, sorted by ascending efficiency feature
    (`user_order="cluster"`: in k-means label order, as upstream numbers its users)."""
    if len(features) < k:
        raise ValueError(f"k-means needs at least k = {k} frames, got {len(features)}")
    km = KMeans(n_clusters=k, init="k-means++", n_init=n_init, tol=1e-4, max_iter=300, random_state=seed)
    km.fit(features)
    centers = km.cluster_centers_
    if user_order not in USER_ORDERS:
        raise ValueError(f"user_order must be one of {USER_ORDERS}, got {user_order!r}")
    if user_order == "cluster":
        return centers
    order = np.lexsort((np.arange(k), centers[:, EFFICIENCY]))
    return centers[order]


def nearest_frames(features: np.ndarray, center: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (min(n, M),) of the n rows of features (M, 7) nearest `center` (stable) and their distances."""
    dist = np.linalg.norm(features - center[None], axis=1)
    idx = np.argsort(dist, kind="stable")[:n]
    return idx, dist[idx]


def select_users(
    features: np.ndarray,
    classes: np.ndarray,
    num_users: int,
    frames_per_user: int,
    seed: int,
    user_order: str = "efficiency",
    nearest_from: str = "class",
) -> dict[int, list[dict[str, np.ndarray]]]:
    """{class: [user 1..k: {"index", "distance", "center"}]} for the style classes; indices into features.

    nearest_from "class": the `frames_per_user` frames of the class nearest each centre; "cluster": only
    frames whose nearest centre it is (first centre on ties), up to `frames_per_user`."""
    out: dict[int, list[dict[str, np.ndarray]]] = {}
    for c in STYLE_CLASSES:
        rows = np.flatnonzero(classes == int(c))
        if len(rows) < num_users:
            raise UserSetError(f"class {class_name(c)} has {len(rows)} usable frames, fewer than the "
                               f"{num_users} users (class counts: {_counts(classes)})")  # fmt: skip
        if len(rows) < frames_per_user:
            log.warning(
                "class %s has only %d frames (< %d per user)", class_name(c), len(rows), frames_per_user
            )
        centers = kmeans_centers(features[rows], num_users, seed, user_order=user_order)
        if nearest_from not in NEAREST_FROM:
            raise ValueError(f"nearest_from must be one of {NEAREST_FROM}, got {nearest_from!r}")
        members = [rows] * num_users
        if nearest_from == "cluster":
            to_centers = np.linalg.norm(features[rows][:, None] - centers[None], axis=2)
            members = [rows[np.argmin(to_centers, axis=1) == u] for u in range(num_users)]
        if not all(len(m) for m in members):
            raise UserSetError(f"class {class_name(c)}: a k-means centre is nearest to no frame")
        users = []
        for center, pool in zip(centers, members):
            idx, dist = nearest_frames(features[pool], center, frames_per_user)
            users.append({"index": pool[idx], "distance": dist, "center": center})
        out[int(c)] = users
    return out


def _counts(classes: np.ndarray) -> dict[str, int]:
    return {class_name(c): int((classes == int(c)).sum()) for c in FrameClass}


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with atomic_file(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def write_user_set(path: Path, files: list[Path], features: np.ndarray, user: dict[str, np.ndarray]) -> None:
    """Stack the user's frames (keys as the frame files) with frame ids, features, centre and distances."""
    frames = [load_frame(files[i]) for i in user["index"]]
    arrays = {k: np.stack([f[k] for f in frames]) for k in FRAME_SHAPES}
    arrays.update(
        frame_ids=np.array([files[i].stem for i in user["index"]]),
        features=features[user["index"]].astype(np.float32),
        center=user["center"],
        distance=user["distance"],
    )
    _atomic_savez(path, arrays)


OUTPUT_PATTERNS = ("*_user*.npz", "user_expectations.*")


def foreign_files(folder: Path) -> list[str]:
    """Names in `folder` that `users` did not write (a folder holding them is never replaced)."""
    return other_files(folder, OUTPUT_PATTERNS)


def build_users(
    test_set: str,
    save_path: str,
    dataset_size: int = 10000,
    num_users: int = 3,
    frames_per_user: int = 64,
    seed: int = 25,
    num_workers: int = 0,
    sample: str = "random",
    user_order: str = "efficiency",
    nearest_from: str = "class",
) -> dict:
    """Run steps 1–6 of the module docstring; returns the JSON summary that is written.

    sample / user_order / nearest_from: see `SAMPLES`, `USER_ORDERS`, `NEAREST_FROM` (defaults: ours).

    Raises `UserSetError` (nothing written) when no frame is usable or a style class has fewer usable
    frames than users, or when `save_path` holds files `users` did not write.
    """
    out = Path(save_path)
    foreign = foreign_files(out)
    if foreign:
        raise UserSetError(f"{out} holds other files ({', '.join(foreign[:5])}); use a folder of its own")
    files = list_frames(test_set)
    if not files:
        raise UserSetError(f"no frames in {test_set}")
    files = sample_files(files, dataset_size, seed, sample)
    skipped: dict[str, str] = {}
    features, classes = frame_features(files, num_workers=num_workers, skipped=skipped)
    files = [f for f in files if str(f) not in skipped]
    if skipped:
        log.warning("%d of %d frames skipped as unusable", len(skipped), len(skipped) + len(files))
    log.info("%d frames: %s", len(files), _counts(classes))
    users = select_users(features, classes, num_users, frames_per_user, seed, user_order, nearest_from)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
    try:
        choices = {"sample": sample, "user_order": user_order, "nearest_from": nearest_from}
        summary = _write_all(tmp, users, files, features, classes, skipped, num_users, frames_per_user, seed,
                             choices)  # fmt: skip
        replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def _write_all(
    out: Path, users, files, features, classes, skipped, num_users, frames_per_user, seed, choices
) -> dict:
    expect: dict[str, dict[int, list[float]]] = {}
    for c, per_user in users.items():
        for u, user in enumerate(per_user, start=1):
            write_user_set(user_set_path(out, c, u), files, features, user)
            expect.setdefault(class_name(c), {})[u] = features[user["index"]].mean(axis=0).tolist()
    summary = {
        "feature_names": list(FEATURE_NAMES),
        "paper_labels": list(PAPER_LABELS),
        "seed": seed,
        "num_users": num_users,
        "frames_per_user": frames_per_user,
        "num_frames": len(files),
        "class_counts": _counts(classes),
        "frames_skipped": dict(sorted(skipped.items())),
        **choices,
        "expectations": {c: {str(u): v for u, v in per.items()} for c, per in expect.items()},
    }
    with atomic_file(out / EXPECTATIONS_JSON, "w") as fh:
        fh.write(json.dumps(summary, indent=2))
    write_tables(out, expect)
    return summary


def load_user_set(root: str | os.PathLike, frame_class: FrameClass | int, user: int) -> dict[str, np.ndarray]:
    """Arrays of one user set (frame keys, `frame_ids`, `features`, ...); FileNotFoundError if absent."""
    path = user_set_path(root, frame_class, user)
    if not path.is_file():
        raise FileNotFoundError(f"missing user set {path} (run `python -m dipp_til.data users`)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as exc:  # noqa: BLE001 - any decoding failure: a message naming the file
        raise UserSetError(f"cannot read user set {path}: {type(exc).__name__}: {exc}") from exc
    missing = [k for k in (*FRAME_SHAPES, "frame_ids", "features") if k not in arrays]
    if missing:
        raise UserSetError(f"user set {path} lacks {missing}; rebuild it (`python -m dipp_til.data users`)")
    bad = [k for k, v in arrays.items() if v.dtype.kind == "f" and not np.isfinite(v).all()]
    if bad:
        raise UserSetError(f"user set {path} has non-finite values in {bad}")
    return arrays


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m dipp_til.data users", description=__doc__.splitlines()[0])
    p.add_argument("--test_set", required=True, help="folder of test-split frames")
    p.add_argument("--save_path", required=True, help="output folder for the user sets and tables")
    p.add_argument("--dataset_size", type=int, default=10000, help="frames sampled from the test split")
    p.add_argument("--num_users", type=int, default=3, help="k of k-means, per class")
    p.add_argument("--frames_per_user", type=int, default=64)
    p.add_argument("--seed", type=int, default=25)
    p.add_argument("--num_workers", type=int, default=0, help="data-loader workers for the feature pass")
    upstream_choices = (
        ("--sample", SAMPLES, "which --dataset_size frames: a seeded random sample | the first"),
        ("--user_order", USER_ORDERS, "user ids by ascending efficiency | k-means label order"),
        ("--nearest_from", NEAREST_FROM, "a user's frames: nearest of the class | of the centre's cluster"),
    )
    for flag, choices, text in upstream_choices:  # the first choice is ours, the second upstream's
        p.add_argument(
            flag, choices=choices, default=choices[0], help=f"{text} ({choices[1]!r}: upstream PP-TIL's)"
        )
    args = p.parse_args(argv)
    if not Path(args.test_set).is_dir():
        p.error(f"--test_set {args.test_set} is not a folder")
    if min(args.dataset_size, args.num_users, args.frames_per_user) < 1:
        p.error("--dataset_size, --num_users and --frames_per_user must be >= 1")
    foreign = foreign_files(Path(args.save_path))
    if foreign:
        p.error(
            f"--save_path {args.save_path} holds other files ({', '.join(foreign[:5])}); "
            "use a folder of its own (it is replaced as a whole)"
        )
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    setup_entry_point()
    try:
        summary = build_users(
            args.test_set,
            args.save_path,
            args.dataset_size,
            args.num_users,
            args.frames_per_user,
            args.seed,
            args.num_workers,
            args.sample,
            args.user_order,
            args.nearest_from,
        )
    except UserSetError as exc:
        log.error("%s", exc)
        return 1
    log.info(
        "wrote %d user sets to %s", sum(len(v) for v in summary["expectations"].values()), args.save_path
    )
    return 0 if summary["expectations"] else 1
