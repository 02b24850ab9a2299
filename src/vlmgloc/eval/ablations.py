"""The paper's ablations (Table 4) and our recovery switch, as named configuration variants.

An ablation is a set of config overrides on top of the evaluation's baseline configuration, run for
VLM-GLoc only, and compared against a reference variant. Variants that change map-side settings
(perception, semantic map, encoder) need their own semantic map; the others reuse the baseline map.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from vlmgloc.config import Config, deep_merge
from vlmgloc.errors import ConfigError

__all__ = [
    "BASELINE",
    "PAPER",
    "PAPER_METHOD",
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
