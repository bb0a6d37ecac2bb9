"""PP-TIL fine-tuning (paper Algorithm 1, README "Fine-tuning").

    initialise the network (and per-class cost weights) from the pretrained checkpoint
    for step in 1..S:
        for class k in (straight, turn):
            batch = ⌊N·P⌋ expert frames of class k  +  N − ⌊N·P⌋ frames of user u's class-k set
            plan  = score-argmax mode's controls → (nn) bicycle rollout | (nn_cf) Theseus planner with w_k
            loss  = L_IL | L_IRL | L_TIL on the mixed batch; one guarded step (`loop.StepRunner`)
        learning rates × γ every `lr_step` steps

A configuration of the shared training step: initialised from the pretrained checkpoint, only the parts
named by `--update` trained (none | nn | cf | nn_cf; one Adam group each), batches from the
`MixedBatchSampler`, the loss above. Solver failures and non-finite losses are skipped and counted
toward `max_bad_steps` whatever `--update` (also `none`). The planner uses its training settings
(2 GN iterations, step 0.4). Outputs per (user, repeat): a checkpoint and a CSV log.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from dipp_til.config import FinetuneConfig
from dipp_til.learning import finetune_resume as resume
from dipp_til.learning.cost_weights import ClassCostWeights
from dipp_til.learning.finetune_data import (
    MixedBatchSampler,
    UserClassData,
    expert_classes,
    load_user,
    mixed_batch,
)
from dipp_til.learning.finetune_model import (
    Pretrained,
    final_plan,
    load_pretrained,
    make_cost_weights,
    save_finetuned,
)
from dipp_til.learning.loop import Trainables, derive_seed, make_trainables, seed_everything
from dipp_til.learning.losses import planner_ade_fde
from dipp_til.learning.til import combine, il_loss, irl_loss
from dipp_til.planning.costs import make_terms, preset_weights
from dipp_til.planning.kinematics import rollout_to_states
from dipp_til.planning.plan_head import PlanHead, make_plan_head
from dipp_til.style.classify import STYLE_CLASSES
from dipp_til.style.error import style_error
from dipp_til.style.features import trajectory_features
from dipp_til.types import FrameClass, ScenarioBatch

log = logging.getLogger(__name__)
LOG_COLUMNS = (
    "step",
    "class",
    "lr",
    "cf_lr",
    "ok",
    "loss",
    "l_il",
    "l_irl",
    "style_error_user",
    "style_error_batch",
    "plan_ade_expert",
    "plan_ade_user",
)


def set_trainable(cfg: FinetuneConfig, model: torch.nn.Module, cf: ClassCostWeights) -> Trainables:
    """Freeze everything but the parts in `cfg.update`; Adam with one group per part (none for 'none')."""
    train_nn = cfg.update in ("nn", "nn_cf")
    train_cf = cfg.update in ("cf", "nn_cf")
    model.requires_grad_(train_nn)
    model.train(train_nn)
    cf.requires_grad_(train_cf)
    groups = []
    if train_nn:
        groups.append({"params": [p for p in model.parameters()], "lr": cfg.lr, "name": "nn"})
    if train_cf:
        groups.append({"params": list(cf.parameters()), "lr": cfg.cf_lr, "name": "cf"})
    return make_trainables(groups, cfg.lr, cfg.grad_clip, cfg.max_bad_steps, cfg.lr_step, cfg.lr_gamma)


class FineTuner:
    """Algorithm 1 for one user and one repeat (see the module docstring)."""

    def __init__(
        self,
        cfg: FinetuneConfig,
        model: torch.nn.Module,
        cf: ClassCostWeights,
        head: PlanHead,
        user: dict[FrameClass, UserClassData],
        expert_files: list[Path],
        expert_cls: np.ndarray,
        seed: int,
    ) -> None:
        self.cfg, self.model, self.cf, self.head, self.user = cfg, model, cf, head, user
        self.device = torch.device(cfg.device)
        self.expert_files = expert_files
        index = {c: np.flatnonzero(expert_cls == int(c)) for c in STYLE_CLASSES}
        sizes = {c: len(user[c].batch) for c in STYLE_CLASSES}
        self.sampler = MixedBatchSampler(index, sizes, cfg.batch_size, cfg.proportion, seed)
        self.train = set_trainable(cfg, model, cf)

    def forward(
        self, batch: ScenarioBatch, frame_class: FrameClass
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The step's forward (`loop.StepRunner`): (loss, `losses` parts)."""
        parts = self.losses(batch, frame_class)
        return parts["loss"], parts

    def losses(self, batch: ScenarioBatch, frame_class: FrameClass) -> dict[str, torch.Tensor]:
        """Forward the mixed batch → {loss, l_il, l_irl, features (B, 7), traj (B, T, 4)}."""
        out, plan = final_plan(self.model, batch, self.head, self.cf(frame_class))
        traj = plan.trajectory
        feats = trajectory_features(
            rollout_to_states(traj), batch.ref_line, batch.ground_truth[:, 1:], batch.current_state
        )
        l_irl = irl_loss(feats, self.user[frame_class].expectation.to(feats), self.cfg.irl_loss)
        l_il = None
        if self.cfg.method in ("il", "til"):
            l_il = il_loss(out, batch, plan, self.cfg.plan_cost_weight)
        return {
            "loss": combine(self.cfg.method, l_il, l_irl, self.cfg.alpha),
            "l_il": l_il,
            "l_irl": l_irl,
            "features": feats,
            "traj": traj,
        }

    def class_step(self, frame_class: FrameClass) -> dict[str, float]:
        """One per-class guarded step on a fresh mixed batch; returns the logged scalars (ok 0: skipped)."""
        e_rows, u_rows = self.sampler.sample(frame_class)
        batch = mixed_batch(self.expert_files, e_rows, self.user[frame_class], u_rows).to(self.device)
        result = self.train.runner(partial(self.forward, batch, frame_class))
        if result.output is None:  # the planner's solve failed
            return {"ok": 0.0}
        return {"ok": float(result.ok), **self._metrics(result.output, batch, len(e_rows), frame_class)}

    def _metrics(
        self, parts: dict[str, torch.Tensor], batch: ScenarioBatch, n_expert: int, frame_class: FrameClass
    ) -> dict[str, float]:
        feats, traj = parts["features"].detach(), parts["traj"].detach()
        expect = self.user[frame_class].expectation.to(feats)
        gt = batch.ground_truth[:, 0]
        nan = float("nan")
        has_user = len(feats) > n_expert
        e, u = slice(0, n_expert), slice(n_expert, None)
        return {
            "loss": float(parts["loss"].detach()),
            "l_irl": float(parts["l_irl"].detach()),
            "l_il": float(parts["l_il"].detach()) if parts["l_il"] is not None else nan,
            "style_error_batch": float(style_error(feats, expect)),
            "style_error_user": float(style_error(feats[u], expect)) if has_user else nan,
            "plan_ade_expert": float(planner_ade_fde(traj[e], gt[e])[0]) if n_expert else nan,
            "plan_ade_user": float(planner_ade_fde(traj[u], gt[u])[0]) if has_user else nan,
        }

    def run(
        self,
        log_path: Path | None = None,
        progress: bool = True,
        progress_path: Path | None = None,
        on_step: Callable[[int, list[dict[str, float]]], None] | None = None,
    ) -> list[dict[str, float]]:
        """All S steps; returns the log rows (one per step and class), also written to `log_path`.

        progress_path: resume from / save progress to this file (`finetune_resume`); on_step(step, rows):
        called at the end of every outer step (after the scheduler step), e.g. to save a snapshot.
        """
        rows: list[dict[str, float]] = []
        first = 1
        got = resume.load_progress(progress_path, self) if progress_path else None
        if got is not None:
            first, rows = got[0] + 1, got[1]
        writer = None
        fh = open(log_path, "w", newline="") if log_path else None
        try:
            if fh:
                writer = csv.DictWriter(fh, fieldnames=LOG_COLUMNS, extrasaction="ignore")
                writer.writeheader()
                writer.writerows(rows)
            for step in tqdm(range(first, self.cfg.steps + 1), desc="fine-tune", disable=not progress):
                lrs = self.learning_rates()
                for c in STYLE_CLASSES:
                    row = {"step": step, "class": c.name.lower(), **lrs, **self.class_step(c)}
                    rows.append(row)
                    if writer:
                        writer.writerow(row)
                if self.train.scheduler is not None:
                    self.train.scheduler.step()
                if fh:
                    fh.flush()
                if on_step is not None:
                    on_step(step, rows)
                if progress_path and step % resume.RESUME_EVERY == 0 and step < self.cfg.steps:
                    resume.save_progress(progress_path, self, step, rows)
        finally:
            if fh:
                fh.close()
        return rows

    def learning_rates(self) -> dict[str, float]:
        lrs = {"lr": 0.0, "cf_lr": 0.0}
        if self.train.optimizer is not None:
            for g in self.train.optimizer.param_groups:
                lrs["lr" if g["name"] == "nn" else "cf_lr"] = g["lr"]
        return lrs


@dataclass
class FinetuneInputs:
    """Everything read before a run starts (so that bad inputs fail before anything is written)."""

    pretrained: Pretrained
    users: dict[int, dict[FrameClass, UserClassData]]


def load_inputs(cfg: FinetuneConfig) -> FinetuneInputs:
    """Load the pretrained network and the requested users' sets (FileNotFoundError / CheckpointError);
    a `cost_weights` preset some term does not declare raises ValueError naming the term."""
    users = {u: load_user(cfg.users, u) for u in cfg.user_ids()}
    pretrained = load_pretrained(cfg)
    if cfg.cost_weights != "pretrained":
        preset_weights(make_terms(cfg.planner.cost_terms), cfg.cost_weights)
    return FinetuneInputs(pretrained, users)


def snapshot_path(out: Path, name: str, step: int) -> Path:
    """Where `cfg.snapshot_steps` puts (user, repeat) `name`'s checkpoint after `step` steps."""
    return Path(out) / f"step{step}" / f"{name}.pth"


def snapshot_config(cfg: FinetuneConfig, step: int) -> FinetuneConfig:
    """The config a snapshot after `step` steps is saved with: that of a run with `steps = step`."""
    return cfg.replace(steps=step, snapshot_steps=())


def _run_finished(cfg: FinetuneConfig, out: Path, name: str, u: int, r: int) -> bool:
    """The final checkpoint and every snapshot of (u, r) are there, from these settings and inputs."""
    snaps = [(snapshot_path(out, name, n), snapshot_config(cfg, n)) for n in cfg.snapshot_steps]
    return all(resume.finished(p, c, u, r) for p, c in [(out / f"{name}.pth", cfg), *snaps])


def _drop_progress_past_missing_snapshot(cfg: FinetuneConfig, out: Path, name: str, u: int, r: int) -> None:
    """A progress checkpoint beyond a snapshot that is not on disk cannot give that snapshot: start over."""
    path = resume.progress_path(out, name)
    if not path.is_file() or not cfg.snapshot_steps:
        return
    from dipp_til.learning.checkpoint import CheckpointError, load_checkpoint

    try:
        step = int(load_checkpoint(path).get("step", 0))
    except CheckpointError:
        return
    missing = [n for n in cfg.snapshot_steps if n <= step and not resume.finished(
        snapshot_path(out, name, n), snapshot_config(cfg, n), u, r)]  # fmt: skip
    if missing:
        log.info("%s: snapshots %s missing before the saved step %d; starting over", name, missing, step)
        path.unlink()


def _fine_tune_one(
    cfg: FinetuneConfig, inputs: FinetuneInputs, u: int, r: int, experts: tuple, progress: bool
) -> Path:
    """Algorithm 1 for user u, repeat r; writes the final checkpoint (and `cfg.snapshot_steps`' ones)."""
    out, name, user = Path(cfg.out), f"user{u}_rep{r}", inputs.users[u]
    _drop_progress_past_missing_snapshot(cfg, out, name, u, r)
    seed = derive_seed(cfg.seed, u, r)
    seed_everything(seed)
    model = inputs.pretrained.build_model().to(cfg.device)
    head = make_plan_head(cfg.structure, cfg.planner, "train", cfg.device)
    cf = make_cost_weights(cfg, model, head).to(cfg.device)
    tuner = FineTuner(cfg, model, cf, head, user, *experts, seed)

    def save(path: Path, c: FinetuneConfig, rows: list[dict[str, float]]) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        saved = save_finetuned(path, c, inputs.pretrained, model, cf, user, u, r, seed, rows, tuner.train)
        resume.mark_finished(saved, c, u)
        return saved

    def snapshot(step: int, rows: list[dict[str, float]]) -> None:
        if step in cfg.snapshot_steps:
            save(snapshot_path(out, name, step), snapshot_config(cfg, step), rows)

    log.info("fine-tuning %s (%s / %s / %s)", name, cfg.structure, cfg.update, cfg.method)
    rows = tuner.run(out / f"{name}_log.csv", progress, resume.progress_path(out, name), snapshot)
    final = save(out / f"{name}.pth", cfg, rows)
    resume.progress_path(out, name).unlink(missing_ok=True)
    return final


def run_finetuning(
    cfg: FinetuneConfig, progress: bool = True, inputs: FinetuneInputs | None = None
) -> list[Path]:
    """Fine-tune every requested user × repeat; returns the final checkpoint paths written under `cfg.out`
    (snapshots, `cfg.snapshot_steps`, at `snapshot_path`)."""
    inputs = inputs if inputs is not None else load_inputs(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg.to_json(out / "config.json")
    experts = expert_classes(cfg.train_set, cache_dir=out, progress=progress)
    written = []
    for u in inputs.users:
        for r in range(cfg.repeats):
            name = f"user{u}_rep{r}"
            if _run_finished(cfg, out, name, u, r):
                log.info("%s: reusing %s (same settings)", name, out / f"{name}.pth")
                written.append(out / f"{name}.pth")
            else:
                written.append(_fine_tune_one(cfg, inputs, u, r, experts, progress))
    return written
