"""Frozen configuration dataclasses with validation and JSON round trip.

Every run folder and checkpoint stores the configs it was made with (`to_dict`). Defaults are
the upstream values (DIPP / PP-TIL); `ModelConfig.small()` is the documented small network used
by tests and `make demo` on CPU. Choice fields hold `dipp_til.choices` members (saved as their
strings); each field's help text is its metadata, from which `dipp_til.cli` builds the command lines.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from dipp_til import types
from dipp_til.choices import CostInit, IrlLoss, Jacobians, Method, Solver, Structure, Update
from dipp_til.cli import choice, coerce_choices, option
from dipp_til.config_base import ConfigBase, check_finite, in_unit, positive


@dataclass(frozen=True)
class DataConfig(ConfigBase):
    """Frame extraction constants (docs/FRAME_FORMAT.md). Distances in m, angles in degrees where noted."""

    hist_len: int = types.HIST_LEN  # steps, current step included
    future_len: int = types.FUTURE_LEN  # steps (5 s at 10 Hz)
    stride: int = 10  # steps between frames
    first_step: int = 20  # first current step t
    num_neighbors: int = types.NUM_NEIGHBORS
    num_lanes: int = types.NUM_LANES
    num_crosswalks: int = types.NUM_CROSSWALKS
    num_map_points: int = types.NUM_MAP_POINTS
    ref_line_len: int = types.REF_LINE_LEN  # rows at types.REF_LINE_SPACING
    lane_search_radius: float = 3.5  # m, grows by this much per retry
    lane_search_heading: float = 10.0  # degrees, grows by this much per retry
    pedestrian_search_radius: float = 5.0  # m
    dfs_min_points: int = 200  # DFS stops once more than this many points are accumulated
    max_lane_points: int = 300  # points concatenated per lane sequence before resampling
    crosswalk_fan_length: float = 50.0  # m
    lane_search_max_tries: int = 20  # threshold growth steps before "no lane" (upstream: unbounded)
    stop_point_radius: float = 1.0  # m, lane point flagged as a signal's stop point
    red_light_radius: float = 0.2  # m, ref-line row marked red-light stop (info 0)
    route_heading: float = 10.0  # degrees, max heading difference of a route map waypoint
    auto_ego_min_path: float = 5.0  # m, ego="auto": SDC paths shorter than this count as parked

    def __post_init__(self) -> None:
        check_finite(self)
        for name in (
            "hist_len",
            "future_len",
            "stride",
            "num_neighbors",
            "num_lanes",
            "ref_line_len",
            "lane_search_max_tries",
        ):
            positive(name, getattr(self, name))
        if self.first_step < self.hist_len - 1:
            raise ValueError("first_step must leave a full history (first_step >= hist_len - 1)")


_LEGACY_MODEL_FIELDS = ("cost_scale", "cost_constants")
# The nine DIPP planner cost terms in README: cost terms order (registered in `dipp_til.planning.costs`).
DEFAULT_COST_TERMS = (
    "speed",
    "acceleration",
    "jerk",
    "steering",
    "steering_change",
    "lane_xy",
    "lane_theta",
    "red_light",
    "safety",
)


@dataclass(frozen=True)
class ModelConfig(ConfigBase):
    """DIPP predictor sizes. Defaults are DIPP's (7,738,180 parameters)."""

    width: int = option(256, "feature width everywhere (LSTM hidden, attention d_model)")
    lane_hidden: int = option(384, "lane point-net hidden layer")
    heads: int = option(8, "agent-agent and agent-map cross-attention heads")
    mode_heads: int = option(4, "multi-modal map attention heads")
    ffn: int = option(1024, "feed-forward width of attention blocks")
    encoder_layers: int = option(2, "agent-agent transformer layers")
    lstm_layers: int = option(2, "history LSTM layers")
    modes: int = option(3, "predicted modes")
    num_neighbors: int = option(types.NUM_NEIGHBORS, "neighbours per frame")
    future_len: int = option(types.FUTURE_LEN, "future steps")
    dropout: float = option(0.1, "dropout probability")
    # The cost-weight head is sized by the planner's term list (each term declares its head scale or
    # constant, `planning.costs.head_layout`), not by this config.

    def __post_init__(self) -> None:
        check_finite(self)
        for name in ("width", "heads", "mode_heads", "ffn", "modes", "future_len"):
            positive(name, getattr(self, name))
        if self.width % self.heads or self.width % self.mode_heads:
            raise ValueError("width must be divisible by heads and mode_heads")
        if self.width % 4:
            raise ValueError("width must be divisible by 4 (lane/crosswalk encoder sub-widths)")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError("dropout must be in [0, 1)")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        # Checkpoints written before the term list sized the cost head carry these positional lists;
        # the checkpoint's `cost_terms` now determines the head, so they are dropped.
        data = {k: v for k, v in data.items() if k not in _LEGACY_MODEL_FIELDS}
        return super().from_dict.__func__(cls, data)  # type: ignore[attr-defined]

    @staticmethod
    def small() -> ModelConfig:
        """The documented small config for tests and the CPU demo (not DIPP's size)."""
        return ModelConfig(width=64, lane_hidden=96, heads=4, mode_heads=4, ffn=128)


@dataclass(frozen=True)
class PlannerConfig(ConfigBase):
    """Theseus planner settings (README: cost terms): train = 2 GN iterations step 0.4, test = 50 step 0.2."""

    train_iterations: int = option(2, "Gauss-Newton iterations in training mode")
    train_step_size: float = option(0.4, "Gauss-Newton step size in training mode")
    train_solver: str = choice(Solver, Solver.LU, "dense linear solver in training mode")
    test_iterations: int = option(50, "Gauss-Newton iterations in test mode (upstream 50)")
    test_step_size: float = option(0.2, "Gauss-Newton step size in test mode")
    test_solver: str = choice(Solver, Solver.CHOLESKY, "dense linear solver in test mode")
    abs_err_tolerance: float = option(1e-2, "Theseus absolute error tolerance")
    autograd_mode: str = option("vmap", "Theseus AutoDiff mode of the AutoDiff cost functions")
    jacobians: str = choice(
        Jacobians,
        Jacobians.FUSED,
        "fused: one cost function from the term list, fused normal equations; analytic: one "
        "hand-written cost function per term; autodiff: all AutoDiff (the reference)",
    )
    compile: bool = option(
        False,
        "fused only: run its tensor kernels (two per point, the terms' constants once per solve) through "
        "torch.compile (inductor; on a CPU it needs a C++ compiler, and each planner, mode and input shape "
        "compiles on first use)",
    )
    cost_terms: tuple[str, ...] = option(
        DEFAULT_COST_TERMS,
        "planner cost terms in weight order, comma-separated (registered names); must match a "
        "checkpoint's list",
    )
    cost_module: str = option(
        "", "python module(s), comma-separated, imported first so they can register their own terms"
    )

    def __post_init__(self) -> None:
        if not self.cost_terms or len(set(self.cost_terms)) != len(self.cost_terms):
            raise ValueError(f"cost_terms must be non-empty and unique, got {list(self.cost_terms)}")
        check_finite(self)
        coerce_choices(self)
        for name in ("train_step_size", "test_step_size", "abs_err_tolerance"):
            positive(name, getattr(self, name))
        positive("train_iterations", self.train_iterations)
        positive("test_iterations", self.test_iterations)
        if self.compile and self.jacobians != Jacobians.FUSED:
            raise ValueError(f"compile applies to jacobians='fused' only, got {self.jacobians!r}")


@dataclass(frozen=True)
class TrainConfig(ConfigBase):
    """Pretraining (train_pretrain.py, README "Pretraining"). DIPP's defaults."""

    name: str = option("DIPP", "run name: outputs go to LOG_DIR/NAME")
    train_set: str = option("", "folder of training-split frames", required=True)
    valid_set: str = option("", "folder of validation frames", required=True)
    seed: int = option(42, "random seed")
    num_workers: int = option(2, "data-loader worker processes")
    pretrain_epochs: int = option(5, "epochs of prediction-only training before the planner stage")
    train_epochs: int = option(20, "total epochs")
    batch_size: int = option(32, "frames per step (per rank under torchrun)")
    learning_rate: float = option(2e-4, "Adam learning rate")
    use_planning: bool = option(False, "train through the Theseus planner after pretrain_epochs")
    device: str = option("cpu", "torch device")
    scheduler_step: int = option(4, "epochs between learning-rate decays")
    scheduler_gamma: float = option(0.5, "learning-rate decay factor")
    grad_clip: float = option(5.0, "gradient-norm clip")
    plan_cost_weight: float = option(1e-3, "weight of the planner cost in the loss")
    max_bad_steps: int = option(10, "consecutive NaN/inf steps before aborting")
    log_dir: str = option("training_log", "folder of run folders")
    max_steps_per_epoch: int = option(0, "cap on steps per epoch (0 = full epoch)")
    model: ModelConfig = field(default_factory=ModelConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self) -> None:
        check_finite(self)
        positive("batch_size", self.batch_size)
        positive("learning_rate", self.learning_rate)
        positive("scheduler_step", self.scheduler_step)
        in_unit("scheduler_gamma", self.scheduler_gamma)
        if self.plan_cost_weight < 0:
            raise ValueError(f"plan_cost_weight must be >= 0, got {self.plan_cost_weight!r}")
        if self.train_epochs < 1 or self.pretrain_epochs < 0:
            raise ValueError("train_epochs must be >= 1 and pretrain_epochs >= 0")
        if self.max_bad_steps < 1 or self.max_steps_per_epoch < 0 or self.num_workers < 0:
            raise ValueError("max_bad_steps must be >= 1, max_steps_per_epoch and num_workers >= 0")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = {k: v for k, v in data.items() if k != "debug_state_dir"}  # a removed test-only field
        if isinstance(data.get("model"), dict):
            data["model"] = ModelConfig.from_dict(data["model"])
        if isinstance(data.get("planner"), dict):
            data["planner"] = PlannerConfig.from_dict(data["planner"])
        return super().from_dict.__func__(cls, data)  # type: ignore[attr-defined]


@dataclass(frozen=True)
class FinetuneConfig(ConfigBase):
    """PP-TIL fine-tuning (finetune_til.py, README: fine-tuning, paper Algorithm 1). Defaults are the paper's.

    Per step and per class (straight, turn): floor(batch_size·proportion) expert frames + the rest
    user frames → one optimiser step. The learning rates are halved every `lr_step` steps.
    """

    pretrained: str = option("", "pretrained predictor checkpoint (.pth)", required=True)
    train_set: str = option("", "folder of training-split frames (expert data)", required=True)
    users: str = option("", "folder from `python -m dipp_til.data users`", required=True)
    user: str = option("all", "the user to fine-tune: 1..num_users or all")
    structure: str = choice(Structure, Structure.NN, "nn: network plan; nn_cf: network + planner")
    update: str = choice(Update, Update.NN, "which part is trained")
    method: str = choice(Method, Method.TIL, "fine-tuning loss")
    alpha: float = option(100.0, "L_TIL = L_IL + alpha·L_IRL")
    proportion: float = option(0.5, "expert share P of each per-class batch, in [0, 1]")
    steps: int = option(100, "outer steps S")
    batch_size: int = option(64, "N frames per class step")
    lr: float = option(1e-5, "network learning rate")
    cf_lr: float = option(1e-3, "cost-weight learning rate (on log-weights)")
    lr_step: int = option(200, "steps between learning-rate halvings")
    lr_gamma: float = option(0.5, "learning-rate decay factor")
    cost_weights: str = choice(CostInit, CostInit.EQUAL, "initial planner cost weights")
    irl_loss: str = choice(IrlLoss, IrlLoss.L1, "L_IRL distance: l1 (paper) or smooth_l1 (upstream)")
    repeats: int = option(1, "independent fine-tuning runs per user")
    seed: int = option(25, "random seed")
    device: str = option("cpu", "torch device")
    out: str = option("", "run folder (default runs/finetune/STRUCTURE_UPDATE_METHOD)")
    model_config: str = option("", "ModelConfig JSON when the checkpoint carries none")
    num_users: int = option(3, "users per class in the user folder (default: the folder's summary)")
    grad_clip: float = option(5.0, "gradient-norm clip; <= 0 disables (upstream does not clip)")
    plan_cost_weight: float = option(1e-3, "weight of the planner cost in L_IL")
    max_bad_steps: int = option(10, "skipped steps before aborting")
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    snapshot_steps: tuple[int, ...] = option(
        (), "also save each user{u}_rep{r}.pth as after these steps, in step{n}/ (0 < n < steps)"
    )

    def __post_init__(self) -> None:
        check_finite(self)
        object.__setattr__(self, "snapshot_steps", tuple(sorted({int(n) for n in self.snapshot_steps})))
        if any(not 0 < n < self.steps for n in self.snapshot_steps):
            raise ValueError(
                f"snapshot_steps must lie in (0, steps = {self.steps}), got {self.snapshot_steps}"
            )
        coerce_choices(self)
        positive("num_users", self.num_users)
        if self.user != "all" and not (self.user.isdigit() and 1 <= int(self.user) <= self.num_users):
            raise ValueError(f"user must be all or 1..{self.num_users}, got {self.user!r}")
        if not 0.0 <= self.proportion <= 1.0:
            raise ValueError(f"proportion P must be in [0, 1], got {self.proportion}")
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        if self.structure == Structure.NN and self.update in (Update.CF, Update.NN_CF):
            raise ValueError(f"--update {self.update} needs --structure nn_cf (no planner in 'nn')")
        if self.steps < 0 or self.repeats < 1 or self.lr_step < 1:
            raise ValueError("steps must be >= 0, repeats >= 1 and lr_step >= 1")
        for name in ("batch_size", "lr", "cf_lr", "max_bad_steps"):
            positive(name, getattr(self, name))
        in_unit("lr_gamma", self.lr_gamma)
        if self.plan_cost_weight < 0:
            raise ValueError(f"plan_cost_weight must be >= 0, got {self.plan_cost_weight!r}")

    def user_ids(self) -> list[int]:
        """The users to fine-tune, 1-based."""
        return list(range(1, self.num_users + 1)) if self.user == "all" else [int(self.user)]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FinetuneConfig:
        data = dict(data)
        if isinstance(data.get("planner"), dict):
            data["planner"] = PlannerConfig.from_dict(data["planner"])
        return super().from_dict.__func__(cls, data)  # type: ignore[attr-defined]
