"""`vlmgloc evaluate DATASET`: the paper's evaluation (methods x trajectories x seeds) with its tables."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import typer

if TYPE_CHECKING:
    from rich.console import Console

__all__ = ["register", "print_results"]


def _split(value: str | None) -> list[str]:
    return [v.strip() for v in (value or "").split(",") if v.strip()]


def print_results(results: dict[str, Any], title: str | None = None, console: Console | None = None) -> None:
    """Print the Table 1/2 layout (and the ablations, if any) with rich (not cut at 80 columns when piped)."""
    from rich.table import Table

    from vlmgloc.eval.report import format_pct, kidnap_table, method_table
    from vlmgloc.terminal import output_console

    console = console or output_console()
    header, rows = method_table(results)
    dataset = results["dataset"]
    table = Table(*header, title=title or f"{dataset.get('name')} ({dataset.get('domain')})", title_justify="left")
    for row in rows:
        table.add_row(*row)
    console.print(table)
    ablations = [(name, a) for name, a in results["ablations"].items() if "skipped" in a or a.get("reference")]
    if ablations:
        ab = Table(
            "Ablation",
            "Global %",
            "Reference",
            "Reference %",
            "Relative change",
            title="Ablations (VLM-GLoc)",
            title_justify="left",
        )
        for name, a in ablations:
            if "skipped" in a:
                ab.add_row(name, "skipped", "", "", a["skipped"])
                continue
            change = "n/a" if a["relative_change"] is None else f"{100 * a['relative_change']:+.1f}%"
            ab.add_row(
                name, format_pct(a["global_success"]), a["reference"], format_pct(a["reference_global_success"]), change
            )
        console.print(ab)
    header, rows = kidnap_table(results)
    if rows:
        kidnap = Table(*header, title="Kidnapped robot", title_justify="left")
        for row in rows:
            kidnap.add_row(*row)
        console.print(kidnap)
    hz = results["runtime"].get("pf_hz")
    if hz is not None:
        console.print(f"cached particle filter: {hz:.0f} Hz (VLM-GLoc, per step, one core)")


def evaluate(
    dataset: Path = typer.Argument(..., help="dataset folder (holding dataset.yaml)"),
    out: Path = typer.Option(..., "--out", "-o", help="output folder (rerun into it to resume)"),
    methods: str = typer.Option(
        "vlmgloc,amcl,fcs",
        help="comma-separated: vlmgloc, amcl, fcs (each also runs its paper row unless --no-paper), or a paper row alone: vlmgloc-paper, amcl-paper, fcs-paper",
    ),
    runs: int = typer.Option(5, help="seeds per trajectory"),
    trajectories: int | None = typer.Option(None, help="evaluate the first N test trajectories (default: all)"),
    ablations: str | None = typer.Option(
        None,
        help="comma-separated: retained-blurry, no-perm-tags, frozen-minilm, lora, recovery-on, recovery-off, or 'all'",
    ),
    adapter: Path | None = typer.Option(None, help="LoRA adapter folder (for the lora / frozen-minilm ablation)"),
    preset: str | None = typer.Option(
        None,
        help="lab, grocery (recommended), paper-lab or paper-grocery "
        "(default: the recommended preset of the dataset's domain)",
    ),
    config: Path | None = typer.Option(None, help="YAML config on top of the preset"),
    paper: bool = typer.Option(
        True,
        help="also run each method at the paper's operating point (rows 'VLM-GLoc (paper)', 'AMCL (paper)': "
        "nav2_amcl's defaults, 'FCS-MCL (paper)')",
    ),
    paper_adapter: Path | None = typer.Option(
        None, help="LoRA adapter for VLM-GLoc's paper row (the paper fine-tunes the lab encoder)"
    ),
    workers: int | None = typer.Option(None, help="parallel workers (default: one per core)"),
    executor: str = typer.Option("local", help="local (process pool) or ray (the 'scale' extra)"),
    seed: int = typer.Option(0, help="first seed"),
    tune_fcs: bool = typer.Option(True, help="choose FCS-MCL's likelihood parameters on the mapping sequences first"),
    plots: bool = typer.Option(True, help="draw the figures into OUT/plots"),
    semantic_map: Path | None = typer.Option(
        None,
        "--semantic-map",
        help="use this saved semantic map (vlmgloc build-map) instead of building one into OUT/maps",
    ),
) -> None:
    """Run VLM-GLoc and the baselines on every test trajectory and write results.json, report.md and plots."""
    from vlmgloc.config import load_config
    from vlmgloc.data.dataset import Dataset
    from vlmgloc.errors import VlmGlocError
    from vlmgloc.eval.ablations import ABLATIONS
    from vlmgloc.eval.experiment import EvaluationRequest
    from vlmgloc.eval.experiment import evaluate as run_evaluation
    from vlmgloc.eval.runner import Executor
    from vlmgloc.terminal import output_console

    if executor not in ("local", "ray"):
        raise VlmGlocError(f"unknown executor '{executor}' (choose local or ray)")
    names = _split(ablations)
    if names == ["all"]:
        names = list(ABLATIONS)
    resolved = None
    if config is not None or preset is not None:
        resolved = load_config(preset or Dataset.open(dataset).domain, config)
    request = EvaluationRequest(
        dataset=dataset,
        out_dir=out,
        methods=_split(methods),
        runs=runs,
        trajectories=trajectories,
        ablations=names,
        adapter=None if adapter is None else str(adapter),
        config=resolved,
        workers=workers,
        executor=cast(Executor, executor),
        first_seed=seed,
        tune_fcs=tune_fcs,
        plots=plots,  # checked above
        paper=paper,
        paper_adapter=None if paper_adapter is None else str(paper_adapter),
        semantic_map=semantic_map,
    )
    result = run_evaluation(request)
    console = output_console()
    print_results(result.results, console=console)
    console.print(f"results: {result.results_path}\nreport:  {result.report_path}")
    if result.plots:
        console.print(f"plots:   {out / 'plots'}")
    if result.failures:
        raise VlmGlocError(f"{result.failures} run(s) failed (see the log); rerun the same command to retry them")


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
