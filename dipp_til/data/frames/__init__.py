"""Scenario → DIPP-compatible frames (docs/FRAME_FORMAT.md, upstream DIPP data_process.py).

`scenario_frames(scenario, config, ego, record)` yields one `FrameResult` per current step; see `extract`.
"""

from dipp_til.data.frames.extract import FrameResult, frame_steps, scenario_frames

__all__ = ["FrameResult", "frame_steps", "scenario_frames"]
