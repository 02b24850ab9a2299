"""`vlmgloc annotate DATASET --backend gemini|openai|replay`: VLM answers into the dataset's frames."""

from __future__ import annotations

from pathlib import Path

import typer

from vlmgloc.categories import VlmBackendName

__all__ = ["register"]


def annotate(
    dataset: Path = typer.Argument(..., help="dataset folder (holding dataset.yaml)"),
    backend: VlmBackendName = typer.Option(
        ..., "--backend", help="gemini, openai (any OpenAI-compatible server) or replay"
    ),
    sequence: list[str] = typer.Option(None, "--sequence", help="sequence to annotate (repeatable; default: all)"),
    model: str = typer.Option(None, "--model", help="model name (gemini: gemini-3-flash-preview; openai: gpt-4o-mini)"),
    base_url: str = typer.Option(None, "--base-url", help="API endpoint (local server, e.g. http://localhost:8000/v1)"),
    api_key_env: str = typer.Option(
        None,
        "--api-key-env",
        help="environment variable holding the key for a "
        "--base-url server (a provider's own key goes only to that provider)",
    ),
    replay_from: Path = typer.Option(
        None, "--replay-from", help="replay: dataset holding the stored annotations (default: DATASET)"
    ),
    detector_weights: Path = typer.Option(None, "--detector-weights", help="grocery: YOLO detector exported to ONNX"),
    boxes_file: Path = typer.Option(
        None, "--boxes-file", help="grocery: JSON of product boxes per image instead of a detector"
    ),
    conf_threshold: float = typer.Option(0.25, help="detector score threshold"),
    iou_threshold: float = typer.Option(0.45, help="detector NMS IoU threshold"),
    max_concurrency: int = typer.Option(4, "--max-concurrency", min=1, help="requests in flight at once"),
    rpm: float = typer.Option(None, "--rpm", help="requests-per-minute limit (API quota)"),
    cache: Path = typer.Option(
        None, "--cache", help="answer cache (SQLite; default DATASET/.vlmgloc/vlm_cache.sqlite)"
    ),
    prompt_file: Path = typer.Option(None, "--prompt-file", help="prompt replacing the paper's (grocery: may use {n})"),
    temperature: float = typer.Option(0.3, help="sampling temperature (the paper: 0.3)"),
    timeout: float = typer.Option(
        120.0,
        min=0.001,
        help="seconds per request, all of it (connect, upload, answer); also the longest Retry-After waited for",
    ),
    max_attempts: int = typer.Option(5, min=1, help="attempts per request on 429/5xx/timeouts (first included)"),
    structured: bool = typer.Option(True, "--structured/--no-structured", help="send the answer's JSON schema"),
    reask: bool = typer.Option(True, "--reask/--no-reask", help="ask once more when nothing could be parsed"),
    depth_scale: float = typer.Option(0.001, help="metres per unit of integer depth images"),
    max_objects: int | None = typer.Option(
        None,
        "--max-objects",
        min=1,
        help="objects kept of one answer, the first ones (default: perception.max_objects_per_answer, 200)",
    ),
    price_in: float = typer.Option(None, help="USD per million input tokens (for the cost estimate)"),
    price_out: float = typer.Option(None, help="USD per million output tokens (for the cost estimate)"),
    seed: int = typer.Option(0, min=0, help="seed of the retry jitter (>= 0)"),
) -> None:
    """Run every frame of the dataset through a VLM and write the parsed annotations into frames.jsonl.

    Answers are cached: a run stopped halfway resumes where it stopped, and no request is sent twice.
    A failed or empty answer never replaces an annotation already on disk; the exit code is 1 when
    any frame failed.
    """
    import numpy as np
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from vlmgloc.data import Dataset
    from vlmgloc.errors import ConfigError
    from vlmgloc.perception.annotate import AnnotateOptions, annotate_sequence
    from vlmgloc.perception.cache import VlmCache
    from vlmgloc.perception.detector import BoxesFromFile, OnnxYoloDetector
    from vlmgloc.perception.vlm import make_backend
    from vlmgloc.perception.vlm.client import VlmClient
    from vlmgloc.perception.vlm.replay import ReplayBackend
    from vlmgloc.perception.vlm.retry import Retrier, RetryPolicy, TokenBucket

    data = Dataset.open(dataset)
    names = list(sequence) if sequence else data.mapping_names + data.test_names
    for name in names:
        data.sequence(name)
    if detector_weights is not None and boxes_file is not None:
        raise ConfigError("give --detector-weights or --boxes-file, not both")
    detector = None
    if detector_weights is not None:
        detector = OnnxYoloDetector(detector_weights, conf_threshold=conf_threshold, iou_threshold=iou_threshold)
    elif boxes_file is not None:
        detector = BoxesFromFile(boxes_file)
    options = AnnotateOptions(
        prompt_path=prompt_file,
        structured=structured,
        reask=reask,
        max_concurrency=max_concurrency,
        depth_scale_m=depth_scale,
    )
    if max_objects is not None:
        options.max_objects_per_answer = max_objects
    client = None
    replay = None
    answer_cache = None
    if backend is VlmBackendName.REPLAY:
        source = Dataset.open(replay_from) if replay_from is not None else data
        replay = ReplayBackend(source)
    else:
        options_kw = {
            "temperature": temperature,
            "timeout_s": timeout,
            "structured": structured,
            "api_key_env": api_key_env,
        }
        vlm = make_backend(backend.value, model=model, base_url=base_url, **options_kw)
        answer_cache = VlmCache(cache or data.root / ".vlmgloc" / "vlm_cache.sqlite")
        policy = RetryPolicy(max_attempts=max_attempts, max_retry_after_s=timeout)
        client = VlmClient(
            vlm, answer_cache, Retrier(policy, np.random.default_rng(seed)), TokenBucket(rpm) if rpm else None
        )

    console = Console(stderr=True)

    def stats_text() -> str:
        if client is None:
            return "replay"
        s = client.stats
        text = (
            f"calls {s.requests} · cached {s.cache_hits} · failed {s.failures} · retries {client.retrier.retries}"
            f" · {s.mean_latency_s:.1f} s/call · tokens {s.input_tokens}/{s.output_tokens}"
        )
        if price_in is not None or price_out is not None:
            cost = (s.input_tokens * (price_in or 0.0) + s.output_tokens * (price_out or 0.0)) / 1e6
            text += f" · ${cost:.2f}"
        return text

    reports = []
    try:
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[stats]}"),
            console=console,
            transient=False,
        ) as progress:
            for name in names:
                total = sum(1 for _, frame, _ in data.sequence(name).iter_checked() if frame is not None)
                task = progress.add_task(name, total=total, stats=stats_text())

                def advance(_outcome: object, task_id: int = task) -> None:
                    progress.update(task_id, advance=1, stats=stats_text())

                reports.append(
                    annotate_sequence(
                        data, name, client=client, replay=replay, detector=detector, options=options, on_frame=advance
                    )
                )
    finally:
        if answer_cache is not None:
            answer_cache.close()
    table = Table("sequence", "frames", "ok", "partial", "failed", "skipped", "re-asked", "unreadable", "capped")
    for r in reports:
        counts = (r.frames, r.ok, r.partial, r.failed, r.skipped, r.reasked, r.unreadable, r.capped)
        table.add_row(r.name, *map(str, counts))
    Console().print(table)
    if client is not None:
        console.print(stats_text())
    failed = sum(r.failed for r in reports)
    unreadable = sum(r.unreadable for r in reports)
    capped = sum(r.capped for r in reports)
    if capped:
        console.print(
            f"[yellow]warning:[/] {capped} answers had more than {options.max_objects_per_answer} objects; "
            "the first ones were kept (--max-objects)"
        )
    if unreadable:
        console.print(
            f"[yellow]warning:[/] {unreadable} frame lines could not be read and were not annotated "
            "(left as they are; the warnings above name each line and why, `vlmgloc validate` lists them too)"
        )
    if failed:
        from vlmgloc.errors import VlmBackendError

        total = sum(r.frames for r in reports)
        raise VlmBackendError(
            f"{failed} of {total} frames failed (annotations already on disk were kept; "
            "see vlm_last_attempt / vlm.status in frames.jsonl): run annotate again to retry them"
        )


def register(app: typer.Typer) -> None:
    app.command("annotate")(annotate)
