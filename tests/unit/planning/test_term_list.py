"""Term lists by name (PlannerConfig.cost_terms), per-term metadata, make_planner and the plan heads."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from dipp_til.config import DEFAULT_COST_TERMS, ModelConfig, PlannerConfig
from dipp_til.planning import NetworkPlan, PlannerPlan, PlanResult, make_plan_head, make_planner
from dipp_til.planning.costs import (
    SpeedTerm,
    default_terms,
    head_layout,
    import_cost_module,
    make_terms,
    objective_dim,
    parse_term_names,
    preset_weights,
    resolve_term_names,
    style_mask,
)
from dipp_til.planning.kinematics import bicycle_rollout
from dipp_til.planning.scenes import random_scene

REPO = Path(__file__).resolve().parents[3]


def test_default_metadata_reproduces_dipps_positional_lists():
    terms = default_terms()
    layout = head_layout(terms)
    assert layout.scales == (1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 100.0) and layout.constants == (10.0, 10.0)
    assert layout.scaled == tuple(range(7)) and layout.fixed == (7, 8)
    assert preset_weights(terms, "equal") == [0.5] * 6 + [5.0, 10.0, 10.0]
    assert preset_weights(terms, "human") == [0.1, 0.5, 0.1, 0.01, 0.5, 0.5, 5.0, 10.0, 10.0]
    assert style_mask(terms) == [True] * 7 + [False] * 2
    assert objective_dim(terms) == 383
    # dropping lane_theta (25 residuals, scale 100) changes every derived quantity consistently
    fewer = [t for t in terms if t.name != "lane_theta"]
    assert objective_dim(fewer) == 358 and head_layout(fewer).scales[-1] == 10.0
    assert head_layout(fewer).fixed == (6, 7)


class Bare(SpeedTerm):
    name = "bare"
    head_scale = None
    human_weight = None


def test_missing_metadata_is_named():
    with pytest.raises(ValueError, match="'bare'.*exactly one of head_scale"):
        head_layout([Bare()])
    with pytest.raises(ValueError, match=r"\['bare'\].*human"):
        preset_weights([SpeedTerm(), Bare()], "human")
    assert preset_weights([Bare()], "equal") == [0.5]  # inherited from speed


def test_term_names_parse_resolve_and_modules():
    assert parse_term_names("speed, jerk") == ("speed", "jerk")
    with pytest.raises(ValueError):
        parse_term_names("speed,,jerk")
    assert resolve_term_names(None, ("a", "b")) == ("a", "b")
    assert resolve_term_names(("a", "b"), ("a", "b")) == ("a", "b")
    assert resolve_term_names(("a",), None) == ("a",) and resolve_term_names(None, None) is None
    with pytest.raises(ValueError, match="--cost_terms b,a disagrees .* ckpt.pth: a,b"):
        resolve_term_names(("b", "a"), ("a", "b"), "ckpt.pth")
    with pytest.raises(ValueError, match="no_such_module"):
        import_cost_module("no_such_module")
    with pytest.raises(KeyError, match="cautious_speed_not_registered"):
        make_terms(["cautious_speed_not_registered"])


def test_configs_hold_the_term_list():
    assert PlannerConfig().cost_terms == DEFAULT_COST_TERMS
    with pytest.raises(ValueError):
        PlannerConfig(cost_terms=("speed", "speed"))
    restored = PlannerConfig.from_dict(PlannerConfig(cost_terms=("speed", "jerk")).to_dict())
    assert restored.cost_terms == ("speed", "jerk")
    legacy = {**ModelConfig.small().to_dict(), "cost_scale": [1.0] * 7, "cost_constants": [10.0, 10.0]}
    assert ModelConfig.from_dict(legacy) == ModelConfig.small()


def test_make_planner_imports_the_cost_module_and_builds_the_list():
    config = PlannerConfig(
        cost_terms=("cautious_speed", "jerk", "safety"), cost_module="examples.cautious_speed"
    )
    planner = make_planner(config, "test")
    assert planner.term_names == ["cautious_speed", "jerk", "safety"] and planner.mode == "test"
    assert planner.objective_dim == 50 + 49 + 10


def test_both_plan_heads_return_the_same_typed_result():
    scene = {k: v.float() for k, v in random_scene(2, seed=0).items()}
    args = (scene["controls"], scene["predictions"], scene["ref_line"], scene["current_state"])
    config = PlannerConfig(train_iterations=1)
    nn_head, cf_head = make_plan_head("nn", config), make_plan_head("nn_cf", config)
    assert isinstance(nn_head, NetworkPlan) and isinstance(cf_head, PlannerPlan)
    assert nn_head.term_names == cf_head.term_names == DEFAULT_COST_TERMS
    weights = torch.ones(1, 9)
    net, planned = nn_head(*args, weights), cf_head(*args, weights)
    for r in (net, planned):
        assert isinstance(r, PlanResult) and r.objective_dim == 383
        assert r.trajectory.shape == (2, 50, 4) and r.controls.shape == (2, 50, 2) and r.cost.shape == (2,)
    torch.testing.assert_close(
        net.trajectory, bicycle_rollout(scene["controls"], scene["current_state"][:, 0])
    )
    assert torch.equal(net.cost, torch.zeros(2)) and bool((planned.cost > 0).all())
    with pytest.raises(ValueError, match="cost weights"):
        cf_head(*args, None)
    with pytest.raises(ValueError, match="structure"):
        make_plan_head("planner")
