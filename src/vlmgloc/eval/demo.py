"""The one-command demo: simulate both worlds, build their semantic maps, evaluate the methods.

Per world: the test trajectories (lab: after a month-later change) and a kidnapped-robot set, each
evaluated with VLM-GLoc at the recommended settings, VLM-GLoc at the paper's ("VLM-GLoc (paper)"; for
the lab with a LoRA adapter fine-tuned on the mapping run, as the paper does), AMCL and FCS-MCL.
Everything ships with the package (simulator, packaged MiniLM): no network, no API key. Each step is
reused when the demo is rerun into the same folder (datasets by their recorded settings, the adapter by
the mapping data's hash, maps and observation caches by their keys, runs by their records).
"""

from __future__ import annotations

import importlib.util
import json
import logging
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vlmgloc.categories import Domain
from vlmgloc.eval.experiment import METHODS, EvaluationRequest, EvaluationResult, evaluate
from vlmgloc.jsonio import atomic_write_text
from vlmgloc.viz.demo_replay import write_demo_replay

__all__ = [
    "DemoSettings",
    "DemoResult",
    "DOMAINS",
    "full_settings",
    "quick_settings",
    "run_demo",
    "simulate_once",
    "adapter_once",
]

log = logging.getLogger(__name__)

DOMAINS = (Domain.GROCERY, Domain.LAB)
"""The demo runs grocery first."""
_SIM_SEEDS = {"grocery": 1, "lab": 2}


COMPACT_WORLDS: dict[str, dict[str, Any]] = {
    "lab": {
        "lab": {"width_m": 12.0, "n_rooms": 2, "n_cubicle_blocks": 2, "cubicles_per_column": 2},
        "kidnap": {"min_distance_m": 5.0},
    },
    "grocery": {"grocery": {"width_m": 14.0, "n_gondolas": 3}, "kidnap": {"min_distance_m": 5.0}},
}
"""Simulator overrides of the newcomer demo: a two-room lab with 8 identical cubicles and a store with
3 identical gondolas (full size: 24 cubicles, 7 gondolas), so both maps encode in minutes on 2 cores;
the kidnapped robot lands >= 5 m away (full size: 8 m, which the 12 m lab cannot always offer)."""


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of one demo run (the paper: full-size worlds, 20 trajectories x 5 seeds per world, LoRA)."""

    trajectories: int = 20
    runs: int = 5
    methods: tuple[str, ...] = METHODS
    ablations: tuple[str, ...] = ()
    domains: tuple[str, ...] = DOMAINS
    kidnap: bool = True
    kidnap_trajectories: int | None = None
    """Trajectories of each kidnapped-robot set (None: ``trajectories``)."""
    paper_lora: bool = True
    compact: bool = False
    """Simulate the :data:`COMPACT_WORLDS` instead of the full-size ones."""


def full_settings(ablations: Sequence[str] = ()) -> DemoSettings:
    """The paper's protocol (``make reproduce``): full-size worlds, 20 x 5 per row, the LoRA paper row."""
    return DemoSettings(ablations=tuple(ablations))


def quick_settings(ablations: Sequence[str] = ()) -> DemoSettings:
    """The newcomer demo (``make demo``): compact worlds, 4 trajectories x 2 seeds, a 3-trajectory kidnap
    set, every method and the paper row (frozen encoder: the LoRA training is the full protocol's)."""
    return DemoSettings(
        trajectories=4, runs=2, ablations=tuple(ablations), kidnap_trajectories=3, paper_lora=False, compact=True
    )


@dataclass
class DemoResult:
    out_dir: Path
    evaluations: dict[str, EvaluationResult] = field(default_factory=dict)
    seconds: float = 0.0
    set_seconds: dict[str, float] = field(default_factory=dict)
    summary_path: Path | None = None


def simulate_once(
    domain: str, folder: Path, trajectories: int, kidnap: bool = False, world: dict[str, Any] | None = None
) -> Path:
    """Simulate ``domain`` into ``folder`` unless a dataset made with the same settings is already there.

    The month-later change is on for the lab (the paper's lab test runs were recorded a month after mapping).
    ``world`` holds simulator config overrides (:data:`COMPACT_WORLDS`).
    """
    from vlmgloc.sim import simulate
    from vlmgloc.sim.config import default_sim_config

    seed, months_later = _SIM_SEEDS[domain], domain == Domain.LAB
    settings: dict[str, Any] = {
        "domain": domain,
        "seed": seed,
        "n_trajectories": trajectories,
        "months_later": months_later,
        "kidnap": kidnap,
    }
    if world:
        settings["world"] = world
    marker = folder / "demo-simulation.json"
    if marker.is_file() and (folder / "dataset.yaml").is_file():
        try:
            if json.loads(marker.read_text()) == settings:
                log.info("reusing simulated %s dataset in %s", domain, folder)
                return folder
        except json.JSONDecodeError:
            pass
    log.info("simulating the %s world into %s", domain, folder)
    started = time.perf_counter()
    config = default_sim_config(domain, **(world or {}))
    simulate(
        domain,
        folder,
        seed=seed,
        n_trajectories=trajectories,
        months_later=months_later,
        kidnap=kidnap,
        config=config,
        progress=False,
    )
    atomic_write_text(marker, json.dumps(settings))
    log.info("simulated %s in %.1f s", domain, time.perf_counter() - started)
    return folder


def adapter_once(dataset: Path, folder: Path, progress: bool = True) -> Path:
    """A LoRA adapter fine-tuned on ``dataset``'s mapping run with the preset's (the paper's) training
    settings, reused while the mapping data and those settings are unchanged (manifest ``data_hash``)."""
    from vlmgloc.config import load_config
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.finetune import MANIFEST_NAME, dataset_hash, finetune

    data = Dataset.open(dataset)
    config = load_config(data.domain)
    wanted = config.finetune.model_dump(mode="json")
    manifest_path = folder / MANIFEST_NAME
    if manifest_path.is_file():
        try:
            manifest = json.loads(manifest_path.read_text())
            if manifest["dataset"]["data_hash"] == dataset_hash(data) and manifest["finetune"] == wanted:
                log.info("reusing the LoRA adapter in %s", folder)
                return folder
        except (json.JSONDecodeError, KeyError, TypeError):
            pass
    log.info("fine-tuning a LoRA adapter on the %s mapping run into %s", data.domain, folder)
    started = time.perf_counter()
    finetune(dataset, folder, config, progress=progress, evaluate_test=False)
    log.info("LoRA adapter trained in %.1f s", time.perf_counter() - started)
    return folder


def _world_line(settings: DemoSettings) -> str:
    if not settings.compact:
        return "full-size worlds: 24 x 14.5 m lab with 24 identical cubicles, 25 x 13 m store with 7 gondolas"
    return "compact worlds: 12 m two-room lab with 8 identical cubicles, 14 m store with 3 gondolas"


def run_demo(
    out_dir: str | Path, settings: DemoSettings, workers: int | None = None, progress: bool = True
) -> DemoResult:
    """Simulate, map and evaluate each domain into ``out_dir/<domain>`` (and its kidnapped-robot set into
    ``out_dir/<domain>-kidnap``); write ``out_dir/summary.md``."""
    from vlmgloc.eval.report import render_report

    out = Path(out_dir)
    started = time.perf_counter()
    result = DemoResult(out)
    for domain in settings.domains:
        world = COMPACT_WORLDS[domain] if settings.compact else None
        dataset = simulate_once(domain, out / "datasets" / domain, settings.trajectories, world=world)
        adapter = None
        if domain == Domain.LAB and settings.paper_lora and "vlmgloc" in settings.methods:
            adapter = str(adapter_once(dataset, out / "adapters" / domain, progress=progress))
        sets = [(domain, dataset, settings.ablations, settings.trajectories)]
        if settings.kidnap:
            kidnapped = settings.kidnap_trajectories or settings.trajectories
            kidnap_set = simulate_once(domain, out / "datasets" / f"{domain}-kidnap", kidnapped, True, world)
            sets.append((f"{domain}-kidnap", kidnap_set, (), kidnapped))
        for name, folder, ablations, trajectories in sets:
            started_set = time.perf_counter()
            result.evaluations[name] = evaluate(
                EvaluationRequest(
                    dataset=folder,
                    out_dir=out / name,
                    methods=settings.methods,
                    runs=settings.runs,
                    trajectories=trajectories,
                    ablations=ablations,
                    paper_adapter=adapter,
                    workers=workers,
                    progress=progress,
                )
            )
            result.set_seconds[name] = time.perf_counter() - started_set
        if "vlmgloc" in settings.methods and importlib.util.find_spec("matplotlib") is not None:  # viz extra
            write_demo_replay(dataset, out / domain, out / f"replay-{domain}.gif")
    result.seconds = time.perf_counter() - started
    sections = [
        "# vlmgloc demo",
        "",
        "Numbers measured on the simulator's grocery and lab worlds (lab: month-later change on), "
        "not on the paper's real store and lab.",
        "",
        f"Total wall time: {result.seconds:.0f} s ({settings.trajectories} trajectories x {settings.runs} "
        f"seeds per world; {_world_line(settings)}); per set: "
        + ", ".join(f"{name} {seconds:.0f} s" for name, seconds in result.set_seconds.items())
        + ".",
        "",
    ]
    if "vlmgloc" in settings.methods and not settings.paper_lora:
        sections += [
            "The lab's VLM-GLoc (paper) row runs the paper's settings with the frozen encoder; the paper fine-tunes "
            "a LoRA adapter on the mapping run (`make reproduce` does).",
            "",
        ]
    for domain, evaluation in result.evaluations.items():
        body = render_report(
            evaluation.results, {t: f"{domain}/{p.relative_to(out / domain)}" for t, p in evaluation.plots.items()}
        )
        sections += [re.sub(r"^(#+) ", r"#\1 ", body, flags=re.MULTILINE), ""]
    result.summary_path = atomic_write_text(out / "summary.md", "\n".join(sections))
    return result
