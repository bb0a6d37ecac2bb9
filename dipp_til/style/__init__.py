"""PP-TIL style: trajectory features, rule-based classifier, style error (README "Users")."""

from dipp_til.style.classify import STYLE_CLASSES, classify, classify_ground_truth
from dipp_til.style.error import feature_expectation, style_error
from dipp_til.style.features import (
    FEATURE_NAMES,
    FEATURE_SCALES,
    NUM_FEATURES,
    PAPER_LABELS,
    ground_truth_features,
    trajectory_features,
)

__all__ = [
    "FEATURE_NAMES",
    "FEATURE_SCALES",
    "NUM_FEATURES",
    "PAPER_LABELS",
    "STYLE_CLASSES",
    "classify",
    "classify_ground_truth",
    "feature_expectation",
    "ground_truth_features",
    "style_error",
    "trajectory_features",
]
