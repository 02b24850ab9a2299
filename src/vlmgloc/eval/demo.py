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


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of one demo run (the paper: 20 trajectories x 5 seeds per world)."""

    trajectories: int = 20
    runs: int = 5
    methods: tuple[str, ...] = METHODS
    ablations: tuple[str, ...] = ()
    domains: tuple[str, ...] = DOMAINS
    kidnap: bool = True
    paper_lora: bool = True


def full_settings(ablations: Sequence[str] = ()) -> DemoSettings:
    return DemoSettings(ablations=tuple(ablations))


def quick_settings(ablations: Sequence[str] = ()) -> DemoSettings:
    """A few-minute version: fewer trajectories and seeds, same worlds, no LoRA training (the lab's
    paper row then uses the frozen encoder)."""
    return DemoSettings(trajectories=6, runs=2, ablations=tuple(ablations), paper_lora=False)


@dataclass
class DemoResult:
    out_dir: Path
    evaluations: dict[str, EvaluationResult] = field(default_factory=dict)
    seconds: float = 0.0
    summary_path: Path | None = None


def simulate_once(domain: str, folder: Path, trajectories: int, kidnap: bool = False) -> Path:
    """Simulate ``domain`` into ``folder`` unless a dataset made with the same settings is already there.

    The month-later change is on for the lab (the paper's lab test runs were recorded a month after mapping).
    """
    from vlmgloc.sim import simulate

    seed, months_later = _SIM_SEEDS[domain], domain == Domain.LAB
    settings = {
        "domain": domain,
        "seed": seed,
        "n_trajectories": trajectories,
        "months_later": months_later,
        "kidnap": kidnap,
    }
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
    simulate(domain, folder, seed=seed, n_trajectories=trajectories, months_later=months_later, kidnap=kidnap)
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
        # The simulator always writes the paper's 20 test trajectories; --quick evaluates fewer of them.
        simulated = max(settings.trajectories, 20)
        dataset = simulate_once(domain, out / "datasets" / domain, simulated)
        adapter = None
        if domain == Domain.LAB and settings.paper_lora and "vlmgloc" in settings.methods:
            adapter = str(adapter_once(dataset, out / "adapters" / domain, progress=progress))
        sets = [(domain, dataset, settings.ablations)]
        if settings.kidnap:
            kidnap_set = simulate_once(domain, out / "datasets" / f"{domain}-kidnap", simulated, kidnap=True)
            sets.append((f"{domain}-kidnap", kidnap_set, ()))
        for name, folder, ablations in sets:
            result.evaluations[name] = evaluate(
                EvaluationRequest(
                    dataset=folder,
                    out_dir=out / name,
                    methods=settings.methods,
                    runs=settings.runs,
                    trajectories=settings.trajectories,
                    ablations=ablations,
                    paper_adapter=adapter,
                    workers=workers,
                    progress=progress,
                )
            )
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
        "seeds per world).",
        "",
    ]
    for domain, evaluation in result.evaluations.items():
        body = render_report(
            evaluation.results, {t: f"{domain}/{p.relative_to(out / domain)}" for t, p in evaluation.plots.items()}
        )
        sections += [re.sub(r"^(#+) ", r"#\1 ", body, flags=re.MULTILINE), ""]
    result.summary_path = atomic_write_text(out / "summary.md", "\n".join(sections))
    return result
