"""`OpenLoopConfig`: the open-loop test settings (open_loop_test.py, `open_loop.run_open_loop`)."""

from __future__ import annotations

from dataclasses import dataclass

from dipp_til.choices import ClassifyBy, CostInit, Structure, StructureLabel
from dipp_til.cli import choice, coerce_choices, option
from dipp_til.config import ConfigBase


@dataclass(frozen=True)
class OpenLoopConfig(ConfigBase):
    """Open-loop test settings (open_loop_test.py); each field's help is its metadata."""

    checkpoints: tuple[str, ...] = option((), ".pth files to evaluate", skip=True)
    test_set: str = option("", "folder of test-split frames", required=True)
    users: str = option("", "user-set folder (python -m dipp_til.data users)")
    out: str = option("testing_log/open_loop", "output folder")
    classify_by: str = choice(
        ClassifyBy,
        ClassifyBy.GT,
        "frame class from the ground-truth future (default, as upstream) or the network plan",
    )
    batch_size: int = option(32, "frames per forward pass")
    device: str = option("cpu", "torch device")
    max_frames: int = option(0, "cap on test frames (0 = all)")
    render: int = option(0, "draw N scenes (a bare --render draws 8)", const=8)
    structure: str = choice(Structure, "", "override the checkpoint's structure", optional=True)
    cost_weights: str = choice(
        CostInit, "", "planner weights for nn_cf instead of the checkpoint's", optional=True
    )
    label: str = option("", "table row label, e.g. 'NN&CF / TIL' (default 'None')")
    structure_label: str = choice(StructureLabel, "", "table structure column", optional=True)
    num_workers: int = option(0, "data-loader worker processes")
    planner_iterations: int = option(
        50, "test-mode Gauss-Newton iterations (upstream 50; fewer for quick runs)"
    )
    planner_compile: bool = option(
        False, "run the planner's per-point kernels through torch.compile (PlannerConfig.compile)"
    )
    eval_users: tuple[int, ...] = option((), "users a model without a user is compared with (default all)")
    cost_terms: tuple[str, ...] = option(
        (), "planner cost terms, comma-separated (default each checkpoint's own; must match it)"
    )
    cost_module: str = option("", "python module(s), comma-separated, registering user terms")

    def __post_init__(self) -> None:
        coerce_choices(self)
        if self.batch_size < 1 or min(self.max_frames, self.render) < 0 or self.planner_iterations < 1:
            raise ValueError("batch_size and planner_iterations must be >= 1; max_frames and render >= 0")
