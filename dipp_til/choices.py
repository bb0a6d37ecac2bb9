"""The choice lists of the configs, each defined once as a `StrEnum`.

Values are the strings stored in saved configs and checkpoints (`ConfigBase.to_dict` writes them as
plain strings), so a member compares equal to its string: `Structure.NN_CF == "nn_cf"`. Config
validation, command-line choices (`dipp_til.cli`) and the library's dispatch all use these.
"""

from __future__ import annotations

from enum import StrEnum


class Structure(StrEnum):
    """Plan head: the network's own plan, or the network + Theseus planner in the loop (CF)."""

    NN = "nn"
    NN_CF = "nn_cf"


class StructureLabel(StrEnum):
    """The structure as the paper's tables write it."""

    NN = "NN"
    NN_CF = "NN&CF"


class Update(StrEnum):
    """Which part fine-tuning trains: nothing, the network, the cost weights, or both."""

    NONE = "none"
    NN = "nn"
    CF = "cf"
    NN_CF = "nn_cf"


class Method(StrEnum):
    """Fine-tuning loss: imitation, inverse RL (style features) or both (TIL)."""

    IL = "il"
    IRL = "irl"
    TIL = "til"


class IrlLoss(StrEnum):
    """L_IRL's distance: L1 (the paper) or SmoothL1 (upstream code)."""

    L1 = "l1"
    SMOOTH_L1 = "smooth_l1"


class CostInit(StrEnum):
    """Initial planner cost weights: a term-declared preset, or the pretrained network's cost head."""

    EQUAL = "equal"
    HUMAN = "human"
    PRETRAINED = "pretrained"


class Solver(StrEnum):
    """Dense linear solver of the Gauss-Newton step."""

    LU = "lu"
    CHOLESKY = "cholesky"


class Jacobians(StrEnum):
    """Planner cost functions: fused (one function from the term list, fused normal equations),
    analytic (one hand-written function per term) or autodiff (all AutoDiff, the reference)."""

    FUSED = "fused"
    ANALYTIC = "analytic"
    AUTODIFF = "autodiff"


class ClassifyBy(StrEnum):
    """What decides an evaluated frame's style class: the ground-truth future or the plan."""

    GT = "gt"
    PLAN = "plan"


def values(choices: type[StrEnum]) -> tuple[str, ...]:
    """The plain string values of a choice enum, in definition order."""
    return tuple(m.value for m in choices)
