"""The paper rows' settings: nav2_amcl's shipped defaults for AMCL, the paper preset's schedule for FCS-MCL."""

from __future__ import annotations

import pytest

from vlmgloc.categories import EvaluatedMethod, Method
from vlmgloc.config import preset
from vlmgloc.errors import ConfigError
from vlmgloc.eval.ablations import BASELINE, PAPER, paper_method_config, row_runs


def test_evaluated_methods_name_a_method_and_an_operating_point():
    assert [row.value for row in EvaluatedMethod] == [
        "vlmgloc",
        "vlmgloc-paper",
        "amcl",
        "amcl-paper",
        "fcs",
        "fcs-paper",
    ]
    assert EvaluatedMethod.AMCL_PAPER.method == Method.AMCL and EvaluatedMethod.AMCL_PAPER.paper
    assert EvaluatedMethod.at("fcs", paper=False) == "fcs" and not EvaluatedMethod.FCS.paper
    assert row_runs("vlmgloc-paper") == (PAPER, "vlmgloc") and row_runs("amcl") == (BASELINE, "amcl")
    assert row_runs("fcs-paper") == ("paper-fcs", "fcs")


def test_amcl_paper_is_nav2_amcl_as_shipped():
    user = preset("paper-lab", motion={"alphas": (0.1, 0.05, 0.05, 0.02)})
    config = paper_method_config(EvaluatedMethod.AMCL_PAPER, user)
    rm, pf, amcl = config.range_model, config.particles, config.amcl
    # amcl_node.cpp's declare_parameter defaults
    assert (rm.field, rm.sigma_hit, rm.z_hit, rm.z_rand, rm.max_beams, rm.max_distance_m) == (
        "obstacle",
        0.2,
        0.5,
        0.5,
        60,
        2.0,
    )
    assert (pf.max_particles, pf.min_particles, pf.kld_epsilon, pf.kld_delta) == (2000, 500, 0.05, 0.01)
    assert amcl.aggregation == "cubed_sum" and config.gate.for_method("amcl") == (0.25, 0.2)
    assert amcl.alpha_slow == amcl.alpha_fast == 0.0
    assert config.motion == user.motion  # the robot's odometry noise stays the run's
    # the recommended AMCL is untouched by all this
    assert preset("lab").range_model.sigma_hit == 0.30 and preset("lab").amcl.alpha_slow == 0.001


def test_fcs_paper_takes_the_paper_presets_range_schedule():
    lab = paper_method_config(EvaluatedMethod.FCS_PAPER, preset("paper-lab"))
    assert lab.fcs.beta_after == 0.0 and lab.fcs.range_log_cap is None  # the lab headline: no online range
    grocery = paper_method_config(EvaluatedMethod.FCS_PAPER, preset("paper-grocery"))
    assert (grocery.fcs.beta_after, grocery.fcs.range_log_cap, grocery.fcs.convergence_spread_m) == (0.10, 0.5, 3.0)
    assert grocery.range_model.field == "obstacle"
    vlmgloc = paper_method_config(EvaluatedMethod.VLMGLOC_PAPER, preset("paper-grocery"))
    assert vlmgloc == preset("paper-grocery")


def test_a_recommended_row_has_no_paper_config():
    with pytest.raises(ConfigError, match="not a paper row"):
        paper_method_config(EvaluatedMethod.AMCL, preset("paper-lab"))
