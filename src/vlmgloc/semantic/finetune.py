"""LoRA triplet fine-tuning of the sentence encoder on a dataset's mapping run (Section 4.2, Appendix A).

Pipeline (``finetune``): frozen MiniLM -> semantic map of the mapping run -> per-frame scene items of
every VLM pass -> position-block split -> positive pairs (+ quasi-static augmentation) -> far hard
negatives -> LoRA on the attention query/key/value through ``SentenceTransformerTrainer`` with
``TripletLoss`` -> held-out retrieval accuracy frozen vs tuned -> adapter folder (peft
``adapter_config.json`` + ``adapter_model.safetensors``) with ``manifest.json``, which
``semantic.encoder.load_encoder`` (``EncoderConfig.adapter``) loads.

Maths apart from I/O: :func:`retrieval_accuracy` and :func:`triplet_losses` are pure numpy; the
mining logic lives in :mod:`vlmgloc.semantic.triplets`. torch, sentence-transformers, peft and
datasets are imported inside the functions that train.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config, EncoderConfig, FinetuneConfig
from vlmgloc.errors import AnnotationError, ConfigError, EncoderError, MissingDependencyError
from vlmgloc.jsonio import write_json
from vlmgloc.perception.scene import parse_scene_string
from vlmgloc.semantic.triplets import (
    AugmentPlan,
    BlockSplit,
    FrameScenes,
    PositivePair,
    RenderStyle,
    ScenePool,
    Triplet,
    build_pairs,
    class_matrix,
    mine_negatives,
    sample_pairs,
    split_blocks,
)

if TYPE_CHECKING:
    from vlmgloc.semantic.encoder import TextEncoder
    from vlmgloc.semantic.semantic_map import SemanticMap

log = logging.getLogger(__name__)

__all__ = [
    "MANIFEST_NAME",
    "MANIFEST_FORMAT",
    "BASE_MODEL",
    "retrieval_accuracy",
    "triplet_losses",
    "QuerySet",
    "frame_scenes",
    "query_set",
    "scene_pool",
    "TripletData",
    "prepare_triplets",
    "TrainedAdapter",
    "train_lora",
    "encode_with",
    "evaluate_encoders",
    "dataset_hash",
    "triplets_hash",
    "save_adapter",
    "FinetuneResult",
    "finetune",
]

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "vlmgloc-lora-adapter/1"
BASE_MODEL = "all-MiniLM-L6-v2"


# --------------------------------------------------------------------------- pure maths
def retrieval_accuracy(
    query_embeddings: NDArray[np.floating],
    query_poses: NDArray[np.floating],
    string_embeddings: NDArray[np.floating],
    string_index: NDArray[np.integer],
    cell_poses: NDArray[np.floating],
    ks: Sequence[int] = (1, 10),
    distance_m: float = 1.0,
    angle_rad: float = math.radians(45.0),
    chunk: int = 64,
) -> dict[str, float]:
    """Top-k accuracy of retrieving a correct pose cell for each query (cosine, map cells ranked).

    A cell is correct within ``distance_m`` and ``angle_rad`` of the query's true pose. Many cells
    share one scene string, so scores tie; accuracy is the *expected* value under uniformly random
    tie-breaking: with ``g`` cells strictly better than the best correct cell and ``e`` cells tied
    with it, ``c`` of them correct, top-k succeeds with probability ``1 - C(e-c, r) / C(e, r)``,
    ``r = k - g`` (0 when ``g >= k``). Queries without any correct cell (pose off the grid) count as
    failures and are reported in ``no_correct_cell``.

    Returns:
        ``{"top1": .., "top10": .., "median_rank": .., "n_queries": .., "no_correct_cell": ..}``
        (one ``top{k}`` per k; ranks are 1-based, optimistic among ties).
    """
    q = np.asarray(query_embeddings, dtype=np.float32).reshape(-1, np.asarray(string_embeddings).shape[1])
    poses = np.asarray(query_poses, dtype=np.float64).reshape(-1, 3)
    emb = np.asarray(string_embeddings, dtype=np.float32)
    index = np.asarray(string_index, dtype=np.int64)
    cells = np.asarray(cell_poses, dtype=np.float64).reshape(-1, 3)
    if q.shape[0] != poses.shape[0]:
        raise ConfigError(f"{q.shape[0]} query embeddings but {poses.shape[0]} query poses")
    if index.shape[0] != cells.shape[0]:
        raise ConfigError(f"{index.shape[0]} cell string indices but {cells.shape[0]} cell poses")
    ks = sorted({int(k) for k in ks})
    if not ks or ks[0] < 1:
        raise ConfigError(f"k values must be >= 1, got {ks}")
    n = q.shape[0]
    hits = np.zeros((n, len(ks)), dtype=np.float64)
    ranks = np.full(n, np.inf)
    no_correct = 0
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        scores = (q[start:stop] @ emb.T)[:, index]  # (b, M)
        dxy = np.hypot(cells[None, :, 0] - poses[start:stop, None, 0], cells[None, :, 1] - poses[start:stop, None, 1])
        dth = np.abs((cells[None, :, 2] - poses[start:stop, None, 2] + np.pi) % (2 * np.pi) - np.pi)
        correct = (dxy <= distance_m) & (dth <= angle_rad)
        for row in range(stop - start):
            mask = correct[row]
            if not mask.any():
                no_correct += 1
                continue
            s = scores[row]
            best = s[mask].max()
            better = int(np.count_nonzero(s > best))
            tied = s == best
            e = int(np.count_nonzero(tied))
            c = int(np.count_nonzero(tied & mask))
            ranks[start + row] = better + 1
            for j, k in enumerate(ks):
                if better >= k:
                    continue
                r = min(k - better, e)
                miss = 1.0
                for i in range(r):  # C(e-c, r) / C(e, r) as a product
                    miss *= max(e - c - i, 0) / (e - i)
                hits[start + row, j] = 1.0 - miss
    out: dict[str, float] = {f"top{k}": float(hits[:, j].mean()) if n else 0.0 for j, k in enumerate(ks)}
    finite = ranks[np.isfinite(ranks)]
    out["median_rank"] = float(np.median(finite)) if finite.size else float("nan")
    out["n_queries"] = float(n)
    out["no_correct_cell"] = float(no_correct)
    return out


def triplet_losses(anchor: NDArray[np.floating], positive: NDArray[np.floating], negative: NDArray[np.floating],
                   distance: str = "cosine", margin: float = 0.5) -> NDArray[np.float64]:
    """Per-triplet ``max(d(a, p) - d(a, n) + margin, 0)`` on unit rows; ``d`` = 1 - cos or Euclidean."""
    a, p, n = (np.asarray(x, dtype=np.float64) for x in (anchor, positive, negative))
    if distance == "cosine":
        d_pos, d_neg = 1.0 - np.sum(a * p, axis=1), 1.0 - np.sum(a * n, axis=1)
    elif distance == "euclidean":
        d_pos, d_neg = np.linalg.norm(a - p, axis=1), np.linalg.norm(a - n, axis=1)
    else:
        raise ConfigError(f"unknown triplet distance '{distance}' (choose cosine or euclidean)")
    return np.maximum(d_pos - d_neg + margin, 0.0)


# --------------------------------------------------------------------------- data from a dataset
def _class_function(domain: str) -> Callable[[str], str | None]:
    from vlmgloc.perception.classes import grocery_category_of, lab_class_of

    return lab_class_of if domain == "lab" else grocery_category_of


def _style(config: Config) -> RenderStyle:
    p = config.perception
    return RenderStyle(p.include_perm_tags, p.scene_order, p.max_scene_items)


def frame_scenes(sequence: Any, dataset: Any, config: Config, semantic_map: "SemanticMap",
                 first_index: int = 0, skipped: Counter[str] | None = None) -> list[FrameScenes]:
    """Items of every VLM pass of each frame with a ``gt`` pose, and its cell's map string.

    Passes go through the same ``filter_annotation`` + ``scene_items`` as map building and live
    queries. A pass that does not parse is skipped (counted in ``skipped``), never fatal.
    """
    from vlmgloc.perception.annotations import annotation_from_dict
    from vlmgloc.perception.filtering import filter_annotation
    from vlmgloc.perception.scene import scene_items

    skipped = Counter() if skipped is None else skipped
    out: list[FrameScenes] = []
    rows: list[tuple[int, tuple[float, float, float], tuple[tuple[Any, ...], ...]]] = []
    for number, frame in enumerate(sequence.frames(), start=first_index):
        answers = [a for a in [frame.annotation, *(frame.extra_annotations or [])] if a is not None]
        if not answers:
            continue
        if frame.gt is None:
            skipped["frame without gt pose"] += 1
            continue
        passes = []
        for data in answers:
            try:
                annotation = filter_annotation(annotation_from_dict(data, dataset.domain), config.perception)
            except AnnotationError as error:
                skipped[f"bad annotation ({error})"] += 1
                continue
            passes.append(tuple(scene_items(annotation, config.perception, dataset.camera)))
        if passes:
            rows.append((number, tuple(float(v) for v in frame.gt), tuple(passes)))  # type: ignore[misc]
    if not rows:
        return out
    cells = semantic_map.cell_of(np.array([r[1] for r in rows], dtype=np.float64))
    strings, index = semantic_map.strings, semantic_map.string_index
    for (number, pose, passes), cell in zip(rows, cells.tolist()):
        map_text = strings[index[cell]] if cell >= 0 else ""
        out.append(FrameScenes(number, pose, int(cell), passes, map_text))
    return out


@dataclass
class QuerySet:
    """Query-style VLM strings with their true poses (one per non-empty pass)."""

    texts: list[str]
    poses: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.texts)


def query_set(frames: Sequence[FrameScenes], style: RenderStyle, max_queries: int,
              rng: np.random.Generator) -> QuerySet:
    """Every non-empty pass string of ``frames``; at most ``max_queries`` drawn without replacement."""
    texts, poses = [], []
    for frame in frames:
        for items in frame.passes:
            text = style.text(items)
            if text:
                texts.append(text)
                poses.append(frame.pose)
    if len(texts) > max_queries:
        keep = np.sort(rng.choice(len(texts), size=max_queries, replace=False)).tolist()
        texts, poses = [texts[i] for i in keep], [poses[i] for i in keep]
    return QuerySet(texts, np.array(poses, dtype=np.float64).reshape(-1, 3))


def scene_pool(texts: Sequence[str], embeddings: NDArray[np.floating], location_xy: NDArray[np.floating],
               location_text: NDArray[np.integer], split: BlockSplit, class_of: Callable[[str], str | None],
               vocabulary: Sequence[str]) -> ScenePool:
    """A negative pool over distinct texts; classes read back from each text's items, held-out places marked."""
    classes = [frozenset(c for c in (class_of(item.text) for item in parse_scene_string(t)) if c) for t in texts]
    xy = np.asarray(location_xy, dtype=np.float64).reshape(-1, 2)
    return ScenePool(list(texts), np.asarray(embeddings, dtype=np.float32), class_matrix(classes, vocabulary),
                     xy, np.asarray(location_text, dtype=np.int64), ~split.is_heldout(xy))


@dataclass
class TripletData:
    """Everything mined from a mapping run for one training."""

    triplets: list[Triplet]
    split: BlockSplit
    train_frames: list[FrameScenes]
    heldout_frames: list[FrameScenes]
    n_pairs: int
    stats: dict[str, Any] = field(default_factory=dict)


def _distinct(texts: Sequence[str]) -> tuple[list[str], dict[str, int]]:
    index: dict[str, int] = {}
    for text in texts:
        index.setdefault(text, len(index))
    return list(index), index


def prepare_triplets(frames: Sequence[FrameScenes], semantic_map: "SemanticMap", config: Config,
                     encoder: "TextEncoder", domain: str, rng: np.random.Generator) -> TripletData:
    """Split ``frames`` by position blocks, build and cap the pairs, and mine one negative per pair.

    ``encoder`` is the frozen encoder: it ranks hard negatives (the map's own embeddings are used
    for map strings, so the map must come from the same encoder).
    """
    from vlmgloc.perception.classes import class_vocabulary

    ft = config.finetune
    if not frames:
        raise ConfigError("no mapping frame with a gt pose and an annotation to fine-tune on")
    style = _style(config)
    xy = np.array([f.pose[:2] for f in frames], dtype=np.float64)
    split = split_blocks(xy, ft.heldout_block_m, ft.heldout_fraction, rng)
    held = split.is_heldout(xy)
    train = [f for f, h in zip(frames, held.tolist()) if not h]
    heldout = [f for f, h in zip(frames, held.tolist()) if h]
    plan = AugmentPlan(tuple(ft.augmentations), ft.qs_variant_cap, (ft.drop_min, ft.drop_max))
    pairs, table = build_pairs(train, style, plan, rng, kinds=tuple(ft.pair_kinds))
    n_pairs = len(pairs)
    weights = {"query_map": ft.query_map_weight, "vlm_pair": 1.0, "same_cell": 1.0}
    pairs = sample_pairs(pairs, ft.max_triplets, rng, weights)
    vocabulary = class_vocabulary(domain)
    class_of = _class_function(domain)
    # frozen embeddings of the anchors actually used, and of every VLM string (the VLM negative pool)
    vlm_texts, vlm_id = _distinct([style.text(items) for f in train for items in f.passes])
    used = sorted({p.base for p in pairs})
    anchor_texts = [table.texts[b] for b in used]
    vlm_embeddings = encoder.encode(vlm_texts) if vlm_texts else np.zeros((0, encoder.dim), np.float32)
    anchor_embeddings = np.zeros((len(table.texts), encoder.dim), dtype=np.float32)
    anchor_embeddings[used] = vlm_embeddings[[vlm_id[t] for t in anchor_texts]] if used else 0.0
    anchor_classes = class_matrix(table.classes, vocabulary)
    # map pool: each distinct string at each lattice point where some heading sees it
    grid_xy = semantic_map.poses[:, :2]
    keys = np.unique(np.column_stack([np.arange(semantic_map.n_cells) // semantic_map.grid.heading_bins,
                                      semantic_map.string_index]), axis=0)
    map_pool = scene_pool(semantic_map.strings, semantic_map.string_embeddings,
                          grid_xy[keys[:, 0] * semantic_map.grid.heading_bins], keys[:, 1], split, class_of, vocabulary)
    locations = [(vlm_id[style.text(items)], f.pose[:2]) for f in train for items in f.passes if style.text(items)]
    vlm_pool = scene_pool(vlm_texts, vlm_embeddings, np.array([xy for _, xy in locations]).reshape(-1, 2),
                          np.array([t for t, _ in locations], dtype=np.int64), split, class_of, vocabulary)
    triplets: list[Triplet] = []
    for pool, chosen in ((map_pool, [p for p in pairs if p.kind == "query_map"]),
                         (vlm_pool, [p for p in pairs if p.kind != "query_map"])):
        triplets += mine_negatives(chosen, anchor_embeddings, pool, anchor_classes, ft.negative_distance_m, rng,
                                   ft.hard_negative_top, ft.random_negative_fraction)
    order = rng.permutation(len(triplets))
    triplets = [triplets[i] for i in order.tolist()]
    stats = {
        "pairs_total": n_pairs,
        "pairs_sampled": len(pairs),
        "triplets": len(triplets),
        "by_kind": dict(Counter(t.kind for t in triplets)),
        "by_augmentation": dict(Counter(t.augmentation or "none" for t in triplets)),
        "hard_fraction": float(np.mean([t.hard for t in triplets])) if triplets else 0.0,
        "train_frames": len(train),
        "heldout_frames": len(heldout),
        "heldout_blocks": sorted([list(b) for b in split.heldout]),
        "block_m": split.block_m,
    }
    return TripletData(triplets, split, train, heldout, n_pairs, stats)


# --------------------------------------------------------------------------- training
@dataclass
class TrainedAdapter:
    """A MiniLM with a trained (unmerged) LoRA adapter and how the training went."""

    model: Any
    steps: int
    train_s: float
    loss_history: list[float]
    loss_before: float
    loss_after: float


def _load_base(encoder_cfg: EncoderConfig) -> Any:
    """A fresh (uncached, trainable) SentenceTransformer of the base model."""
    import os

    from vlmgloc.semantic.encoder import MINILM_NAMES, minilm_model_path

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    if encoder_cfg.model.lower() not in MINILM_NAMES:
        raise EncoderError(f"fine-tuning supports the packaged {BASE_MODEL} only, not '{encoder_cfg.model}'")
    try:
        from sentence_transformers import SentenceTransformer
    except ImportError:
        raise MissingDependencyError.for_extra("sentence-transformers", "train") from None
    return SentenceTransformer(str(minilm_model_path()), device=encoder_cfg.device, local_files_only=True)


def encode_with(model: Any, texts: Sequence[str], batch_size: int = 64) -> NDArray[np.float32]:
    """Unit embeddings of ``texts`` from a SentenceTransformer in eval mode ("" -> zero row, as the encoder does)."""
    rows = [i for i, t in enumerate(texts) if t.strip()]
    if not rows:
        return np.zeros((len(texts), 384), dtype=np.float32)
    model.eval()
    vectors = np.asarray(model.encode([texts[i] for i in rows], batch_size=batch_size, convert_to_numpy=True,
                                      normalize_embeddings=True, show_progress_bar=False), dtype=np.float32)
    out = np.zeros((len(texts), vectors.shape[1]), dtype=np.float32)
    out[rows] = vectors
    return out


def _mean_loss(model: Any, triplets: Sequence[Triplet], cfg: FinetuneConfig) -> float:
    if not triplets:
        return 0.0
    a = encode_with(model, [t.anchor for t in triplets])
    p = encode_with(model, [t.positive for t in triplets])
    n = encode_with(model, [t.negative for t in triplets])
    return float(triplet_losses(a, p, n, cfg.distance, cfg.margin).mean())


def train_lora(triplets: Sequence[Triplet], cfg: FinetuneConfig, encoder_cfg: EncoderConfig | None = None,
               progress: bool = True, loss_triplets: Sequence[Triplet] | None = None) -> TrainedAdapter:
    """LoRA on the base model's attention ``target_modules`` with ``TripletLoss`` through ``SentenceTransformerTrainer``.

    The mean triplet loss (eval mode, no dropout) over ``loss_triplets`` (default: the training
    triplets) is measured before and after training. MiniLM's own dropout is switched off when
    ``cfg.freeze_base_dropout`` (LoRA keeps ``cfg.lora_dropout``).
    """
    if not triplets:
        raise ConfigError("no training triplet: the mapping run gave no usable positive pair with a far negative")
    try:
        import torch
        from datasets import Dataset as HfDataset
        from peft import LoraConfig
        from sentence_transformers import losses
        from transformers import TrainerCallback, set_seed
    except ImportError as error:
        raise MissingDependencyError.for_extra(error.name or "peft", "train") from None

    encoder_cfg = encoder_cfg or EncoderConfig()
    model = _load_base(encoder_cfg)
    measured = list(loss_triplets) if loss_triplets is not None else list(triplets)
    loss_before = _mean_loss(model, measured, cfg)
    inference_length = model.max_seq_length
    set_seed(cfg.seed)
    if cfg.freeze_base_dropout:
        for module in model.modules():
            if isinstance(module, torch.nn.Dropout):
                module.p = 0.0
    model.add_adapter(LoraConfig(r=cfg.rank, lora_alpha=cfg.lora_alpha, lora_dropout=cfg.lora_dropout,
                                 target_modules=list(cfg.target_modules), bias="none"))
    model.max_seq_length = min(cfg.max_seq_length, inference_length)
    data = HfDataset.from_dict({"anchor": [t.anchor for t in triplets], "positive": [t.positive for t in triplets],
                                "negative": [t.negative for t in triplets]})
    metric = (losses.TripletDistanceMetric.COSINE if cfg.distance == "cosine"
              else losses.TripletDistanceMetric.EUCLIDEAN)
    loss = losses.TripletLoss(model, distance_metric=metric, triplet_margin=cfg.margin)
    history: list[float] = []

    class _Progress(TrainerCallback):
        """Rich progress bar over optimizer steps, with the running loss; collects the loss history."""

        def __init__(self) -> None:
            self.bar: Any = None
            self.task: Any = None

        def on_train_begin(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
            if progress:
                from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

                self.bar = Progress(TextColumn("fine-tuning LoRA"), BarColumn(), MofNCompleteColumn(),
                                    TextColumn("loss {task.fields[loss]}"), TimeRemainingColumn(), transient=True)
                self.bar.start()
                self.task = self.bar.add_task("train", total=state.max_steps, loss="-")

        def on_log(self, args: Any, state: Any, control: Any, logs: dict[str, Any] | None = None, **kwargs: Any) -> None:
            if logs and "loss" in logs:
                history.append(float(logs["loss"]))
                if self.bar is not None:
                    self.bar.update(self.task, loss=f"{float(logs['loss']):.4f}")

        def on_step_end(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
            if self.bar is not None:
                self.bar.update(self.task, completed=state.global_step)

        def on_train_end(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
            if self.bar is not None:
                self.bar.stop()

    threads = torch.get_num_threads()
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    try:
        trainer_output, train_s = _run_trainer(model, data, loss, cfg, encoder_cfg, _Progress())
    finally:
        torch.set_num_threads(threads)
    model.max_seq_length = inference_length
    model.eval()
    loss_after = _mean_loss(model, measured, cfg)
    return TrainedAdapter(model, int(trainer_output.global_step), train_s, history, loss_before, loss_after)


def _run_trainer(model: Any, data: Any, loss: Any, cfg: FinetuneConfig, encoder_cfg: EncoderConfig,
                 callback: Any) -> tuple[Any, float]:
    """One ``SentenceTransformerTrainer.train()`` in a scratch output folder (nothing is checkpointed)."""
    from sentence_transformers import SentenceTransformerTrainer, SentenceTransformerTrainingArguments
    from transformers.trainer_callback import PrinterCallback

    with tempfile.TemporaryDirectory(prefix="vlmgloc-finetune-") as scratch:
        args = SentenceTransformerTrainingArguments(
            output_dir=scratch, num_train_epochs=cfg.epochs, max_steps=cfg.max_steps if cfg.max_steps else -1,
            per_device_train_batch_size=cfg.batch_size, learning_rate=cfg.learning_rate, seed=cfg.seed,
            data_seed=cfg.seed, save_strategy="no", report_to="none", logging_steps=1, disable_tqdm=True,
            use_cpu=encoder_cfg.device == "cpu", dataloader_num_workers=0,
        )
        trainer = SentenceTransformerTrainer(model=model, args=args, train_dataset=data, loss=loss,
                                             callbacks=[callback])
        trainer.remove_callback(PrinterCallback)  # our progress bar shows the loss; no dict per step on stdout
        started = time.perf_counter()
        output = trainer.train()
        return output, time.perf_counter() - started


# --------------------------------------------------------------------------- evaluation and saving
def evaluate_encoders(queries: QuerySet, semantic_map: "SemanticMap", frozen_map_embeddings: NDArray[np.float32],
                      frozen: "TextEncoder", tuned_model: Any | None, cfg: FinetuneConfig,
                      tuned_map_embeddings: NDArray[np.float32] | None = None) -> dict[str, dict[str, float]]:
    """Retrieval accuracy of ``queries`` against the map's cells, frozen (and tuned) encoder.

    The tuned side re-embeds the map's strings with the tuned model (pass ``tuned_map_embeddings``
    to reuse them), as a map rebuilt with the adapter would hold.
    """
    kwargs = dict(distance_m=cfg.eval_distance_m, angle_rad=math.radians(cfg.eval_angle_deg))
    result = {"frozen": retrieval_accuracy(frozen.encode(queries.texts), queries.poses, frozen_map_embeddings,
                                           semantic_map.string_index, semantic_map.poses, **kwargs)}
    if tuned_model is not None:
        if tuned_map_embeddings is None:
            tuned_map_embeddings = encode_with(tuned_model, semantic_map.strings)
        result["tuned"] = retrieval_accuracy(encode_with(tuned_model, queries.texts), queries.poses,
                                             tuned_map_embeddings, semantic_map.string_index, semantic_map.poses,
                                             **kwargs)
    return result


def dataset_hash(dataset: Any) -> str:
    """sha256 over the occupancy map's content hash and every mapping sequence's ``frames.jsonl``."""
    digest = hashlib.sha256(str(dataset.map.content_hash).encode())
    for sequence in dataset.mapping_sequences():
        digest.update(sequence.name.encode())
        with open(sequence.frames_path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def triplets_hash(triplets: Sequence[Triplet]) -> str:
    """sha256 of the training triplets' texts, in training order."""
    digest = hashlib.sha256()
    for t in triplets:
        digest.update("\x1f".join((t.anchor, t.positive, t.negative)).encode())
        digest.update(b"\x1e")
    return digest.hexdigest()


def save_adapter(trained: TrainedAdapter, folder: str | Path, manifest: dict[str, Any]) -> Path:
    """Write peft's ``adapter_config.json`` + ``adapter_model.safetensors`` and ``manifest.json`` to ``folder``.

    The manifest gains ``adapter_sha256`` (the fingerprint ``load_encoder`` reports).
    """
    from vlmgloc.semantic.encoder import adapter_fingerprint

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    trained.model.transformers_model.save_pretrained(str(folder), safe_serialization=True)
    manifest = dict(manifest, adapter_sha256=adapter_fingerprint(folder))
    (folder / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n")
    return folder


@dataclass
class FinetuneResult:
    """The saved adapter, its manifest and the figures worth printing."""

    adapter: Path
    manifest: dict[str, Any]
    model: Any = None

    @property
    def metrics(self) -> dict[str, Any]:
        return self.manifest["metrics"]


def _map_for(dataset: Any, config: Config, frozen: "TextEncoder", semantic_map: "SemanticMap | None",
             progress: bool) -> tuple["SemanticMap", NDArray[np.float32]]:
    """The mapping run's semantic map and its string embeddings under the frozen encoder."""
    from vlmgloc.semantic.semantic_map import build_semantic_map, encode_unique

    if semantic_map is None:
        semantic_map = build_semantic_map(dataset, config, frozen, progress=progress)
    if semantic_map.encoder_fingerprint == frozen.fingerprint:
        return semantic_map, semantic_map.string_embeddings
    log.info("map was embedded by %s: re-embedding its strings with %s", semantic_map.encoder_fingerprint,
             frozen.fingerprint)
    embeddings = encode_unique(semantic_map.strings, frozen, progress=progress)
    semantic_map.string_embeddings = embeddings
    semantic_map.encoder_fingerprint = frozen.fingerprint
    return semantic_map, embeddings


def finetune(dataset_root: str | Path, out: str | Path, config: Config, semantic_map: "SemanticMap | None" = None,
             progress: bool = True, evaluate_test: bool = True, report: Callable[[str], None] | None = None,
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
    say(f"triplets: {len(data.triplets)} from {data.n_pairs} positive pairs "
        f"({', '.join(f'{k} {v}' for k, v in sorted(data.stats['by_kind'].items()))}); "
        f"{len(data.train_frames)} train / {len(data.heldout_frames)} held-out frames")
    style = _style(config)
    heldout_queries = query_set(data.heldout_frames, style, ft.eval_max_queries, rng)
    trained = train_lora(data.triplets, ft, frozen_cfg, progress=progress)
    say(f"trained {trained.steps} steps in {trained.train_s:.1f} s; mean triplet loss "
        f"{trained.loss_before:.4f} -> {trained.loss_after:.4f}")
    tuned_map_embeddings = encode_with(trained.model, semantic_map.strings)
    metrics: dict[str, Any] = {}
    if len(heldout_queries):
        metrics["heldout"] = evaluate_encoders(heldout_queries, semantic_map, frozen_map_embeddings, frozen,
                                               trained.model, ft, tuned_map_embeddings)
    if evaluate_test and dataset.test_sequences():
        test_frames: list[FrameScenes] = []
        for sequence in dataset.test_sequences():
            test_frames += frame_scenes(sequence, dataset, config, semantic_map, len(test_frames))
        test_queries = query_set(test_frames, style, ft.eval_max_queries, rng)
        if len(test_queries):
            metrics["test"] = evaluate_encoders(test_queries, semantic_map, frozen_map_embeddings, frozen,
                                                trained.model, ft, tuned_map_embeddings)
    for split_name, result in metrics.items():
        say(f"{split_name} retrieval ({int(result['frozen']['n_queries'])} queries): top-1 "
            f"{result['frozen']['top1']:.3f} -> {result['tuned']['top1']:.3f}, top-10 "
            f"{result['frozen']['top10']:.3f} -> {result['tuned']['top10']:.3f} (frozen -> tuned)")
    manifest = {
        "format": MANIFEST_FORMAT,
        "base_model": BASE_MODEL,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "vlmgloc_version": __version__,
        "dataset": {"name": dataset.name, "root": str(Path(dataset_root).resolve()), "domain": dataset.domain,
                    "data_hash": dataset_hash(dataset), "triplets_sha256": triplets_hash(data.triplets)},
        "distance": ft.distance,
        "finetune": ft.model_dump(mode="json"),
        "perception": config.perception.model_dump(mode="json"),
        "semantic_map": {"n_cells": semantic_map.n_cells, "n_strings": len(semantic_map.strings),
                         "encoder_fingerprint": frozen.fingerprint},
        "triplets": data.stats,
        "training": {"steps": trained.steps, "train_time_s": round(trained.train_s, 2),
                     "loss_before": trained.loss_before, "loss_after": trained.loss_after,
                     "loss_history": trained.loss_history},
        "metrics": metrics,
        "total_time_s": None,
    }
    folder = save_adapter(trained, out, manifest)
    check = load_encoder(config.encoder.model_copy(update={"adapter": str(folder)}))
    probes = (heldout_queries.texts[:8] or [t.anchor for t in data.triplets[:8]])
    difference = float(np.abs(check.encode(probes) - encode_with(trained.model, probes)).max()) if probes else 0.0
    if difference > 1e-3:
        raise EncoderError(f"saved adapter does not reproduce the trained model (max |diff| {difference:.2e})",
                           path=folder)
    manifest = json.loads((folder / MANIFEST_NAME).read_text())
    manifest["roundtrip_max_abs_diff"] = difference
    manifest["total_time_s"] = round(time.perf_counter() - started, 2)
    write_json(folder / MANIFEST_NAME, manifest, indent=2)
    say(f"adapter saved to {folder} (load check max |diff| {difference:.1e}; {manifest['total_time_s']:.0f} s total)")
    return FinetuneResult(folder, manifest, trained.model)
