"""Scenario → DIPP-compatible frames (SPEC §3.2, upstream_reference §2.2).

`scenario_frames(scenario, config, ego)` yields one `FrameResult` per current step; see `extract`.
"""

from dipp_til.data.frames.extract import FrameResult, frame_steps, scenario_frames

__all__ = ["FrameResult", "frame_steps", "scenario_frames"]
