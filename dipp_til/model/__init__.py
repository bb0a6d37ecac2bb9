"""DIPP prediction network (README "Pretraining") and the DIPP checkpoint key map."""

from dipp_til.model.checkpoint_keys import (
    DIPPStateDictError,
    convert_dipp_state_dict,
    load_dipp_state_dict,
    to_dipp_state_dict,
)
from dipp_til.model.predictor import DIPPPredictor, actor_mask, map_mask, num_parameters
from dipp_til.model.synthetic import random_inputs

__all__ = [
    "DIPPPredictor",
    "DIPPStateDictError",
    "actor_mask",
    "convert_dipp_state_dict",
    "load_dipp_state_dict",
    "map_mask",
    "num_parameters",
    "random_inputs",
    "to_dipp_state_dict",
]
