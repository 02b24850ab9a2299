"""Presets from the paper's Appendix A, YAML overrides, and clear errors."""

from __future__ import annotations

import pytest
import yaml
from pydantic import BaseModel, Field

from vlmgloc.config import Config, load_config, preset, save_config
from vlmgloc.errors import ConfigError


def test_paper_presets_carry_the_paper_values():
    lab = preset("paper-lab")
    assert (lab.semantic_map.heading_bins, lab.semantic_map.default_max_range_m) == (24, 10.0)
    assert lab.semantic_map.min_observations == 3 and lab.semantic.top_k == 400
    assert lab.semantic.range_mode == "rerank" and lab.semantic.rerank_top_k == 10
    assert lab.semantic.beta_after == 0.0 and lab.semantic.range_log_cap is None  # the lab headline setting
    grocery = preset("paper-grocery")
    assert (grocery.semantic_map.heading_bins, grocery.semantic_map.default_max_range_m) == (8, 6.0)
    assert grocery.semantic.beta_after == 0.10 and grocery.semantic.range_log_cap == 0.5
    for cfg in (lab, grocery):
        assert cfg.motion.alphas == (0.05, 0.02, 0.02, 0.01)
        assert (cfg.particles.min_particles, cfg.particles.max_particles) == (200, 1500)
        assert cfg.range_model.sigma_hit == 0.30 and cfg.estimate.dbscan_eps == 1.0
        assert cfg.semantic.temperature == 10.0 and cfg.semantic.semantic_interval == 5
        assert (cfg.semantic.seed_sigma_xy_m, cfg.semantic.seed_sigma_theta_rad) == (0.30, 0.16)
        assert cfg.semantic.convergence_spread_m == 3.0 and cfg.perception.min_confidence == 0.3
        assert not cfg.recovery.enabled and cfg.estimate.min_mode_weight == 0.3
        # the camera cone is the data's, never a preset's
        assert cfg.semantic_map.fov_deg is None and cfg.semantic_map.max_range_m is None
    ft = lab.finetune
    assert (ft.rank, ft.lora_alpha, ft.lora_dropout, ft.margin, ft.epochs, ft.batch_size, ft.learning_rate) == (
        16,
        32,
        0.1,
        0.5,
        30,
        32,
        2e-5,
    )


def test_recommended_presets_hold_the_pose():
    for name, domain in (("lab", "lab"), ("grocery", "grocery")):
        cfg = preset(name)
        paper = preset(f"paper-{name}")
        assert cfg.domain == paper.domain == domain
        assert cfg.recovery.enabled and cfg.semantic.beta_after > 0.0 and cfg.semantic.range_log_cap is not None
        assert (cfg.recovery.window, cfg.recovery.inject_fraction, cfg.estimate.min_mode_weight) == (3, 0.5, 0.1)
        assert cfg.semantic_map == paper.semantic_map  # the same semantic map serves both operating points
        # our confidence checks: on here, off at the paper's operating point (the state only, never the pose)
        assert cfg.estimate.max_see_through == 0.4 and paper.estimate.max_see_through is None
        assert cfg.recovery.dispute_gap is not None and paper.recovery.dispute_gap is None
        assert cfg.semantic_map.fov_deg is None and cfg.semantic_map.max_range_m is None


def test_bare_config_is_the_recommended_lab_preset():
    assert Config() == preset("lab")
    assert load_config() == preset("lab")


def test_yaml_override_and_round_trip(tmp_path):
    path = tmp_path / "my.yaml"
    path.write_text("preset: grocery\nparticles:\n  max_particles: 3000\nrecovery:\n  enabled: true\n")
    cfg = load_config(path=path, overrides={"semantic": {"top_k": 50}})
    assert cfg.preset == "grocery" and cfg.particles.max_particles == 3000 and cfg.recovery.enabled
    assert cfg.semantic.top_k == 50 and cfg.semantic_map.heading_bins == 8
    saved = save_config(cfg, tmp_path / "out" / "config.yaml")
    assert Config.model_validate(yaml.safe_load(saved.read_text())) == cfg
    assert load_config(path=saved) == cfg


@pytest.mark.parametrize(
    "text, message",
    [
        ("particles:\n  max_particles: -5\n", "particles.max_particles"),
        ("particles:\n  max_particle: 5\n", "max_particle"),
        ("- a\n- b\n", "must be a mapping"),
        ("preset: kitchen\n", "unknown preset"),
        ("particles: [1,\n", "not valid YAML"),
        (
            "estimate:\n  covariance_floor_xy_m: 0.4\n",
            "covariance_floor_xy_m 0.4 m alone gives a 95 % ellipse of 0.98 m",
        ),
    ],
)
def test_bad_config_files(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path=path)
    assert "bad.yaml" in str(info.value)


def test_a_covariance_floor_wider_than_the_converged_ellipse_is_refused_unless_the_bound_is_off():
    """0.33 m gives a 95 % reach of 2.448 x 0.33 = 0.81 m, past the 0.8 m bound; 0.32 m (0.78 m) is under it."""
    with pytest.raises(ConfigError, match="max_converged_ellipse_m 0.8 m"):
        preset("grocery", estimate={"covariance_floor_xy_m": 0.33})
    assert preset("grocery", estimate={"covariance_floor_xy_m": 0.32}).estimate.covariance_floor_xy_m == 0.32
    off = preset("grocery", estimate={"covariance_floor_xy_m": 0.5, "max_converged_ellipse_m": None})
    assert off.estimate.max_converged_ellipse_m is None


def test_unknown_preset_name():
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("office")


def test_switch_preset_keeps_user_overrides():
    from vlmgloc.config import switch_preset

    mine = preset("lab", particles={"max_particles": 300}, encoder={"model": "hashing"})
    paper = switch_preset(mine, "paper-lab")
    assert paper.preset == "paper-lab" and not paper.recovery.enabled and paper.semantic.beta_after == 0.0
    assert paper.particles.max_particles == 300 and paper.encoder.model == "hashing"
    assert switch_preset(paper, "lab") == mine
    grocery = switch_preset(preset("paper-grocery", semantic={"top_k": 50}), "grocery")
    assert grocery == preset("grocery", semantic={"top_k": 50})


def test_old_amcl_keys_still_load_with_one_warning_each(tmp_path, caplog):
    """Config files written before the amcl and gate sections keep working: each old key is moved to its
    new place with a one-line warning that names the file."""
    from vlmgloc.config import DEPRECATED_KEYS

    path = tmp_path / "old.yaml"
    path.write_text(
        "range_model:\n  amcl_aggregation: product\n  amcl_update_min_d_m: 0.5\n  amcl_update_min_a_rad: 0.3\n"
        "  sigma_hit: 0.25\nrecovery:\n  alpha_slow: 0.002\n  alpha_fast: 0.2\n  window: 4\n"
    )
    with caplog.at_level("WARNING", logger="vlmgloc.config"):
        cfg = load_config("grocery", path=path)
    assert (cfg.amcl.aggregation, cfg.gate.amcl_update_min_d, cfg.gate.amcl_update_min_a) == ("product", 0.5, 0.3)
    assert (cfg.amcl.alpha_slow, cfg.amcl.alpha_fast) == (0.002, 0.2)
    assert cfg.range_model.sigma_hit == 0.25 and cfg.recovery.window == 4  # the rest is untouched
    warnings = [r.getMessage() for r in caplog.records if "deprecated" in r.getMessage()]
    assert len(warnings) == len(DEPRECATED_KEYS) and all("old.yaml" in w and "\n" not in w for w in warnings)
    assert "range_model.amcl_aggregation is deprecated, use amcl.aggregation" in warnings[0]
    assert load_config("grocery", path=path) == preset(
        "grocery",
        range_model={"sigma_hit": 0.25},
        recovery={"window": 4},
        amcl={"aggregation": "product", "alpha_slow": 0.002, "alpha_fast": 0.2},
        gate={"amcl_update_min_d": 0.5, "amcl_update_min_a": 0.3},
    )
    # the library accepts them too (Config built from a dict), and a saved config uses the new names only
    assert Config.model_validate({"recovery": {"alpha_slow": 0.003}}).amcl.alpha_slow == 0.003
    saved = yaml.safe_load(save_config(cfg, tmp_path / "new.yaml").read_text())
    assert "amcl_aggregation" not in saved["range_model"] and "alpha_slow" not in saved["recovery"]


def test_an_old_and_a_new_key_for_one_setting_must_agree(tmp_path):
    path = tmp_path / "both.yaml"
    path.write_text("recovery:\n  alpha_slow: 0.002\namcl:\n  alpha_slow: 0.004\n")
    with pytest.raises(ConfigError, match="recovery.alpha_slow .* and amcl.alpha_slow .* are one setting") as info:
        load_config(path=path)
    assert "both.yaml" in str(info.value)
    path.write_text("recovery:\n  alpha_slow: 0.004\namcl:\n  alpha_slow: 0.004\n")
    assert load_config(path=path).amcl.alpha_slow == 0.004


def undescribed_fields(model: type[BaseModel], prefix: str = "") -> list[str]:
    """Dotted names of the fields of ``model`` and its nested sections that have no description."""
    missing = []
    for name, field in model.model_fields.items():
        if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
            missing += undescribed_fields(field.annotation, f"{prefix}{name}.")
        elif not (field.description or "").strip():
            missing.append(prefix + name)
    return missing


def test_every_config_field_says_what_it_is():
    """A user reading a config YAML (or the JSON schema) learns from its description what each field does."""
    assert undescribed_fields(Config) == []

    class Section(BaseModel):
        described: int = Field(1, description="a number")
        bare: int = 2

    class Outer(BaseModel):
        inner: Section = Field(default_factory=Section, description="a section")

    assert undescribed_fields(Outer) == ["inner.bare"]  # the check itself finds a bare field


def test_localization_results_carry_the_fine_tuning_section_only_with_a_fine_tuned_encoder(tmp_path):
    """Training knobs played no part in a run with the stock encoder: its config.yaml and results.json
    config leave them out (and still load, to the defaults); a run with an adapter keeps them; an adapter
    folder's own record (``full``) always has them."""
    tuned = load_config("lab", overrides={"finetune": {"epochs": 3}})
    stock = yaml.safe_load(save_config(tuned, tmp_path / "stock.yaml").read_text())
    assert "finetune" not in stock and "finetune" not in tuned.result_dict()
    assert set(stock) == set(tuned.to_dict()) - {"finetune"}
    assert load_config(path=tmp_path / "stock.yaml").finetune == Config().finetune
    with_adapter = tuned.model_copy(deep=True)
    with_adapter.encoder.adapter = str(tmp_path / "adapter")
    assert yaml.safe_load(save_config(with_adapter, tmp_path / "tuned.yaml").read_text())["finetune"]["epochs"] == 3
    assert yaml.safe_load(save_config(tuned, tmp_path / "full.yaml", full=True).read_text())["finetune"]["epochs"] == 3
