"""Non-finite and nonsensical hyper-parameters are refused before any work: one-line error
naming the option, exit code 2, nothing written."""

from __future__ import annotations

import importlib
import math
from pathlib import Path

import pytest

from dipp_til.config import DataConfig, FinetuneConfig, ModelConfig, PlannerConfig, TrainConfig

REPO = Path(__file__).resolve().parents[3]


def _script(name: str):
    """A top-level script module (the repository root is on sys.path: `tests` is a package)."""
    return importlib.import_module(name)


@pytest.mark.parametrize(
    "cls, field, value",
    [
        (TrainConfig, "learning_rate", math.inf),
        (TrainConfig, "learning_rate", math.nan),
        (TrainConfig, "scheduler_gamma", -1.0),
        (TrainConfig, "scheduler_gamma", 0.0),
        (TrainConfig, "scheduler_step", 0),
        (TrainConfig, "grad_clip", math.nan),
        (TrainConfig, "plan_cost_weight", -1.0),
        (FinetuneConfig, "alpha", math.nan),
        (FinetuneConfig, "alpha", math.inf),
        (FinetuneConfig, "lr", math.inf),
        (FinetuneConfig, "cf_lr", math.nan),
        (FinetuneConfig, "lr_gamma", -0.5),
        (FinetuneConfig, "grad_clip", math.inf),
        (FinetuneConfig, "proportion", math.nan),
        (FinetuneConfig, "max_bad_steps", 0),
        (PlannerConfig, "train_step_size", math.nan),
        (PlannerConfig, "test_step_size", 0.0),
        (DataConfig, "lane_search_radius", math.inf),
        (ModelConfig, "dropout", math.nan),
    ],
)
def test_configs_refuse(cls, field: str, value) -> None:
    with pytest.raises(ValueError, match=field):
        cls(**{field: value})


def test_defaults_still_valid() -> None:
    for cls in (DataConfig, ModelConfig, PlannerConfig, TrainConfig, FinetuneConfig):
        cls()
    ModelConfig.small()


@pytest.mark.parametrize(
    "option, value",
    [
        ("learning_rate", "inf"),
        ("learning_rate", "nan"),
        ("scheduler_gamma", "-1"),
        ("scheduler_step", "0"),
        ("grad_clip", "nan"),
        ("batch_size", "0"),
    ],
)
def test_train_pretrain_cli_exit_2(tmp_path: Path, capsys, option: str, value: str) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    log_dir = tmp_path / "logs"
    argv = ["--train_set", str(frames), "--valid_set", str(frames), "--log_dir", str(log_dir),
            f"--{option}", value]  # fmt: skip
    with pytest.raises(SystemExit) as err:
        _script("train_pretrain").main(argv)
    assert err.value.code == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and option in lines[0]
    assert not log_dir.exists()


@pytest.mark.parametrize(
    "option, value",
    [("alpha", "nan"), ("alpha", "inf"), ("lr", "inf"), ("cf_lr", "nan"), ("proportion", "nan")],
)
def test_finetune_cli_exit_2(tmp_path: Path, capsys, option: str, value: str) -> None:
    out = tmp_path / "run"
    argv = ["--pretrained", str(tmp_path / "p.pth"), "--train_set", str(tmp_path), "--users", str(tmp_path),
            "--out", str(out), f"--{option}", value]  # fmt: skip
    with pytest.raises(SystemExit) as err:
        _script("finetune_til").main(argv)
    assert err.value.code == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and option in lines[0]
    assert not out.exists()
