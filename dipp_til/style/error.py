"""Style error between a model's trajectories and a user's feature expectation (docs: metrics).

style error = (1/7) Σ_i |f̂_i − f_i| with f̂ the mean feature vector of the model's trajectories over
a set of frames and f the user's expectation (the mean over the user's own frames). Every style
error of the package is `feature_distance` of some f̂ and f: the set-level one (`style_error`,
open-loop evaluation and L_IRL's monitor) and the per-frame one (`frame_style_error`, closed loop).
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

A = TypeVar("A", torch.Tensor, np.ndarray)


def feature_distance(features: A, expectation: A) -> A:
    """(1/7)·Σ_i |features_i − expectation_i| over the last axis (torch tensors or NumPy arrays, in the
    callers' dtype); features (..., 7), expectation (7,) or broadcastable → (...)."""
    return abs(features - expectation).mean(-1)


def feature_expectation(features: torch.Tensor) -> torch.Tensor:
    """Mean feature vector (7,) of per-frame features (B, 7)."""
    if features.ndim != 2 or features.shape[0] == 0:
        raise ValueError(f"features must be (B>0, 7), got {tuple(features.shape)}")
    return features.mean(dim=0)


def style_error(features: torch.Tensor, expectation: torch.Tensor) -> torch.Tensor:
    """Scalar (1/7)·Σ|mean(features) − expectation|; features (B, 7), expectation (7,). Differentiable."""
    return feature_distance(feature_expectation(features), expectation.to(features))


def frame_style_error(features: torch.Tensor, expectation: torch.Tensor) -> torch.Tensor:
    """Per-frame (1/7)·Σ|f̂ − f| (B,) of features (B, 7) against expectation (7,) or (B, 7)."""
    return feature_distance(features, expectation.to(features))
