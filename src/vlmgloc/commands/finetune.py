"""`vlmgloc finetune DATASET --out ADAPTER`: LoRA triplet fine-tuning of the encoder on the mapping run."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register", "finetune_command"]


def finetune_command(
    dataset: Path = typer.Argument(..., help="dataset folder (mapping sequences with gt poses and VLM annotations)"),
    out: Path = typer.Option(..., "--out", help="adapter folder to write (peft files + manifest.json)"),
    preset: str | None = typer.Option(None, "--preset", help="lab or grocery (default: the dataset's domain)"),
    config_file: Path | None = typer.Option(None, "--config", help="YAML overriding the preset"),
    epochs: int | None = typer.Option(None, "--epochs", min=1, help="training epochs (paper: 30)"),
    max_steps: int | None = typer.Option(None, "--max-steps", min=1, help="stop after this many optimizer steps"),
    max_triplets: int | None = typer.Option(None, "--max-triplets", min=1, help="cap on training triplets"),
    learning_rate: float | None = typer.Option(None, "--lr", help="learning rate (paper: 2e-5)"),
    threads: int | None = typer.Option(None, "--threads", min=1, help="torch CPU threads while training"),
    seed: int | None = typer.Option(None, "--seed", help="seed of the split, mining and training"),
    semantic_map: Path | None = typer.Option(
        None, "--map", help="reuse a semantic map folder of this dataset (else one is built with the frozen encoder)"
    ),
    test_eval: bool = typer.Option(
        True, "--test-eval/--no-test-eval", help="also measure retrieval on the test sequences' annotations"
    ),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="show progress bars"),
) -> None:
    """Train a LoRA adapter for MiniLM with quasi-static augmented triplets; print held-out retrieval, frozen vs tuned."""
    from rich.console import Console

    from vlmgloc.config import load_config, save_config
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.finetune import finetune

    console = Console()
    data = Dataset.open(dataset)
    overrides = {
        key: value
        for key, value in {
            "epochs": epochs,
            "max_steps": max_steps,
            "max_triplets": max_triplets,
            "learning_rate": learning_rate,
            "torch_threads": threads,
            "seed": seed,
        }.items()
        if value is not None
    }
    config = load_config(preset or data.domain, config_file, {"finetune": overrides} if overrides else None)
    loaded_map = None
    if semantic_map is not None:
        from vlmgloc.semantic.semantic_map import SemanticMap

        loaded_map = SemanticMap.load(semantic_map, occupancy_map=data.map)
    result = finetune(
        dataset,
        out,
        config,
        semantic_map=loaded_map,
        progress=progress,
        evaluate_test=test_eval,
        report=lambda line: console.print(line, highlight=False, markup=False),
    )
    save_config(config, result.adapter / "config.yaml", full=True)


def register(app: typer.Typer) -> None:
    app.command("finetune")(finetune_command)
