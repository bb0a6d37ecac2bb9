"""Frozen configuration dataclasses with validation, JSON round trip and an argparse bridge.

Every run folder and checkpoint stores the configs it was made with (`to_dict`). Defaults are
the upstream values (DIPP / PP-TIL); `ModelConfig.small()` is the documented small network used
by tests and `make demo` on CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

C = TypeVar("C", bound="ConfigBase")


class ConfigBase:
    """Mixin: dict / JSON round trip and `replace` for frozen dataclasses."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any]) -> C:
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
        values = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if f.name in data:
                v = data[f.name]
                values[f.name] = tuple(v) if isinstance(v, list) else v
        return cls(**values)

    def to_json(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True))

    @classmethod
    def from_json(cls: type[C], path: str | Path) -> C:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def replace(self: C, **changes: Any) -> C:
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")


def _check_finite(cfg: Any) -> None:
    """Every float field (and float in a tuple field) must be finite: NaN / inf never pass validation."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{f.name} must be finite, got {v!r}")


def _in_unit(name: str, value: float) -> None:
    if not 0.0 < value <= 1.0:
        raise ValueError(f"{name} must be in (0, 1], got {value!r}")


@dataclass(frozen=True)
class DataConfig(ConfigBase):
    """Frame extraction constants (docs/FRAME_FORMAT.md). Distances in m, angles in degrees where noted."""

    hist_len: int = 20  # steps, current step included
    future_len: int = 50  # steps (5 s at 10 Hz)
    stride: int = 10  # steps between frames
    first_step: int = 20  # first current step t
    num_neighbors: int = 10
    num_lanes: int = 6
    num_crosswalks: int = 4
    num_map_points: int = 100
    ref_line_len: int = 1200  # rows at 0.1 m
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
        _check_finite(self)
        for name in (
            "hist_len",
            "future_len",
            "stride",
            "num_neighbors",
            "num_lanes",
            "ref_line_len",
            "lane_search_max_tries",
        ):
            _positive(name, getattr(self, name))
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

    width: int = 256  # feature width everywhere (LSTM hidden, attention d_model)
    lane_hidden: int = 384  # lane point-net hidden layer
    heads: int = 8  # agent-agent and agent-map cross-attention heads
    mode_heads: int = 4  # multi-modal map attention heads
    ffn: int = 1024  # feed-forward width of attention blocks
    encoder_layers: int = 2  # agent-agent transformer layers
    lstm_layers: int = 2
    modes: int = 3
    num_neighbors: int = 10
    future_len: int = 50
    dropout: float = 0.1
    # The cost-weight head is sized by the planner's term list (each term declares its head scale or
    # constant, `planning.costs.head_layout`), not by this config.

    def __post_init__(self) -> None:
        _check_finite(self)
        for name in ("width", "heads", "mode_heads", "ffn", "modes", "future_len"):
            _positive(name, getattr(self, name))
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

    train_iterations: int = 2
    train_step_size: float = 0.4
    train_solver: str = "lu"  # "lu" | "cholesky" (dense)
    test_iterations: int = 50
    test_step_size: float = 0.2
    test_solver: str = "cholesky"
    abs_err_tolerance: float = 1e-2
    autograd_mode: str = "vmap"
    # "fused" (one cost function from the term list, fused normal equations) | "analytic"
    # (one hand-written cost function per term) | "autodiff" (all AutoDiff, the reference)
    jacobians: str = "fused"
    cost_terms: tuple[str, ...] = DEFAULT_COST_TERMS  # registered term names, in weight order
    cost_module: str = ""  # module(s) imported before the terms are built (they register user terms)

    def __post_init__(self) -> None:
        if not self.cost_terms or len(set(self.cost_terms)) != len(self.cost_terms):
            raise ValueError(f"cost_terms must be non-empty and unique, got {list(self.cost_terms)}")
        _check_finite(self)
        for name in ("train_step_size", "test_step_size", "abs_err_tolerance"):
            _positive(name, getattr(self, name))
        if self.train_solver not in ("lu", "cholesky") or self.test_solver not in ("lu", "cholesky"):
            raise ValueError("solvers must be 'lu' or 'cholesky'")
        if self.jacobians not in ("fused", "analytic", "autodiff"):
            raise ValueError("jacobians must be 'fused', 'analytic' or 'autodiff'")
        _positive("train_iterations", self.train_iterations)
        _positive("test_iterations", self.test_iterations)


@dataclass(frozen=True)
class TrainConfig(ConfigBase):
    """Pretraining (train_pretrain.py, README "Pretraining"). DIPP's defaults."""

    name: str = "DIPP"
    train_set: str = ""
    valid_set: str = ""
    seed: int = 42
    num_workers: int = 2
    pretrain_epochs: int = 5
    train_epochs: int = 20
    batch_size: int = 32
    learning_rate: float = 2e-4
    use_planning: bool = False
    device: str = "cpu"
    scheduler_step: int = 4  # epochs
    scheduler_gamma: float = 0.5
    grad_clip: float = 5.0
    plan_cost_weight: float = 1e-3
    max_bad_steps: int = 10  # consecutive NaN/inf steps before aborting
    log_dir: str = "training_log"
    max_steps_per_epoch: int = 0  # 0 = full epoch (tests cap it)
    debug_state_dir: str = ""  # test-only: each rank writes its final weights to {dir}/rank{r}.pt
    model: ModelConfig = field(default_factory=ModelConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self) -> None:
        _check_finite(self)
        _positive("batch_size", self.batch_size)
        _positive("learning_rate", self.learning_rate)
        _positive("scheduler_step", self.scheduler_step)
        _in_unit("scheduler_gamma", self.scheduler_gamma)
        if self.plan_cost_weight < 0:
            raise ValueError(f"plan_cost_weight must be >= 0, got {self.plan_cost_weight!r}")
        if self.train_epochs < 1 or self.pretrain_epochs < 0:
            raise ValueError("train_epochs must be >= 1 and pretrain_epochs >= 0")
        if self.max_bad_steps < 1 or self.max_steps_per_epoch < 0 or self.num_workers < 0:
            raise ValueError("max_bad_steps must be >= 1, max_steps_per_epoch and num_workers >= 0")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        if isinstance(data.get("model"), dict):
            data["model"] = ModelConfig.from_dict(data["model"])
        if isinstance(data.get("planner"), dict):
            data["planner"] = PlannerConfig.from_dict(data["planner"])
        return super().from_dict.__func__(cls, data)  # type: ignore[attr-defined]


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """Add one `--field` option per scalar dataclass field (bools as BooleanOptionalAction)."""
    for f in dataclasses.fields(cls):
        if f.name in skip or dataclasses.is_dataclass(f.type) or f.name in ("model", "planner"):
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        if isinstance(default, bool):
            parser.add_argument(f"--{f.name}", action=argparse.BooleanOptionalAction, default=default)
        else:
            kind = type(default) if default is not None else str
            parser.add_argument(f"--{f.name}", type=kind, default=default)


FINETUNE_USERS = ("1", "2", "3", "all")
FINETUNE_STRUCTURES = ("nn", "nn_cf")
FINETUNE_UPDATES = ("none", "nn", "cf", "nn_cf")
FINETUNE_METHODS = ("il", "irl", "til")
FINETUNE_COST_INITS = ("equal", "human", "pretrained")
FINETUNE_IRL_LOSSES = ("l1", "smooth_l1")


@dataclass(frozen=True)
class FinetuneConfig(ConfigBase):
    """PP-TIL fine-tuning (finetune_til.py, README: fine-tuning, paper Algorithm 1). Defaults are the paper's.

    Per step and per class (straight, turn): floor(batch_size·proportion) expert frames + the rest
    user frames → one optimiser step. The learning rates are halved every `lr_step` steps.
    """

    pretrained: str = ""  # pretrained predictor checkpoint (.pth)
    train_set: str = ""  # folder of training-split frames (the expert / source data)
    users: str = ""  # folder written by `python -m dipp_til.data users`
    user: str = "all"  # "1".."3" or "all"
    structure: str = "nn"  # nn (network plan) | nn_cf (network + Theseus planner in the loop)
    update: str = "nn"  # none | nn | cf | nn_cf: which part is trained
    method: str = "til"  # il | irl | til
    alpha: float = 100.0  # L_TIL = L_IL + alpha·L_IRL
    proportion: float = 0.5  # P: expert share of each per-class batch, in [0, 1]
    steps: int = 100  # S
    batch_size: int = 64  # N per class step
    lr: float = 1e-5  # network learning rate
    cf_lr: float = 1e-3  # cost-weight learning rate (on log-weights)
    lr_step: int = 200  # steps between halvings
    lr_gamma: float = 0.5
    cost_weights: str = "equal"  # equal | human | pretrained
    irl_loss: str = "l1"  # l1 (paper) | smooth_l1 (upstream code)
    repeats: int = 1
    seed: int = 25
    device: str = "cpu"
    out: str = ""  # run folder
    model_config: str = ""  # ModelConfig JSON when the checkpoint does not carry one
    num_users: int = 3  # users per class in the user folder
    grad_clip: float = 5.0  # ≤ 0 disables (upstream fine-tuning does not clip)
    plan_cost_weight: float = 1e-3
    max_bad_steps: int = 10
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    # also save user{u}_rep{r}.pth as after these steps, in step{n}/ (= a run with steps n; 0 < n < steps)
    snapshot_steps: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        _check_finite(self)
        object.__setattr__(self, "snapshot_steps", tuple(sorted({int(n) for n in self.snapshot_steps})))
        if any(not 0 < n < self.steps for n in self.snapshot_steps):
            raise ValueError(
                f"snapshot_steps must lie in (0, steps = {self.steps}), got {self.snapshot_steps}"
            )
        checks = (
            ("user", FINETUNE_USERS),
            ("structure", FINETUNE_STRUCTURES),
            ("update", FINETUNE_UPDATES),
            ("method", FINETUNE_METHODS),
            ("cost_weights", FINETUNE_COST_INITS),
            ("irl_loss", FINETUNE_IRL_LOSSES),
        )
        for name, choices in checks:
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")
        if self.user != "all" and int(self.user) > self.num_users:
            raise ValueError(f"user {self.user} does not exist (num_users = {self.num_users})")
        if not 0.0 <= self.proportion <= 1.0:
            raise ValueError(f"proportion P must be in [0, 1], got {self.proportion}")
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        if self.structure == "nn" and self.update in ("cf", "nn_cf"):
            raise ValueError(f"--update {self.update} needs --structure nn_cf (no planner in 'nn')")
        if self.steps < 0 or self.repeats < 1 or self.lr_step < 1:
            raise ValueError("steps must be >= 0, repeats >= 1 and lr_step >= 1")
        for name in ("batch_size", "lr", "cf_lr", "max_bad_steps"):
            _positive(name, getattr(self, name))
        _in_unit("lr_gamma", self.lr_gamma)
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
