"""DIPP pretraining: two stages, validation, CSV/log/config outputs, checkpoints, resume, DDP.

A configuration of the shared training step (`loop.StepRunner`): a freshly seeded network, all of it
trained (one Adam group, StepLR per epoch), batches from a per-(seed, epoch, rank) `DistributedSampler`,
and the loss below (`forward_losses`).
Stage 1 (epochs < pretrain_epochs, or always without --use_planning): MFMA loss only.
Stage 2 (--use_planning): the Theseus planner (train settings) starts from the GT-best mode's
controls and predictions; loss = MFMA + plan imitation + 1e-3·plan cost.
Validation (no_grad) chooses the mode by score (README deviations) and runs the planner in stage 2.
Outputs under `{log_dir}/{name}/`: train_log.csv, train.log, config.json, model_{epoch}_{valADE:.4f}.pth.
Data order and dropout depend only on (seed, epoch, rank), so `resume` reproduces an uninterrupted run.
"""

from __future__ import annotations

import csv
import logging
from functools import partial
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from dipp_til.atomic import atomic_file
from dipp_til.config import TrainConfig
from dipp_til.data.dataset import FrameDataset, FrameLoader
from dipp_til.learning import losses
from dipp_til.learning.checkpoint import (
    build_state,
    load_checkpoint,
    load_weights,
    restore_rng_state,
    save_checkpoint,
    saved_model_config,
)
from dipp_til.learning.distributed import (
    DistInfo,
    make_sampler,
    reduce_sums,
    setup_distributed,
    teardown_distributed,
    wrap_model,
)
from dipp_til.learning.loop import RunningMeans, derive_seed, make_trainables, seed_everything, solve_or_none
from dipp_til.model import DIPPPredictor
from dipp_til.planning.plan_head import PlanHead, make_plan_head
from dipp_til.types import ScenarioBatch

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "epoch",
    "loss",
    "lr",
    "val-loss",
    "train-planningADE",
    "train-planningFDE",
    "train-predictionADE",
    "train-predictionFDE",
    "val-planningADE",
    "val-planningFDE",
    "val-predictionADE",
    "val-predictionFDE",
)
_METRICS = ("loss", "planningADE", "planningFDE", "predictionADE", "predictionFDE")


def forward_losses(
    model: torch.nn.Module,
    head: PlanHead,
    batch: ScenarioBatch,
    train: bool,
    plan_cost_weight: float = 1e-3,
    plan_loss: bool = False,
) -> tuple[torch.Tensor, dict[str, float]]:
    """One forward pass: (loss, metrics). The plan head starts from the GT-best mode in training, the
    score-best mode in validation, with the network's cost weights. plan_loss (stage 2): add the plan's
    imitation loss and plan cost; otherwise (stage 1) the loss is MFMA alone."""
    out = model(batch.ego, batch.neighbors, batch.map_lanes, batch.map_crosswalks)
    traj = losses.rollout_plans(out.plans, batch.current_state)
    loss, best = losses.mfma_loss(out, batch, traj)
    mode = best if train else losses.score_mode(out)
    controls, predictions = losses.select_mode(out, mode)
    gt = batch.ground_truth
    result = head(controls, predictions, batch.ref_line, batch.current_state, out.cost_weights)
    plan = result.trajectory
    if plan_loss:
        loss = (
            loss
            + losses.imitation_loss(plan, gt[:, 0])
            + plan_cost_weight * losses.plan_cost_term(result.cost, result.objective_dim)
        )
    else:
        # Zero-weight use of the cost head keeps every parameter in the graph (DDP needs all grads).
        loss = loss + 0.0 * out.cost_weights.sum()
    p_ade, p_fde = losses.planner_ade_fde(plan.detach(), gt[:, 0])
    n_ade, n_fde = losses.predictor_ade_fde(predictions.detach(), gt[:, 1:])
    metrics = {
        "loss": float(loss.detach()),
        "planningADE": float(p_ade),
        "planningFDE": float(p_fde),
        "predictionADE": float(n_ade),
        "predictionFDE": float(n_fde),
    }
    return loss, metrics


class NoUsableFramesError(RuntimeError):
    """A split gave no usable batch (every frame skipped as bad, or every solve failed)."""


class Pretrainer:
    """State of one pretraining run (model, planner, optimiser, scheduler, loaders, outputs)."""

    def __init__(self, config: TrainConfig, info: DistInfo, progress: bool = True) -> None:
        self.config, self.info = config, info
        self.progress = progress and info.is_main  # tqdm bars (rank 0 only)
        self.run_dir = Path(config.log_dir) / config.name
        seed_everything(config.seed)
        # Stage 1 plans with the network alone, stage 2 (--use_planning) with the planner in the loop.
        structures = ("nn", "nn_cf") if config.use_planning else ("nn",)
        self.heads = {s: make_plan_head(s, config.planner, "train", info.device) for s in structures}
        self.term_names = list(self.heads["nn"].term_names)
        self.net = DIPPPredictor(config.model, self.term_names).to(info.device)
        self.model = wrap_model(self.net, info)
        self.train = make_trainables(
            self.net.parameters(),
            config.learning_rate,
            config.grad_clip,
            config.max_bad_steps,
            config.scheduler_step,
            config.scheduler_gamma,
        )
        self.train_loader = self._loader(config.train_set, shuffle=True)
        self.valid_loader = self._loader(config.valid_set, shuffle=False)
        self.start_epoch = 0
        self.history: list[dict[str, float]] = []
        self.last_checkpoint: Path | None = None

    def _loader(self, folder: str, shuffle: bool) -> FrameLoader:
        """Frames of `folder`; a bad frame (unreadable, NaN / inf, ...) is skipped, counted and named."""
        dataset = FrameDataset(folder, skip_bad=True)
        if len(dataset) == 0:
            raise FileNotFoundError(f"no frame .npz files in {folder}")
        sampler = make_sampler(dataset, self.info, self.config.seed, shuffle)
        return FrameLoader(
            dataset, batch_size=self.config.batch_size, sampler=sampler, num_workers=self.config.num_workers
        )

    def resume(self, path: str | Path) -> None:
        """Continue from a checkpoint written by this trainer (weights, optimiser, scheduler, epoch)."""
        state = load_checkpoint(path, cost_terms=self.term_names, map_location=self.info.device)
        load_weights(self.net, state["model"], path)
        self.train.optimizer.load_state_dict(state["optimizer"])
        self.train.scheduler.load_state_dict(state["scheduler"])
        self.train.runner.load_state_dict(state.get("optim_step", {}))
        restore_rng_state(state["rng"])
        self.start_epoch = int(state["epoch"])
        rows = _read_csv(self.run_dir / "train_log.csv")
        self.history = [row for row in rows if row["epoch"] <= self.start_epoch]
        log.info("resumed from %s at epoch %d", path, self.start_epoch)

    def run_epoch(self, epoch: int, train: bool) -> dict[str, float]:
        """Train (or validate) for one epoch; returns metric means over all ranks."""
        planning = self.config.use_planning and epoch >= self.config.pretrain_epochs
        head = self.heads["nn_cf" if planning else "nn"]
        loader = self.train_loader if train else self.valid_loader
        loader.sampler.set_epoch(epoch)
        torch.manual_seed(derive_seed(self.config.seed, epoch, self.info.rank, int(train)))
        self.model.train(train)
        means = RunningMeans()
        limit = self.config.max_steps_per_epoch if train else 0
        desc = f"epoch {epoch + 1} {'train' if train else 'valid'}{' +planner' if planning else ''}"
        model, cost_weight = (self.model if train else self.net), self.config.plan_cost_weight
        for i, batch in enumerate(tqdm(loader, desc=desc, disable=not self.progress, leave=False)):
            if limit and i >= limit:
                break
            batch = batch.to(self.info.device)
            forward = partial(forward_losses, model, head, batch, train, cost_weight, plan_loss=planning)
            if train:  # one guarded step (skips counted toward the abort limit)
                result = self.train.runner(forward)
                metrics = result.output if result.ok else None
            else:  # validation: a failed solve leaves the batch out of the means
                with torch.no_grad():
                    metrics = solve_or_none(forward)[1]
            if metrics is not None:
                means.add(metrics, weight=len(batch))
        return reduce_sums(means.sums, means.counts, self.info)

    def fit(self) -> dict[str, Any]:
        """Run epochs start_epoch … train_epochs − 1; returns run folder, last checkpoint and history."""
        for epoch in range(self.start_epoch, self.config.train_epochs):
            lr = self.train.optimizer.param_groups[0]["lr"]
            train = self.run_epoch(epoch, train=True)
            valid = self.run_epoch(epoch, train=False)
            if not valid:  # never a checkpoint named after a NaN validation ADE
                raise NoUsableFramesError(
                    f"epoch {epoch + 1}: no validation batch gave metrics ({self.config.valid_set}: "
                    f"{len(self.valid_loader.skipped)} of {len(self.valid_loader.dataset)} frames unusable)"
                )
            self.train.scheduler.step()
            row = {
                "epoch": epoch + 1,
                "loss": train.get("loss", float("nan")),
                "lr": lr,
                "val-loss": valid.get("loss", float("nan")),
            }
            row.update({f"train-{k}": train.get(k, float("nan")) for k in _METRICS[1:]})
            row.update({f"val-{k}": valid.get(k, float("nan")) for k in _METRICS[1:]})
            self.history.append(row)
            log.info(
                "epoch %d: %s (skipped steps so far: %d)",
                epoch + 1,
                ", ".join(f"{k}={v:{'.3g' if k == 'lr' else '.4f'}}" for k, v in row.items() if k != "epoch"),
                self.train.runner.skipped,
            )
            if self.info.is_main:
                self._write_outputs(epoch, row)
        return {
            "net": self.net,  # the trained network (this rank's copy under torchrun)
            "run_dir": self.run_dir,
            "last_checkpoint": self.last_checkpoint,
            "history": self.history,
            "skipped_steps": self.train.runner.skipped,
            "skipped_frames": {
                "train": dict(self.train_loader.skipped),
                "valid": dict(self.valid_loader.skipped),
            },
            "is_main": self.info.is_main,
        }

    def _write_outputs(self, epoch: int, row: dict[str, float]) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        _write_csv(self.run_dir / "train_log.csv", self.history)
        state = build_state(
            self.net,
            self.train.optimizer,
            self.train.scheduler,
            self.config.to_dict(),
            epoch=epoch + 1,
            step=self.train.runner.steps,
            metrics=row,
            cost_terms=self.term_names,
            cost_module=self.config.planner.cost_module,
            optim_step=self.train.runner.state_dict(),
            model_config=self.config.model.to_dict(),
        )
        name = f"model_{epoch + 1}_{row['val-planningADE']:.4f}.pth"
        self.last_checkpoint = save_checkpoint(self.run_dir / name, state)


def _write_csv(path: Path, rows: list[dict[str, float]]) -> None:
    with atomic_file(path, "w") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)


def _read_csv(path: Path) -> list[dict[str, float]]:
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return [{k: (int(v) if k == "epoch" else float(v)) for k, v in r.items()} for r in csv.DictReader(fh)]


def _attach_log_file(run_dir: Path) -> logging.Handler:
    handler = logging.FileHandler(run_dir / "train.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("dipp_til")
    root.addHandler(handler)
    if root.getEffectiveLevel() > logging.INFO:
        root.setLevel(logging.INFO)
    return handler


def pretrain(config: TrainConfig, resume: str | Path | None = None, progress: bool = True) -> dict[str, Any]:
    """Run DIPP pretraining (single process, or one DDP rank under torchrun). See module docstring.
    `progress=False` turns the per-epoch tqdm bars off (the epoch log lines stay)."""
    info = setup_distributed(config.device)
    handler = None
    try:
        if resume is not None:
            saved = saved_model_config(load_checkpoint(resume), resume)
            if saved != config.model:
                log.info("resume: using the checkpoint's model config %s", saved)
                config = config.replace(model=saved)
        trainer = Pretrainer(config, info, progress)
        if info.is_main:
            trainer.run_dir.mkdir(parents=True, exist_ok=True)
            handler = _attach_log_file(trainer.run_dir)
            config.to_json(trainer.run_dir / "config.json")
            log.info("pretraining %s on %s (world size %d)", config.name, info.device, info.world_size)
        if resume is not None:
            trainer.resume(resume)
        return trainer.fit()
    finally:
        if handler is not None:
            logging.getLogger("dipp_til").removeHandler(handler)
            handler.close()
        teardown_distributed()
