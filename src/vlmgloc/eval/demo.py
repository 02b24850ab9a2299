"""The one-command demo: simulate both worlds, build their semantic maps, evaluate the three methods.

Everything ships with the package (simulator, packaged MiniLM): no network, no API key. Each step is
reused when the demo is rerun into the same folder (datasets by their recorded settings, maps and
observation caches by their keys, runs by their records).
"""

from __future__ import annotations

import json
import logging
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from vlmgloc.eval.experiment import METHODS, EvaluationRequest, EvaluationResult, evaluate
from vlmgloc.eval.runner import atomic_write_text

__all__ = ["DemoSettings", "DemoResult", "DOMAINS", "full_settings", "quick_settings", "run_demo", "simulate_once"]

log = logging.getLogger(__name__)

DOMAINS = ("grocery", "lab")
_SIM_SEEDS = {"grocery": 1, "lab": 2}


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of one demo run (the paper: 20 trajectories x 5 seeds per world)."""

    trajectories: int = 20
    runs: int = 5
    methods: tuple[str, ...] = METHODS
    ablations: tuple[str, ...] = ()
    domains: tuple[str, ...] = DOMAINS


def full_settings(ablations: Sequence[str] = ()) -> DemoSettings:
    return DemoSettings(ablations=tuple(ablations))


def quick_settings(ablations: Sequence[str] = ()) -> DemoSettings:
    """A few-minute version: fewer trajectories and seeds, same worlds."""
    return DemoSettings(trajectories=6, runs=2, ablations=tuple(ablations))


@dataclass
class DemoResult:
    out_dir: Path
    evaluations: dict[str, EvaluationResult] = field(default_factory=dict)
    seconds: float = 0.0
    summary_path: Path | None = None


def simulate_once(domain: str, folder: Path, trajectories: int) -> Path:
    """Simulate ``domain`` into ``folder`` unless a dataset made with the same settings is already there.

    The month-later change is on for the lab (the paper's lab test runs were recorded a month after mapping).
    """
    from vlmgloc.sim import simulate

    settings = {"domain": domain, "seed": _SIM_SEEDS[domain], "n_trajectories": trajectories,
                "months_later": domain == "lab"}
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
    simulate(domain, folder, seed=settings["seed"], n_trajectories=trajectories,
             months_later=settings["months_later"])
    atomic_write_text(marker, json.dumps(settings))
    log.info("simulated %s in %.1f s", domain, time.perf_counter() - started)
    return folder


def run_demo(out_dir: str | Path, settings: DemoSettings, workers: int | None = None,
             progress: bool = True) -> DemoResult:
    """Simulate, map and evaluate each domain into ``out_dir/<domain>``; write ``out_dir/summary.md``."""
    from vlmgloc.eval.report import render_report

    out = Path(out_dir)
    started = time.perf_counter()
    result = DemoResult(out)
    for domain in settings.domains:
        # The simulator always writes the paper's 20 test trajectories; --quick evaluates fewer of them.
        dataset = simulate_once(domain, out / "datasets" / domain, max(settings.trajectories, 20))
        result.evaluations[domain] = evaluate(EvaluationRequest(
            dataset=dataset, out_dir=out / domain, methods=settings.methods, runs=settings.runs,
            trajectories=settings.trajectories, ablations=settings.ablations, workers=workers, progress=progress))
    result.seconds = time.perf_counter() - started
    sections = ["# vlmgloc demo", "",
                "Numbers measured on the simulator's grocery and lab worlds (lab: month-later change on), "
                "not on the paper's real store and lab.", "",
                f"Total wall time: {result.seconds:.0f} s ({settings.trajectories} trajectories x {settings.runs} "
                "seeds per world).", ""]
    for domain, evaluation in result.evaluations.items():
        body = render_report(evaluation.results, {t: f"{domain}/{p.relative_to(out / domain)}"
                                                  for t, p in evaluation.plots.items()})
        sections += [re.sub(r"^(#+) ", r"#\1 ", body, flags=re.MULTILINE), ""]
    result.summary_path = atomic_write_text(out / "summary.md", "\n".join(sections))
    return result
