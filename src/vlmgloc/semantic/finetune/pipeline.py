"""The fine-tuning run (``vlmgloc finetune``): map, triplets, training, evaluation, adapter folder, load check."""

from __future__ import annotations

import json
import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config, FinetuneConfig
from vlmgloc.errors import EncoderError
from vlmgloc.jsonio import write_json
from vlmgloc.semantic.finetune.artifacts import (
    MANIFEST_FORMAT,
    MANIFEST_NAME,
    dataset_hash,
    save_adapter,
    triplets_hash,
)
from vlmgloc.semantic.finetune.metrics import retrieval_accuracy
from vlmgloc.semantic.finetune.preparation import QuerySet, frame_scenes, prepare_triplets, query_set, render_style
from vlmgloc.semantic.finetune.training import BASE_MODEL, encode_with, train_lora
from vlmgloc.semantic.triplets import FrameScenes, Triplet

if TYPE_CHECKING:
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.encoder import TextEncoder
    from vlmgloc.semantic.semantic_map import SemanticMap

log = logging.getLogger(__name__)

__all__ = [
    "evaluate_encoders",
    "FinetuneResult",
    "finetune",
]


@dataclass
class FinetuneResult:
    """The saved adapter, its manifest and the figures worth printing."""

    adapter: Path
    manifest: dict[str, Any]
    model: Any = None

    @property
    def metrics(self) -> dict[str, Any]:
        return self.manifest["metrics"]


def evaluate_encoders(
    queries: QuerySet,
    semantic_map: SemanticMap,
    frozen_map_embeddings: NDArray[np.float32],
    frozen: TextEncoder,
    tuned_model: Any | None,
    cfg: FinetuneConfig,
    tuned_map_embeddings: NDArray[np.float32] | None = None,
) -> dict[str, dict[str, float]]:
    """Retrieval accuracy of ``queries`` against the map's cells, frozen (and tuned) encoder.

    The tuned side re-embeds the map's strings with the tuned model (pass ``tuned_map_embeddings``
    to reuse them), as a map rebuilt with the adapter would hold.
    """
    distance_m, angle_rad = cfg.eval_distance_m, math.radians(cfg.eval_angle_deg)
    result = {
        "frozen": retrieval_accuracy(
            frozen.encode(queries.texts),
            queries.poses,
            frozen_map_embeddings,
            semantic_map.string_index,
            semantic_map.poses,
            distance_m=distance_m,
            angle_rad=angle_rad,
        )
    }
    if tuned_model is not None:
        if tuned_map_embeddings is None:
            tuned_map_embeddings = encode_with(tuned_model, semantic_map.strings)
        result["tuned"] = retrieval_accuracy(
            encode_with(tuned_model, queries.texts),
            queries.poses,
            tuned_map_embeddings,
            semantic_map.string_index,
            semantic_map.poses,
            distance_m=distance_m,
            angle_rad=angle_rad,
        )
    return result


def _map_for(
    dataset: Dataset, config: Config, frozen: TextEncoder, semantic_map: SemanticMap | None, progress: bool
) -> tuple[SemanticMap, NDArray[np.float32]]:
    """The mapping run's semantic map and its string embeddings under the frozen encoder."""
    from vlmgloc.semantic.build import build_semantic_map, encode_unique

    if semantic_map is None:
        semantic_map = build_semantic_map(dataset, config, frozen, progress=progress)
    if semantic_map.encoder_fingerprint == frozen.fingerprint:
        return semantic_map, semantic_map.string_embeddings
    log.info(
        "map was embedded by %s: re-embedding its strings with %s", semantic_map.encoder_fingerprint, frozen.fingerprint
    )
    embeddings = encode_unique(semantic_map.strings, frozen, progress=progress)
    semantic_map.string_embeddings = embeddings
    semantic_map.encoder_fingerprint = frozen.fingerprint
    return semantic_map, embeddings


def _roundtrip_difference(
    folder: Path, config: Config, model: Any, queries: QuerySet, triplets: Sequence[Triplet]
) -> tuple[float, str]:
    """Max |diff| between the saved adapter loaded by ``load_encoder`` and the trained model, both computed
    in the precision the encoder resolves to (like with like); raise beyond that precision's tolerance."""
    from vlmgloc.semantic.encoder import load_encoder, roundtrip_tolerance

    check = load_encoder(config.encoder.model_copy(update={"adapter": str(folder), "embedding_cache": "off"}))
    precision = str(getattr(check, "precision", "fp32"))
    probes = queries.texts[:8] or [t.anchor for t in triplets[:8]]
    if not probes:
        return 0.0, precision
    reference = encode_with(model, probes, precision=precision, device=config.encoder.device)
    difference = float(np.abs(check.encode(probes) - reference).max())
    tolerance = roundtrip_tolerance(precision)
    if difference > tolerance:
        raise EncoderError(
            f"saved adapter does not reproduce the trained model in {precision} (max |diff| {difference:.2e} > "
            f"{tolerance:.0e})",
            path=folder,
        )
    return difference, precision


def finetune(
    dataset_root: str | Path,
    out: str | Path,
    config: Config,
    semantic_map: SemanticMap | None = None,
    progress: bool = True,
    evaluate_test: bool = True,
    report: Callable[[str], None] | None = None,
) -> FinetuneResult:
    """Fine-tune the encoder on a dataset's mapping run and save the adapter folder ``out``.

    Args:
        dataset_root: the dataset (mapping sequences with ``gt`` poses and VLM annotations, ideally
            with a second pass in ``extra_annotations``).
        out: adapter folder to write.
        config: resolved configuration (``finetune``, ``perception``, ``semantic_map``, ``encoder``).
        semantic_map: a map of this dataset to reuse (else built with the frozen encoder).
        evaluate_test: also measure retrieval on the test sequences' annotations (gt poses).
        report: receives one line per stage (the CLI prints them).
    """
    from vlmgloc import __version__
    from vlmgloc.data import Dataset
    from vlmgloc.semantic.encoder import load_encoder

    say = report or log.info
    ft = config.finetune
    rng = np.random.default_rng(ft.seed)
    dataset = Dataset.open(dataset_root)
    started = time.perf_counter()
    frozen_cfg = config.encoder.model_copy(update={"adapter": None})
    frozen = load_encoder(frozen_cfg)
    semantic_map, frozen_map_embeddings = _map_for(dataset, config, frozen, semantic_map, progress)
    say(f"semantic map: {semantic_map.n_cells} cells, {len(semantic_map.strings) - 1} distinct strings")
    skipped: Counter[str] = Counter()
    frames: list[FrameScenes] = []
    for sequence in dataset.mapping_sequences():
        frames += frame_scenes(sequence, dataset, config, semantic_map, len(frames), skipped)
    if skipped:
        say("skipped: " + ", ".join(f"{k}: {v}" for k, v in sorted(skipped.items())))
    second = sum(len(f.passes) > 1 for f in frames)
    say(f"mapping frames: {len(frames)} with annotations ({second} with a second VLM pass)")
    data = prepare_triplets(frames, semantic_map, config, frozen, dataset.domain, rng)
    say(
        f"triplets: {len(data.triplets)} from {data.n_pairs} positive pairs "
        f"({', '.join(f'{k} {v}' for k, v in sorted(data.stats['by_kind'].items()))}); "
        f"{len(data.train_frames)} train / {len(data.heldout_frames)} held-out frames"
    )
    style = render_style(config)
    heldout_queries = query_set(data.heldout_frames, style, ft.eval_max_queries, rng)
    trained = train_lora(data.triplets, ft, frozen_cfg, progress=progress)
    say(
        f"trained {trained.steps} steps in {trained.train_s:.1f} s; mean triplet loss "
        f"{trained.loss_before:.4f} -> {trained.loss_after:.4f}"
    )
    tuned_map_embeddings = encode_with(trained.model, semantic_map.strings)
    metrics: dict[str, Any] = {}
    if len(heldout_queries):
        metrics["heldout"] = evaluate_encoders(
            heldout_queries, semantic_map, frozen_map_embeddings, frozen, trained.model, ft, tuned_map_embeddings
        )
    if evaluate_test and dataset.test_sequences():
        test_frames: list[FrameScenes] = []
        for sequence in dataset.test_sequences():
            test_frames += frame_scenes(sequence, dataset, config, semantic_map, len(test_frames))
        test_queries = query_set(test_frames, style, ft.eval_max_queries, rng)
        if len(test_queries):
            metrics["test"] = evaluate_encoders(
                test_queries, semantic_map, frozen_map_embeddings, frozen, trained.model, ft, tuned_map_embeddings
            )
    for split_name, result in metrics.items():
        say(
            f"{split_name} retrieval ({int(result['frozen']['n_queries'])} queries): top-1 "
            f"{result['frozen']['top1']:.3f} -> {result['tuned']['top1']:.3f}, top-10 "
            f"{result['frozen']['top10']:.3f} -> {result['tuned']['top10']:.3f} (frozen -> tuned)"
        )
    manifest = {
        "format": MANIFEST_FORMAT,
        "base_model": BASE_MODEL,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "vlmgloc_version": __version__,
        "dataset": {
            "name": dataset.name,
            "root": str(Path(dataset_root).resolve()),
            "domain": dataset.domain,
            "data_hash": dataset_hash(dataset),
            "triplets_sha256": triplets_hash(data.triplets),
        },
        "distance": "cosine",
        "finetune": ft.model_dump(mode="json"),
        "perception": config.perception.model_dump(mode="json"),
        "semantic_map": {
            "n_cells": semantic_map.n_cells,
            "n_strings": len(semantic_map.strings),
            "encoder_fingerprint": frozen.fingerprint,
        },
        "triplets": data.stats,
        "training": {
            "steps": trained.steps,
            "train_time_s": round(trained.train_s, 2),
            "median_step_s": round(float(np.median(trained.step_seconds)), 3) if trained.step_seconds else None,
            "padding_share": round(trained.padding_share, 4),
            "loss_before": trained.loss_before,
            "loss_after": trained.loss_after,
            "loss_history": trained.loss_history,
        },
        "metrics": metrics,
        "total_time_s": None,
    }
    folder = save_adapter(trained, out, manifest)
    difference, precision = _roundtrip_difference(folder, config, trained.model, heldout_queries, data.triplets)
    manifest = json.loads((folder / MANIFEST_NAME).read_text())
    manifest["roundtrip_max_abs_diff"] = difference
    manifest["roundtrip_precision"] = precision
    manifest["total_time_s"] = round(time.perf_counter() - started, 2)
    write_json(folder / MANIFEST_NAME, manifest, indent=2)
    say(f"adapter saved to {folder} (load check max |diff| {difference:.1e}; {manifest['total_time_s']:.0f} s total)")
    return FinetuneResult(folder, manifest, trained.model)
