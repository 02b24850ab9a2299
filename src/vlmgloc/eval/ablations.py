"""The paper's ablations (Table 4), our recovery switch, and the paper's operating point of every
method, as named configuration variants.

An ablation is a set of config overrides on top of the evaluation's baseline configuration, run for
VLM-GLoc only, and compared against a reference variant. Variants that change map-side settings
(perception, semantic map, encoder) need their own semantic map; the others reuse the baseline map.

The paper rows (:data:`PAPER_VARIANTS`) run each method at the paper's operating point:
``vlmgloc-paper`` the ``paper-<domain>`` preset, ``amcl-paper`` nav2_amcl's shipped defaults
(:data:`NAV2_AMCL_DEFAULTS`) on it, ``fcs-paper`` FCS-MCL on the paper preset with the paper preset's own
range schedule (:func:`paper_method_config`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

from vlmgloc.categories import EvaluatedMethod, Method
from vlmgloc.config import Config, deep_merge
from vlmgloc.errors import ConfigError

__all__ = [
    "BASELINE",
    "PAPER",
    "PAPER_METHOD",
    "PAPER_VARIANTS",
    "NAV2_AMCL_DEFAULTS",
    "paper_method_config",
    "row_runs",
    "Ablation",
    "ABLATIONS",
    "MAP_SIDE_SECTIONS",
    "RESULT_NEUTRAL",
    "result_settings",
    "VariantPlan",
    "resolve_ablations",
    "map_side_settings",
]

log = logging.getLogger(__name__)

BASELINE = "baseline"
PAPER = "paper"
PAPER_METHOD = "vlmgloc-paper"
"""The variant running VLM-GLoc at the paper's operating point (``paper-<domain>``), reported as the
row ``vlmgloc-paper`` ("VLM-GLoc (paper)") beside the recommended ``vlmgloc``."""
PAPER_VARIANTS: dict[EvaluatedMethod, str] = {
    EvaluatedMethod.VLMGLOC_PAPER: PAPER,
    EvaluatedMethod.AMCL_PAPER: "paper-amcl",
    EvaluatedMethod.FCS_PAPER: "paper-fcs",
}
"""The variant whose runs make each paper row (its method's runs of that variant)."""

NAV2_AMCL_DEFAULTS: dict[str, Any] = {
    "range_model": {
        "field": "obstacle",  # laser_model_type: likelihood_field (the classic field)
        "sigma_hit": 0.2,
        "z_hit": 0.5,
        "z_rand": 0.5,
        "max_beams": 60,
        "max_distance_m": 2.0,  # laser_likelihood_max_dist
        "beam_skip": False,  # do_beamskip
    },
    "particles": {
        "max_particles": 2000,
        "min_particles": 500,
        "initial_particles": None,  # amcl starts global localization with max_particles
        "kld_epsilon": 0.05,  # pf_err
        "kld_delta": 0.01,  # pf_z 0.99
        "kld_bin_xy_m": 0.5,  # pf_kdtree's cell size
        "kld_bin_theta_rad": math.radians(10.0),
        "resample_ess_ratio": 0.999999,  # resample_interval 1: at every filter step (see docs)
    },
    "amcl": {
        "aggregation": "cubed_sum",  # likelihood_field_model.cpp: p = 1 + sum pz^3
        "alpha_slow": 0.0,  # recovery_alpha_slow / _fast 0: no random-particle injection
        "alpha_fast": 0.0,
    },
    "gate": {"amcl_update_min_d": 0.25, "amcl_update_min_a": 0.2},  # update_min_d / update_min_a
}
"""nav2_amcl's shipped parameter defaults (``amcl_node.cpp``, ros-navigation/navigation2 at a3a9704),
as our settings. The odometry noise (``motion``) stays the run's: it describes the robot, not amcl."""


def paper_method_config(row: EvaluatedMethod, paper_config: Config) -> Config:
    """The configuration of a paper row, given the run's configuration at the ``paper-<domain>`` preset.

    * ``vlmgloc-paper``: that configuration (Appendix A).
    * ``amcl-paper``: nav2_amcl's defaults on it (:data:`NAV2_AMCL_DEFAULTS`): the paper's AMCL "uses range
      likelihoods and odometry only" and names nav2_amcl, so the shipped amcl is its stock form.
    * ``fcs-paper``: FCS-MCL with the paper preset's range schedule (convergence spread, beta before and
      after, cap): in the lab, no online range weighting (the lab headline's beta = 0; FCS has no semantic
      candidates for the lidar to rerank), in the grocery store beta 0.10 after convergence, capped at 0.5.
    """
    if row not in PAPER_VARIANTS:
        raise ConfigError(f"'{row}' is not a paper row (choose from {', '.join(PAPER_VARIANTS)})")
    if row.method == Method.AMCL:
        return Config.model_validate(deep_merge(paper_config.to_dict(), NAV2_AMCL_DEFAULTS))
    if row.method == Method.FCS:
        semantic = paper_config.semantic
        schedule = {
            "convergence_spread_m": semantic.convergence_spread_m,
            "beta_before": semantic.beta_before,
            "beta_after": semantic.beta_after,
            "range_log_cap": semantic.range_log_cap,
        }
        return Config.model_validate(deep_merge(paper_config.to_dict(), {"fcs": schedule}))
    return paper_config


def row_runs(row: str) -> tuple[str, str]:
    """``(variant, method)`` of the runs that make the row ``row`` of an evaluation."""
    evaluated = EvaluatedMethod(row)
    return (PAPER_VARIANTS[evaluated], evaluated.method.value) if evaluated.paper else (BASELINE, evaluated.value)


MAP_SIDE_SECTIONS = ("perception", "semantic_map", "encoder")
RESULT_NEUTRAL: dict[str, set[str]] = {"encoder": {"batch_size", "device", "embedding_cache"}}


@dataclass(frozen=True)
class Ablation:
    """A named condition: ``overrides`` on the baseline config, compared with ``reference``.

    ``domain`` is the paper's domain for it (``None``: any); ``partner`` is the other half of a pair
    (requesting one runs both); ``needs_adapter`` marks variants that use ``--adapter``.
    """

    name: str
    label: str
    overrides: dict[str, Any]
    reference: str | None
    domain: str | None = None
    partner: str | None = None
    needs_adapter: bool = False
    paper_relative_change: float | None = None


ABLATIONS: dict[str, Ablation] = {
    a.name: a
    for a in (
        Ablation(
            "retained-blurry",
            "Retained blurry crops (quality filtering off)",
            {"perception": {"drop_blurry": False}},
            BASELINE,
            domain="grocery",
            paper_relative_change=-0.29,
        ),
        Ablation(
            "no-perm-tags",
            "Removed permanence tags (permanence reasoning off)",
            {"perception": {"include_perm_tags": False}},
            BASELINE,
            domain="lab",
            paper_relative_change=-0.08,
        ),
        Ablation(
            "frozen-minilm",
            "Frozen MiniLM vs LoRA with augmentation",
            {"encoder": {"adapter": None}},
            "lora",
            domain="lab",
            partner="lora",
            needs_adapter=True,
            paper_relative_change=-0.1875,
        ),
        Ablation(
            "lora",
            "LoRA adapter with augmentation",
            {},
            None,
            domain="lab",
            partner="frozen-minilm",
            needs_adapter=True,
        ),
        Ablation(
            "recovery-on",
            "Recovery on vs off (beyond the paper)",
            {"recovery": {"enabled": True}},
            "recovery-off",
            partner="recovery-off",
        ),
        Ablation("recovery-off", "Recovery off", {"recovery": {"enabled": False}}, None, partner="recovery-on"),
    )
}


def result_settings(config: Config) -> dict[str, Any]:
    """The resolved config minus what never changes a number: where/how fast things are computed
    (:data:`RESULT_NEUTRAL`) and the offline fine-tuning section. Run and cache keys hash this."""
    data = config.to_dict()
    data.pop("finetune", None)
    for section, keys in RESULT_NEUTRAL.items():
        data[section] = {k: v for k, v in data.get(section, {}).items() if k not in keys}
    return data


def map_side_settings(config: Config) -> dict[str, Any]:
    """The settings a semantic map depends on (two configs with equal values share one map: the paper
    and recommended presets of a domain differ only online, so they share theirs)."""
    data = result_settings(config)
    return {"domain": config.domain, **{k: data[k] for k in MAP_SIDE_SECTIONS}}


@dataclass
class VariantPlan:
    """The configurations one evaluation runs: baseline plus the requested ablations."""

    configs: dict[str, Config]
    ablations: list[str]
    skipped: dict[str, str] = field(default_factory=dict)
    aliases: dict[str, str] = field(default_factory=dict)

    def canonical(self, variant: str) -> str:
        """The variant whose runs stand for ``variant`` (itself unless its config equals an earlier one)."""
        return self.aliases.get(variant, variant)


def resolve_ablations(names: list[str], baseline: Config, domain: str, adapter: str | None = None) -> VariantPlan:
    """Turn ablation names into configs: add pair partners, skip (with a logged note) what cannot run.

    Variants whose resolved config equals another one's are aliases: they reuse its runs.
    """
    unknown = [n for n in names if n not in ABLATIONS]
    if unknown:
        raise ConfigError(f"unknown ablation(s) {', '.join(unknown)} (choose from {', '.join(ABLATIONS)})")
    adapter = adapter or baseline.encoder.adapter
    wanted: list[str] = []
    for name in names:
        for member in (name, ABLATIONS[name].partner):
            if member is not None and member not in wanted:
                wanted.append(member)
    plan = VariantPlan(configs={BASELINE: baseline}, ablations=[])
    base_data = baseline.to_dict()
    for name in wanted:
        ablation = ABLATIONS[name]
        if ablation.domain is not None and ablation.domain != domain:
            plan.skipped[name] = f"a {ablation.domain} ablation in the paper; this dataset is {domain}"
        elif ablation.needs_adapter and adapter is None:
            plan.skipped[name] = "needs a LoRA adapter: pass --adapter PATH (made by `vlmgloc finetune`)"
        if name in plan.skipped:
            log.info("skipping ablation %s: %s", name, plan.skipped[name])
            continue
        overrides = dict(ablation.overrides)
        if name == "lora":
            overrides = {"encoder": {"adapter": str(adapter)}}
        config = Config.model_validate(deep_merge(base_data, overrides))
        plan.configs[name] = config
        plan.ablations.append(name)
        for other, other_config in plan.configs.items():
            if other != name and other_config == config:
                plan.aliases[name] = plan.canonical(other)
                break
    for name in list(plan.ablations):
        reference = ABLATIONS[name].reference
        if reference is not None and reference in plan.skipped:
            plan.skipped[name] = f"its reference '{reference}' was skipped"
            plan.ablations.remove(name)
            plan.configs.pop(name, None)
    return plan
