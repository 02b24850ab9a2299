"""`vlmgloc demo`: simulate the grocery and lab worlds and reproduce the paper's two result tables."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register"]


def demo(
    out: Path = typer.Option(Path("vlmgloc-demo"), "--out", "-o", help="output folder (rerun into it to reuse steps)"),
    full: bool = typer.Option(
        False,
        "--full",
        help="the paper's protocol (make reproduce): full-size worlds, 20 trajectories x 5 seeds, the LoRA paper row; "
        "default: the newcomer demo (compact worlds, 4 x 2, no LoRA)",
    ),
    ablations: str | None = typer.Option(None, help="also run these ablations (comma-separated, or 'all')"),
    workers: int | None = typer.Option(None, help="parallel workers (default: one per core)"),
    kidnap: bool = typer.Option(True, help="also evaluate a kidnapped-robot set per world"),
    lora: bool | None = typer.Option(
        None, help="fine-tune a LoRA adapter for the lab's paper row (default: on with --full, else off)"
    ),
) -> None:
    """Simulate both worlds, build their semantic maps, run VLM-GLoc (recommended and paper), AMCL and FCS-MCL
    on the test and kidnapped-robot sets, print the tables and write the replay GIFs."""
    from vlmgloc.commands.evaluate import _split, print_results
    from vlmgloc.eval.ablations import ABLATIONS
    from vlmgloc.eval.demo import full_settings, quick_settings, run_demo
    from vlmgloc.terminal import output_console

    names = _split(ablations)
    if names == ["all"]:
        names = list(ABLATIONS)
    import dataclasses

    settings = full_settings(names) if full else quick_settings(names)
    settings = dataclasses.replace(settings, kidnap=kidnap, paper_lora=settings.paper_lora if lora is None else lora)
    console = output_console()
    console.print(
        f"[bold]vlmgloc demo[/]: {settings.trajectories} trajectories x {settings.runs} seeds x "
        f"{len(settings.methods)} methods per world, into {out}"
    )
    result = run_demo(out, settings, workers=workers)
    titles = {
        "grocery": "Grocery store (simulated), cf. the paper's Table 2",
        "lab": "Lab one month after mapping (simulated), cf. the paper's Table 1",
        "grocery-kidnap": "Grocery store, kidnapped robot (simulated)",
        "lab-kidnap": "Lab one month after mapping, kidnapped robot (simulated)",
    }
    for domain, evaluation in result.evaluations.items():
        console.print()
        print_results(evaluation.results, title=titles.get(domain), console=console)
        console.print(f"report: {evaluation.report_path}   plots: {evaluation.report_path.parent / 'plots'}")
    console.print(f"\nsummary: {result.summary_path}  ({result.seconds / 60:.1f} min)")
    console.print("These numbers come from the simulator, not from the paper's real store and lab.")
    failures = sum(e.failures for e in result.evaluations.values())
    if failures:
        from vlmgloc.errors import VlmGlocError

        raise VlmGlocError(f"{failures} run(s) failed (see the log); rerun the same command to retry them")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
