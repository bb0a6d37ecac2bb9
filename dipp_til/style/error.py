"""Style error between a model's trajectories and a user's feature expectation.

style error = (1/7) Σ_i |f̂_i − f_i| with f̂ the mean feature vector of the model's trajectories over
a set of frames and f the user's expectation (the mean over the user's own frames).
"""

from __future__ import annotations

import torch


def feature_expectation(features: torch.Tensor) -> torch.Tensor:
    """Mean feature vector (7,) of per-frame features (B, 7)."""
    if features.ndim != 2 or features.shape[0] == 0:
        raise ValueError(f"features must be (B>0, 7), got {tuple(features.shape)}")
    return features.mean(dim=0)


def style_error(features: torch.Tensor, expectation: torch.Tensor) -> torch.Tensor:
    """Scalar (1/7)·Σ|mean(features) − expectation|; features (B, 7), expectation (7,). Differentiable."""
    return (feature_expectation(features) - expectation.to(features)).abs().mean()
