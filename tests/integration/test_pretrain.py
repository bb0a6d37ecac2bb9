"""train_pretrain.main() on tiny synthetic frames: both stages, outputs, resume, learning, bad input."""

from __future__ import annotations

import csv
import logging
import math
import shutil
from pathlib import Path

import pytest
import torch

import train_pretrain
from dipp_til.config import ModelConfig, TrainConfig
from dipp_til.learning import checkpoint, pretrain
from dipp_til.learning.distributed import DistInfo
from dipp_til.learning.loop import TrainingDivergedError
from dipp_til.planning import MotionPlanner

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def four_frames(tiny_frames, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("four_frames")
    for path in sorted(tiny_frames.glob("*.npz"))[:4]:
        shutil.copy(path, out / path.name)
    return out


def _args(name: str, log_dir: Path, train: Path, valid: Path, *extra: str) -> list[str]:
    return [
        "--name",
        name,
        "--log_dir",
        str(log_dir),
        "--train_set",
        str(train),
        "--valid_set",
        str(valid),
        "--model_config",
        "small",
        "--num_workers",
        "0",
        "--seed",
        "3",
        *extra,
    ]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_one_epoch_per_stage_writes_dipp_outputs(tiny_frames, four_frames, tmp_path, monkeypatch):
    calls = []
    original = MotionPlanner.forward

    def counting_forward(self, *args, **kwargs):
        calls.append(torch.is_grad_enabled())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(MotionPlanner, "forward", counting_forward)
    argv = _args(
        "run",
        tmp_path,
        tiny_frames,
        four_frames,
        "--batch_size",
        "4",
        "--max_steps_per_epoch",
        "1",
        "--pretrain_epochs",
        "1",
        "--train_epochs",
        "2",
        "--use_planning",
    )
    assert train_pretrain.main(argv) == 0
    run = tmp_path / "run"
    rows = _rows(run / "train_log.csv")
    assert list(rows[0]) == list(pretrain.CSV_COLUMNS)
    assert [r["epoch"] for r in rows] == ["1", "2"]
    assert all(math.isfinite(float(v)) for r in rows for v in r.values())
    # stage 1 never calls the planner; stage 2 calls it once in training (grad) and once in validation
    assert calls == [True, False]
    for r in rows:
        ckpt = run / f"model_{r['epoch']}_{float(r['val-planningADE']):.4f}.pth"
        state = checkpoint.load_checkpoint(ckpt, cost_terms=MotionPlanner().term_names)
        assert state["epoch"] == int(r["epoch"]) and state["metrics"]["loss"] == pytest.approx(
            float(r["loss"])
        )
    config = TrainConfig.from_json(run / "config.json")
    assert config.use_planning and config.model.width == 64 and config.batch_size == 4
    assert "epoch 2:" in (run / "train.log").read_text()
    assert not list(run.glob(".*.tmp"))


def test_resume_reproduces_an_uninterrupted_run(tiny_frames, four_frames, tmp_path):
    common = ("--batch_size", "4", "--max_steps_per_epoch", "2", "--pretrain_epochs", "1", "--use_planning")
    assert (
        train_pretrain.main(
            _args("straight", tmp_path, tiny_frames, four_frames, *common, "--train_epochs", "2")
        )
        == 0
    )
    assert (
        train_pretrain.main(
            _args("split", tmp_path, tiny_frames, four_frames, *common, "--train_epochs", "1")
        )
        == 0
    )
    first = next((tmp_path / "split").glob("model_1_*.pth"))
    assert (
        train_pretrain.main(
            _args(
                "split",
                tmp_path,
                tiny_frames,
                four_frames,
                *common,
                "--train_epochs",
                "2",
                "--resume",
                str(first),
            )
        )
        == 0
    )
    straight, split = (
        _rows(tmp_path / "straight" / "train_log.csv"),
        _rows(tmp_path / "split" / "train_log.csv"),
    )
    assert [r["epoch"] for r in split] == ["1", "2"]
    for a, b in zip(straight, split):
        for key in ("loss", "val-loss", "val-planningADE", "train-predictionADE"):
            assert float(b[key]) == pytest.approx(float(a[key]), rel=1e-5, abs=1e-6), key


def _four_frame_config(name: str, log_dir: Path, frames: Path, **overrides) -> TrainConfig:
    """Small network, batch 4, training and validating on the same four frames."""
    base = dict(seed=3, num_workers=0, batch_size=4, model=ModelConfig.small())
    return TrainConfig(
        name=name, log_dir=str(log_dir), train_set=str(frames), valid_set=str(frames), **{**base, **overrides}
    )


def test_validation_plan_error_decreases_on_a_repeated_set(four_frames, tmp_path):
    config = _four_frame_config(
        "learn",
        tmp_path,
        four_frames,
        learning_rate=3e-4,
        pretrain_epochs=3,
        train_epochs=5,
        use_planning=True,
        scheduler_step=100,
        model=ModelConfig.small().replace(dropout=0.0),
    )
    trainer = pretrain.Pretrainer(config, DistInfo())
    # Untrained, the plan is near zero controls: about constant velocity, already a fair guess here;
    # Adam's first step overshoots (epoch 1), then the plan error falls below both.
    initial = trainer.run_epoch(0, train=False)["planningADE"]
    ade = [row["val-planningADE"] for row in trainer.fit()["history"]]
    assert ade[2] < 0.5 * ade[0], (initial, ade)  # the network's own plan improves (stage 1)
    assert ade[-1] < 0.5 * ade[0], (initial, ade)  # and so does the planner's plan (stage 2)
    assert min(ade) < 0.9 * initial, (initial, ade)


def test_repeated_nan_losses_abort_with_clear_error(four_frames, tmp_path, monkeypatch):
    def nan_loss(out, batch, traj=None):
        return out.plans.sum() * float("nan"), torch.zeros(out.plans.shape[0], dtype=torch.long)

    monkeypatch.setattr(pretrain.losses, "mfma_loss", nan_loss)
    argv = _args("nan", tmp_path, four_frames, four_frames, "--batch_size", "1", "--max_bad_steps", "3")
    with pytest.raises(TrainingDivergedError, match="3 consecutive bad steps"):
        train_pretrain.main(argv)
    assert not list((tmp_path / "nan").glob("*.pth"))


def test_repeated_solver_failures_are_skipped_then_abort(four_frames, tmp_path, monkeypatch):
    def failing_solve(self, *args, **kwargs):
        raise torch.linalg.LinAlgError("singular system")

    monkeypatch.setattr(MotionPlanner, "forward", failing_solve)
    argv = _args(
        "solver",
        tmp_path,
        four_frames,
        four_frames,
        "--batch_size",
        "1",
        "--max_bad_steps",
        "2",
        "--use_planning",
        "--pretrain_epochs",
        "0",
    )
    with pytest.raises(TrainingDivergedError, match="2 consecutive bad steps.*forward failed"):
        train_pretrain.main(argv)


@pytest.mark.parametrize(
    "bad",
    [
        ("--train_set", "/nonexistent/frames"),
        ("--batch_size", "0"),
        ("--model_config", "huge"),
        ("--resume", "/nonexistent/model.pth"),
    ],
)
def test_bad_cli_values_exit_2_and_write_nothing(four_frames, tmp_path, bad):
    argv = _args("bad", tmp_path, four_frames, four_frames)
    i = argv.index(bad[0]) if bad[0] in argv else len(argv)
    argv[i : i + 2] = list(bad)
    with pytest.raises(SystemExit) as exc:
        train_pretrain.main(argv)
    assert exc.value.code == 2
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("progress", [True, False])
def test_progress_false_turns_the_epoch_bars_off(four_frames, tmp_path, capsys, caplog, progress):
    config = _four_frame_config(
        "bars", tmp_path, four_frames, pretrain_epochs=1, train_epochs=1, learning_rate=2e-5
    )
    with caplog.at_level(logging.INFO, logger="dipp_til.learning.pretrain"):
        result = pretrain.pretrain(config, progress=progress)
    err = capsys.readouterr().err
    assert len(result["history"]) == 1  # the epoch ran and was logged either way
    assert "lr=2e-05," in caplog.text  # three significant digits: small rates are not printed as 0.0000
    assert ("epoch 1 train" in err) == progress, err[-500:]
