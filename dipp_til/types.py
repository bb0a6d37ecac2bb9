"""Typed records shared across the package: column indices, batches and model/planner outputs.

Shapes use B = batch, A = 11 agents (ego first, then 10 neighbours), N = 10 neighbours,
M = 3 modes, T = 50 future steps, H = 20 history steps. Units: metres, radians, m/s, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch is imported where tensors are made: frame processing runs without it
    import torch

# ---------------------------------------------------------------------------------------------
# Fixed sizes of the DIPP frame contract (docs/FRAME_FORMAT.md)
# ---------------------------------------------------------------------------------------------
HIST_LEN = 20
FUTURE_LEN = 50
NUM_NEIGHBORS = 10
NUM_AGENTS = NUM_NEIGHBORS + 1
NUM_LANES = 6
NUM_CROSSWALKS = 4
NUM_MAP_POINTS = 100
LANE_FEATURES = 17
REF_LINE_LEN = 1200
REF_LINE_BEHIND = 200  # rows behind the ego in a cropped reference line (20 m at 0.1 m)
REF_LINE_SPACING = 0.1  # m
DT = 0.1  # s


class AgentCol(IntEnum):
    """Columns of `ego` (first 8) and `neighbors` (all 9) history rows."""

    X = 0
    Y = 1
    HEADING = 2
    VX = 3
    VY = 4
    LENGTH = 5
    WIDTH = 6
    HEIGHT = 7
    TYPE = 8


class GTCol(IntEnum):
    """Columns of `gt_future_states` rows."""

    X = 0
    Y = 1
    HEADING = 2
    VX = 3
    VY = 4


class LaneCol(IntEnum):
    """The 17 per-point lane features of `map_lanes` (upstream DIPP data_process.py)."""

    X = 0
    Y = 1
    HEADING = 2
    LEFT_X = 3
    LEFT_Y = 4
    LEFT_HEADING = 5
    RIGHT_X = 6
    RIGHT_Y = 7
    RIGHT_HEADING = 8
    SPEED_LIMIT = 9  # m/s
    LANE_TYPE = 10
    LEFT_TYPE = 11
    RIGHT_TYPE = 12
    TRAFFIC_LIGHT = 13
    STOP_POINT = 14
    INTERPOLATING = 15
    STOP_SIGN = 16


class CrosswalkCol(IntEnum):
    X = 0
    Y = 1
    HEADING = 2


class RefCol(IntEnum):
    """Columns of `ref_line`. INFO multiplexes: 0 red-light stop, 1 crosswalk, else speed limit m/s."""

    X = 0
    Y = 1
    YAW = 2
    CURVATURE = 3
    INFO = 4


class StateCol(IntEnum):
    """Columns of a bicycle-model rollout (planning.kinematics)."""

    X = 0
    Y = 1
    THETA = 2
    V = 3


class ObjectType(IntEnum):
    """WOMD Track.object_type."""

    UNSET = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    CYCLIST = 3
    OTHER = 4


class FrameClass(IntEnum):
    """Rule-based manoeuvre classes (README "Users")."""

    STATIONARY = 0
    STRAIGHT = 1
    TURN = 2


# Frame .npz keys in DIPP's order, with their shapes (docs/FRAME_FORMAT.md).
FRAME_SHAPES: dict[str, tuple[int, ...]] = {
    "ego": (HIST_LEN, 8),
    "neighbors": (NUM_NEIGHBORS, HIST_LEN, 9),
    "map_lanes": (NUM_AGENTS, NUM_LANES, NUM_MAP_POINTS, LANE_FEATURES),
    "map_crosswalks": (NUM_AGENTS, NUM_CROSSWALKS, NUM_MAP_POINTS, 3),
    "ref_line": (REF_LINE_LEN, 5),
    "gt_future_states": (NUM_AGENTS, FUTURE_LEN, 5),
}


def _map_tensors(obj: Any, fn) -> Any:
    """Return a copy of dataclass `obj` with `fn` applied to every tensor field."""
    import torch

    values = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        values[f.name] = fn(v) if isinstance(v, torch.Tensor) else v
    return type(obj)(**values)


@dataclass
class ScenarioBatch:
    """A collated batch of frames (docs/FRAME_FORMAT.md "Loading").

    ego: (B, 20, 8); neighbors: (B, 10, 20, 9); map_lanes: (B, 11, 6, 100, 17);
    map_crosswalks: (B, 11, 4, 100, 3); ref_line: (B, 1200, 5);
    current_state: (B, 11, 8) last history row of ego and neighbours without the type column;
    ground_truth: (B, 11, 50, 5) x, y, heading, vx, vy of ego then neighbours.
    frame_ids: one string per frame (file stem, e.g. "{scenario_id}_{t}").
    """

    ego: torch.Tensor
    neighbors: torch.Tensor
    map_lanes: torch.Tensor
    map_crosswalks: torch.Tensor
    ref_line: torch.Tensor
    current_state: torch.Tensor
    ground_truth: torch.Tensor
    frame_ids: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return self.ego.shape[0]

    def to(self, device: torch.device | str) -> ScenarioBatch:
        return _map_tensors(self, lambda t: t.to(device))

    def index(self, idx: torch.Tensor | list[int]) -> ScenarioBatch:
        """Rows `idx` of the batch (keeps frame ids aligned)."""
        import torch

        idx_t = torch.as_tensor(idx, dtype=torch.long)
        out = _map_tensors(self, lambda t: t[idx_t.to(t.device)])
        out.frame_ids = [self.frame_ids[i] for i in idx_t.tolist()] if self.frame_ids else []
        return out

    @staticmethod
    def concat(batches: list[ScenarioBatch]) -> ScenarioBatch:
        import torch

        values = {}
        for f in fields(ScenarioBatch):
            if f.name == "frame_ids":
                values[f.name] = [i for b in batches for i in b.frame_ids]
            else:
                values[f.name] = torch.cat([getattr(b, f.name) for b in batches], dim=0)
        return ScenarioBatch(**values)

    @staticmethod
    def from_arrays(arrays: dict[str, Any], frame_ids: list[str] | None = None) -> ScenarioBatch:
        """Build a batch from stacked frame arrays keyed as in the .npz files (leading dim B)."""
        import torch

        ego = torch.as_tensor(arrays["ego"], dtype=torch.float32)
        neighbors = torch.as_tensor(arrays["neighbors"], dtype=torch.float32)
        current_state = torch.cat([ego[:, None, -1, :8], neighbors[:, :, -1, :8]], dim=1)
        return ScenarioBatch(
            ego=ego,
            neighbors=neighbors,
            map_lanes=torch.as_tensor(arrays["map_lanes"], dtype=torch.float32),
            map_crosswalks=torch.as_tensor(arrays["map_crosswalks"], dtype=torch.float32),
            ref_line=torch.as_tensor(arrays["ref_line"], dtype=torch.float32),
            current_state=current_state,
            ground_truth=torch.as_tensor(arrays["gt_future_states"], dtype=torch.float32),
            frame_ids=list(frame_ids or []),
        )


@dataclass
class PredictorOutput:
    """Network outputs.

    plans: (B, 3, 50, 2) controls [acceleration m/s², steering rad] per mode;
    predictions: (B, 3, 10, 50, 3) neighbours' x, y, heading per mode (ego frame);
    scores: (B, 3) mode logits; cost_weights: (1 or B, 9) planner cost weights in term order.
    """

    plans: torch.Tensor
    predictions: torch.Tensor
    scores: torch.Tensor
    cost_weights: torch.Tensor


@dataclass
class PlannerOutput:
    """Planner result.

    controls: (B, 50, 2) optimised [a, δ]; trajectory: (B, 50, 4) x, y, θ, v rollout;
    cost: (B,) objective value Σ ||w·r||² at the solution; info: Theseus OptimizerInfo.
    """

    controls: torch.Tensor
    trajectory: torch.Tensor
    cost: torch.Tensor
    info: Any = None
