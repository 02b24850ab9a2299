"""The baselines' own rules: AMCL's update gate, resampling and injection switch; FCS-MCL's range schedule."""

from __future__ import annotations

import numpy as np
import pytest

from tests.filter import world
from vlmgloc.categories import EvaluatedMethod
from vlmgloc.config import preset
from vlmgloc.data.contract import Scan
from vlmgloc.eval.ablations import paper_method_config
from vlmgloc.filter.vlm_gloc import make_localizer


@pytest.fixture(scope="module")
def setting():
    occupancy = world.build_map()
    encoder = world.HashingEncoder()
    smap = world.build_semantic_map(occupancy, encoder)
    drive = world.simulate_drive(occupancy, encoder, np.random.default_rng(1))
    return occupancy, smap, drive


def test_stock_amcl_resamples_at_every_step_the_gate_lets_through_and_only_then(setting):
    """nav2_amcl (update_min_d 0.25 m / update_min_a 0.2 rad, resample_interval 1), run through the live
    core's gate: every filter step resamples, and the frames the gate holds back step nothing."""
    from vlmgloc.live import LiveLocalizer, LiveParams

    occupancy, _, drive = setting
    config = paper_method_config(EvaluatedMethod.AMCL_PAPER, preset("paper-grocery"))
    live = LiveLocalizer(occupancy, None, config, params=LiveParams(method="amcl"))
    assert (live.update_min_d, live.update_min_a) == (0.25, 0.2)
    steps = resampled = 0
    for i, (odom, scan) in enumerate(zip(drive.odom[:80], drive.scans[:80])):
        before = live.filter.frame
        live.on_odometry(0.2 * i, odom)
        updated = live.on_scan(0.2 * i, scan).updated
        assert live.filter.frame == before + int(updated)
        steps += int(updated)
        resampled += int(updated and live.filter.info.resampled)
    assert resampled == steps and 5 < steps < 60


def test_stock_amcl_injects_nothing_even_with_recovery_on(setting):
    """recovery_alpha_slow / _fast 0 (nav2's default) means no random particles, whatever the switch."""
    occupancy, _, drive = setting
    config = paper_method_config(EvaluatedMethod.AMCL_PAPER, preset("paper-grocery", recovery={"enabled": True}))
    assert config.recovery.enabled and config.amcl.alpha_slow == config.amcl.alpha_fast == 0.0
    loc = make_localizer("amcl", occupancy, None, config, np.random.default_rng(0))
    probabilities = []
    for odom, scan in zip(drive.odom[:60], drive.scans[:60]):
        loc.step(odom, scan)
        probabilities.append(loc.info.injection_probability)
    assert not loc.monitor.enabled and max(probabilities) == 0.0
    recommended = make_localizer("amcl", occupancy, None, preset("grocery"), np.random.default_rng(0))
    assert recommended.monitor.enabled  # the recommended AMCL keeps Augmented MCL


def test_fcs_reads_its_own_range_schedule_not_vlmglocs(setting):
    """FCS-MCL's range exponent follows fcs.convergence_spread_m / beta_before / beta_after: changing
    VLM-GLoc's semantic.* schedule changes nothing, changing FCS's own does."""
    occupancy, smap, drive = setting

    def betas(**sections):
        loc = make_localizer("fcs", occupancy, smap, preset("grocery", **sections), np.random.default_rng(0))
        out = []
        for odom, scan, semantic in zip(drive.odom[:40], drive.scans[:40], drive.observations[:40]):
            loc.step(odom, scan, semantic)
            out.append((loc.info.range_beta, loc.info.spread_m))
        return out

    base = betas()
    assert betas(semantic={"convergence_spread_m": 100.0, "beta_before": 0.5}) == base
    assert all(beta == (0.10 if spread < 3.0 else 0.0) for beta, spread in base)
    wide = betas(fcs={"convergence_spread_m": 100.0, "beta_before": 0.3})
    assert all(beta == 0.10 for beta, _ in wide)
    none = betas(fcs={"beta_after": 0.0})
    assert all(beta == 0.0 for beta, _ in none)


@pytest.mark.parametrize(
    ("rule", "increment", "kept"),
    [
        ("auto", 0.5, 2),  # three beams over 1 rad: a forward depth row, one-sided
        ("auto", 2.5, 0),  # three beams over 5 rad: a sweep
        ("always", 2.5, 2),
        ("never", 0.5, 0),
    ],
)
def test_no_return_beams_are_scored_by_the_rule_and_never_by_amcl(setting, rule, increment, kept):
    """nav2 amcl's likelihood field skips max-range beams; VLM-GLoc and FCS-MCL check their rays as
    ``range_model.no_returns`` says (auto: one-sided scans only)."""
    occupancy, smap, _ = setting
    config = preset("lab", range_model={"no_returns": rule})
    scan = Scan(angle_min=0.0, angle_increment=increment, range_min=0.1, range_max=4.0, ranges=[1.0, None, 4.0])
    for method, expected in (("amcl", 0), ("vlmgloc", kept), ("fcs", kept)):
        localizer = make_localizer(method, occupancy, smap, config, np.random.default_rng(0))
        assert localizer.prepare_scan(scan).n_free == expected, method
