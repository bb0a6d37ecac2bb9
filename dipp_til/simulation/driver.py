"""Drive episodes with a policy, several scenarios per policy call.

Each call stacks the observations of the still-running episodes of a group into one `ScenarioBatch`,
asks the policy once, rolls the controls out with the bicycle model and steps every episode with its
own row. Rows are independent, so a group gives the same episodes as one-at-a-time runs (up to the
float rounding of batched kernels). A policy error ends the affected episodes with reason
"error:<Exception>" and the run goes on.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

import numpy as np
import torch

from dipp_til.planning.kinematics import bicycle_rollout
from dipp_til.simulation.episode import Episode
from dipp_til.simulation.policies import Policy
from dipp_til.types import FRAME_SHAPES, ScenarioBatch

log = logging.getLogger(__name__)


def observation_batch(episodes: Sequence[Episode], device: str | torch.device = "cpu") -> ScenarioBatch:
    """The current observations of running episodes as one batch (frame ids "{scenario}_{t}")."""
    arrays = {k: np.stack([e.obs[k] for e in episodes]) for k in FRAME_SHAPES}
    ids = [f"{e.scenario_id}_{e.t}" for e in episodes]
    return ScenarioBatch.from_arrays(arrays, ids).to(device)


def policy_step(episodes: Sequence[Episode], policy: Policy, device: str | torch.device = "cpu") -> None:
    """One step of every episode in `episodes` (all running) with one policy call."""
    start = time.perf_counter()
    batch = observation_batch(episodes, device)
    plan = policy(batch)
    traj = bicycle_rollout(plan.controls, batch.current_state[:, 0]).double().cpu().numpy()
    preds = None if plan.predictions is None else plan.predictions.double().cpu().numpy()
    share = (time.perf_counter() - start) * 1000.0 / len(episodes)
    for i, ep in enumerate(episodes):
        t0 = time.perf_counter()
        try:
            ep.step(traj[i], None if preds is None else preds[i])
        except Exception as exc:  # noqa: BLE001 — this scenario fails, the others go on
            _fail(ep, exc)
            continue
        ep.steps[-1].ms = share + (time.perf_counter() - t0) * 1000.0


def simulate(
    episodes: Sequence[Episode], policy: Policy, batch_size: int = 1, device: str | torch.device = "cpu"
) -> None:
    """Run every episode to its end, `batch_size` scenarios at a time (episodes are modified in place)."""
    for g in range(0, len(episodes), batch_size):
        group = list(episodes[g : g + batch_size])
        running = [e for e in group if not e.done]
        while running:
            try:
                policy_step(running, policy, device)
            except Exception as exc:  # noqa: BLE001 — the policy failed before any episode stepped
                if len(running) > 1:  # find the culprit: retry one at a time
                    for ep in running:
                        _step_alone(ep, policy, device)
                else:
                    _fail(running[0], exc)
            running = [e for e in running if not e.done]


def _step_alone(ep: Episode, policy: Policy, device) -> None:
    try:
        policy_step([ep], policy, device)
    except Exception as exc:  # noqa: BLE001
        _fail(ep, exc)


def _fail(ep: Episode, exc: Exception) -> None:
    log.warning("scenario %s: %s at t=%d", ep.scenario_id, repr(exc), ep.t, exc_info=True)
    ep.end_reason, ep.obs = f"error:{type(exc).__name__}", None
