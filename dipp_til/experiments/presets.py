"""Sizes of the reproduction study (`python -m dipp_til.experiments reproduce`): quick / default / full."""

from __future__ import annotations

from dataclasses import dataclass

from dipp_til.choices import StructureLabel
from dipp_til.config import ConfigBase
from dipp_til.evaluation.tables import PAPER_ROWS
from dipp_til.experiments.grid import ALPHAS, PROPORTIONS, STEP_CURVES, STEP_GRID

# The table rows the findings need.
FINDING_ROWS = (
    "NN: None",
    "NN: NN / IL",
    "NN: NN / TIL",
    "NN&CF: None",
    "NN&CF: CF / Human",
    "NN&CF: NN&CF / IL (DIPP)",
    "NN&CF: NN&CF / TIL",
)
STRUCTURES = tuple(StructureLabel)


@dataclass(frozen=True)
class Preset(ConfigBase):
    """Data sizes, pretraining (early stopping), users, fine-tuning / evaluation sizes and the grids.

    lr / cf_lr are the paper's (1e-5 / 1e-3). The test split is evaluated on its first `test_frames`
    frames (file order; stationary frames are left out by the evaluation)."""

    name: str = "default"
    scenarios: int = 1400  # synthetic scenarios for train + test (14 frames each at 20 s)
    test_fraction: float = 0.5  # share of scenario files in the test split (users + out of domain)
    valid_scenarios: int = 60  # separate synthetic scenarios (seed + 1) for early stopping
    scenarios_per_file: int = 10
    seed: int = 7
    workers: int = 2
    model_config: str = "small"  # small | default (DIPP's 7.7 M parameters)
    pretrain_batch: int = 32
    pretrain_lr: float = 1e-3
    max_epochs: int = 30
    patience: int = 4  # epochs without a better validation plan ADE before stopping (= one lr step)
    steps_per_epoch: int = 0  # optimiser steps per pretraining epoch (0 = all)
    dataset_size: int = 10000  # test frames sampled for k-means
    frames_per_user: int = 64
    num_users: int = 3
    repeats: int = 2
    steps: int = 100  # S
    batch_size: int = 64  # N
    lr: float = 1e-5
    cf_lr: float = 1e-3
    test_frames: int = 4000  # first test frames evaluated out of domain (0 = all)
    planner_iterations: int = 50  # test-mode GN iterations (the paper's)
    eval_batch_size: int = 32
    rows: tuple[str, ...] = FINDING_ROWS
    ablation_structures: tuple[str, ...] = ("NN",)
    alphas: tuple[float, ...] = (1.0, 100.0)
    proportions: tuple[float, ...] = (0.0, 0.5, 1.0)
    curves: tuple[str, ...] = ("NN / IL", "(NN)/NN")
    # 0 / 100 are the table's None / S rows; the 100-step table runs save the 25 / 50 / 75-step snapshots
    step_grid: tuple[int, ...] = (0, 25, 50, 75, 100)
    jobs: int = 2  # cells in parallel worker processes, one torch thread each (benchmarks/bench_jobs.py)
    replicates: int = 1000  # bootstrap replicates
    min_test_frames: int = 3000  # the study stops when the test split is smaller
    min_class_frames: int = 2000  # … or when k-means sees fewer frames of a class

    def __post_init__(self) -> None:
        if self.model_config not in ("small", "default"):
            raise ValueError("model_config must be small or default")
        if min(self.scenarios, self.valid_scenarios, self.num_users, self.repeats, self.replicates) < 1:
            raise ValueError("scenarios, valid_scenarios, num_users, repeats and replicates must be >= 1")
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError("test_fraction must be in (0, 1)")
        if self.max_epochs < 1 or self.patience < 1:
            raise ValueError("max_epochs and patience must be >= 1")
        if self.planner_iterations < 1 or self.jobs < 1:
            raise ValueError("planner_iterations and jobs must be >= 1")
        if not set(self.ablation_structures) <= set(STRUCTURES):
            raise ValueError(f"ablation_structures must be in {STRUCTURES}")


DEFAULT = Preset()
FULL = DEFAULT.replace(
    name="full",
    rows=tuple(f"{r.structure}: {r.label}" for r in PAPER_ROWS),
    ablation_structures=STRUCTURES,
    alphas=ALPHAS,
    proportions=PROPORTIONS,
    curves=(*STEP_CURVES, "NN / IL"),
    step_grid=STEP_GRID,
)
QUICK = DEFAULT.replace(
    name="quick",
    scenarios=12,
    test_fraction=0.5,
    valid_scenarios=2,
    scenarios_per_file=2,
    workers=1,
    max_epochs=2,
    patience=1,
    steps_per_epoch=2,
    pretrain_batch=8,
    dataset_size=1000,
    frames_per_user=6,
    num_users=1,
    repeats=2,
    steps=2,
    batch_size=4,
    test_frames=12,
    planner_iterations=2,
    eval_batch_size=16,
    curves=("NN / IL", "(NN)/NN"),
    step_grid=(0, 2, 4),  # 0, 2: the table's cells; the 4-step runs also give the table's 2-step models
    jobs=1,
    replicates=100,
    min_test_frames=1,
    min_class_frames=1,
)
PRESETS = {"quick": QUICK, "default": DEFAULT, "full": FULL}
