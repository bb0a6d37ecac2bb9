"""Training against bad inputs: a NaN / corrupt frame is a named skip (never `model_1_nan.pth`),
an all-bad split is a clear error, non-finite weights are never saved, mismatched weights name the file."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import train_pretrain
from dipp_til.config import ModelConfig, TrainConfig
from dipp_til.learning import checkpoint, pretrain
from dipp_til.learning.checkpoint import CheckpointError, NonFiniteWeightsError
from dipp_til.model import DIPPPredictor

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def frames(tiny_frames, tmp_path) -> tuple[Path, Path]:
    train, valid = tmp_path / "train", tmp_path / "valid"
    for folder, picks in ((train, slice(0, 3)), (valid, slice(3, 6))):
        folder.mkdir()
        for path in sorted(tiny_frames.glob("*.npz"))[picks]:
            shutil.copy(path, folder / path.name)
    return train, valid


def _nan_copy(src: Path, dst: Path) -> None:
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["ego"][5, 1] = np.nan
    np.savez_compressed(dst, **arrays)


def _argv(log_dir: Path, train: Path, valid: Path, *extra: str) -> list[str]:
    return ["--name", "run", "--log_dir", str(log_dir), "--train_set", str(train), "--valid_set", str(valid),
            "--model_config", "small", "--num_workers", "0", "--train_epochs", "1", "--pretrain_epochs", "0",
            "--batch_size", "2", "--max_steps_per_epoch", "1", *extra]  # fmt: skip


def test_nan_and_corrupt_frames_are_named_skips(frames, tmp_path: Path) -> None:
    train, valid = frames
    _nan_copy(next(valid.glob("*.npz")), valid / "zz_nan_20.npz")
    (train / "zz_junk_20.npz").write_bytes(b"PK\x03\x04garbage")
    assert train_pretrain.main(_argv(tmp_path / "logs", train, valid)) == 0
    (ckpt,) = (tmp_path / "logs" / "run").glob("model_*.pth")
    assert "nan" not in ckpt.name
    state = checkpoint.load_checkpoint(ckpt)
    assert np.isfinite(state["metrics"]["val-planningADE"])


def test_all_bad_validation_is_an_error_not_a_nan_checkpoint(frames, tmp_path: Path, caplog) -> None:
    train, valid = frames
    for path in list(valid.glob("*.npz")):
        _nan_copy(path, path)
    with caplog.at_level(logging.ERROR):
        assert train_pretrain.main(_argv(tmp_path / "logs", train, valid)) == 1
    assert "3 of 3 frames unusable" in caplog.text  # one line naming the problem, no traceback
    assert not list((tmp_path / "logs").rglob("*.pth"))


def test_non_finite_weights_are_never_saved(tmp_path: Path) -> None:
    net = DIPPPredictor(ModelConfig.small())
    with torch.no_grad():
        next(net.parameters()).view(-1)[0] = float("inf")
    with pytest.raises(NonFiniteWeightsError, match="1 non-finite values"):
        checkpoint.save_checkpoint(tmp_path / "m.pth", checkpoint.build_state(net))
    assert not list(tmp_path.iterdir())


def test_size_mismatch_names_the_file(tmp_path: Path) -> None:
    small = DIPPPredictor(ModelConfig.small())
    path = checkpoint.save_checkpoint(tmp_path / "s.pth", checkpoint.build_state(small))
    other = DIPPPredictor(ModelConfig.small().replace(width=32, heads=4, mode_heads=4))
    state = checkpoint.load_checkpoint(path)
    with pytest.raises(CheckpointError, match="s.pth: weights do not fit.*size mismatch"):
        checkpoint.load_weights(other, state["model"], path)


def test_pretrainer_uses_skipping_loader(frames) -> None:
    train, valid = frames
    cfg = TrainConfig(train_set=str(train), valid_set=str(valid), model=ModelConfig.small(), num_workers=0)
    trainer = pretrain.Pretrainer(cfg, pretrain.setup_distributed("cpu"))
    assert isinstance(trainer.valid_loader, pretrain.FrameLoader)
