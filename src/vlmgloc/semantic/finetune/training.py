"""LoRA training of MiniLM with ``TripletLoss`` through ``SentenceTransformerTrainer`` (torch imported lazily)."""

from __future__ import annotations

import tempfile
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import EncoderConfig, FinetuneConfig
from vlmgloc.errors import ConfigError, EncoderError, MissingDependencyError
from vlmgloc.semantic.finetune.metrics import triplet_losses
from vlmgloc.semantic.triplets import Triplet

__all__ = [
    "BASE_MODEL",
    "TrainedAdapter",
    "add_lora",
    "length_sorted_embeddings",
    "train_lora",
    "encode_with",
]

BASE_MODEL = "all-MiniLM-L6-v2"
TOKEN_INPUTS = ("input_ids", "attention_mask", "token_type_ids")
"""The tokenizer outputs a batch shard keeps (a forward adds embeddings to the feature dicts it gets)."""


@dataclass
class TrainedAdapter:
    """A MiniLM with a trained (unmerged) LoRA adapter and how the training went."""

    model: Any
    steps: int
    train_s: float
    loss_history: list[float]
    loss_before: float
    loss_after: float
    step_seconds: list[float] = field(default_factory=list)
    real_tokens: int = 0
    padded_tokens: int = 0

    @property
    def padding_share(self) -> float:
        """Share of the token positions the training forwards computed that were padding."""
        return 1.0 - self.real_tokens / self.padded_tokens if self.padded_tokens else 0.0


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


def encode_with(
    model: Any, texts: Sequence[str], batch_size: int = 64, precision: str = "fp32", device: str = "cpu"
) -> NDArray[np.float32]:
    """Unit embeddings of ``texts`` from a SentenceTransformer in eval mode ("" -> zero row, as the encoder does),
    computed in ``precision`` (a resolved one: fp32, or bf16 / fp16 under autocast, as the encoder runs)."""
    from vlmgloc.semantic.encoder import autocast_context

    rows = [i for i, t in enumerate(texts) if t.strip()]
    if not rows:
        return np.zeros((len(texts), 384), dtype=np.float32)
    model.eval()
    with autocast_context(precision, device):
        tensor = model.encode(
            [texts[i] for i in rows],
            batch_size=batch_size,
            convert_to_numpy=False,
            convert_to_tensor=True,
            normalize_embeddings=True,
            show_progress_bar=False,
        )
    vectors = tensor.float().cpu().numpy()
    out = np.zeros((len(texts), vectors.shape[1]), dtype=np.float32)
    out[rows] = vectors
    return out


def length_sorted_embeddings(model: Any, columns: Sequence[dict[str, Any]], chunk: int) -> list[Any]:
    """Sentence embeddings of every column's rows, computed in chunks of ``chunk`` rows sorted by token count.

    All columns' sequences are pooled and sorted by length; each chunk is cut to its own longest sequence, so
    little padding is computed, and the rows come back in their columns' order. Attention masks keep padding
    out of every row, so the embeddings equal one padded forward per column up to float rounding (tested).
    """
    import torch
    import torch.nn.functional as F

    width = max(int(c["attention_mask"].shape[1]) for c in columns)
    keys = [
        k for k, v in columns[0].items() if isinstance(v, torch.Tensor) and v.ndim == 2 and not v.is_floating_point()
    ]
    pooled = {k: torch.cat([F.pad(c[k], (0, width - int(c[k].shape[1]))) for c in columns]) for k in keys}
    lengths = pooled["attention_mask"].sum(dim=1)
    order = torch.argsort(lengths, stable=True)
    pieces = []
    for start in range(0, len(order), chunk):
        rows = order[start : start + chunk]
        longest = max(int(lengths[rows].max()), 1)
        pieces.append(model({k: v[rows, :longest] for k, v in pooled.items()})["sentence_embedding"])
    embedded = torch.cat(pieces)[torch.argsort(order)]
    return list(torch.split(embedded, [int(c["attention_mask"].shape[0]) for c in columns]))


class _DropoutStreams:
    """Thread-local random streams for the LoRA dropout of sharded steps: shard ``k`` of step ``s`` draws from a
    generator seeded by (seed, s, k), so the masks do not depend on how the threads interleave."""

    def __init__(self) -> None:
        self.local = threading.local()

    def use(self, seed: int, step: int, shard: int) -> None:
        import torch

        generator = torch.Generator()
        generator.manual_seed(int(np.random.SeedSequence([seed, step, shard]).generate_state(1)[0]))
        self.local.generator = generator

    def generator(self) -> Any:
        return getattr(self.local, "generator", None)


def _seeded_dropout(p: float, streams: _DropoutStreams) -> Any:
    """A dropout module that draws its mask from the calling thread's stream (torch's default one outside a shard)."""
    import torch

    class StreamDropout(torch.nn.Module):  # type: ignore[misc]  # torch is Any to mypy here
        def __init__(self) -> None:
            super().__init__()
            self.p = p

        def forward(self, x: Any) -> Any:
            generator = streams.generator()
            if not self.training or self.p == 0.0:
                return x
            if generator is None:
                return torch.nn.functional.dropout(x, self.p, True)
            keep = torch.empty_like(x).bernoulli_(1.0 - self.p, generator=generator)
            return x * keep / (1.0 - self.p)

    return StreamDropout()


def _triplet_loss(model: Any, cfg: FinetuneConfig) -> Any:
    """``TripletLoss`` (cosine distance, ``cfg.margin``), with length-sorted chunks when ``cfg.length_chunk``;
    ``backward_in_shards`` runs forward and backward of batch shards side by side on threads."""
    from sentence_transformers.losses import TripletDistanceMetric, TripletLoss

    chunk = cfg.length_chunk

    class LengthSortedTripletLoss(TripletLoss):  # type: ignore[misc]  # sentence-transformers is Any to mypy
        def forward(self, sentence_features: Any, labels: Any) -> Any:
            if chunk is None:
                return super().forward(sentence_features, labels)
            embeddings = length_sorted_embeddings(self.model, list(sentence_features), chunk)
            return self.compute_loss_from_embeddings(embeddings, labels)

        def backward_in_shards(self, columns: list[dict[str, Any]], step: int, shards: int, streams: Any) -> Any:
            """The batch's mean loss (detached), its gradient accumulated from ``shards`` row ranges, each
            computed on its own thread (one torch thread each); shard losses are weighted by their rows, so the
            gradient is the whole batch's. Two shards add in either order to the same floats."""
            import torch

            rows = int(columns[0]["attention_mask"].shape[0])
            bounds = np.linspace(0, rows, min(shards, rows) + 1).astype(int)

            def run(shard: int) -> Any:
                begin, end = int(bounds[shard]), int(bounds[shard + 1])
                streams.use(cfg.seed, step, shard)
                part = [{k: v[begin:end] for k, v in c.items() if k in TOKEN_INPUTS} for c in columns]
                value = self.forward(part, None) * ((end - begin) / rows)
                value.backward()
                return value.detach()

            with ThreadPoolExecutor(len(bounds) - 1, thread_name_prefix="vlmgloc-train") as pool:
                return torch.stack(list(pool.map(run, range(len(bounds) - 1)))).sum()

    return LengthSortedTripletLoss(model, distance_metric=TripletDistanceMetric.COSINE, triplet_margin=cfg.margin)


def add_lora(model: Any, cfg: FinetuneConfig) -> None:
    """Give ``model`` the untrained LoRA adapter of ``cfg``, MiniLM's own dropout off when ``cfg.freeze_base_dropout``."""
    import torch
    from peft import LoraConfig

    if cfg.freeze_base_dropout:
        for module in model.modules():
            if isinstance(module, torch.nn.Dropout):
                module.p = 0.0
    model.add_adapter(
        LoraConfig(
            r=cfg.rank,
            lora_alpha=cfg.lora_alpha,
            lora_dropout=cfg.lora_dropout,
            target_modules=list(cfg.target_modules),
            bias="none",
        )
    )


def _mean_loss(model: Any, triplets: Sequence[Triplet], cfg: FinetuneConfig) -> float:
    if not triplets:
        return 0.0
    a = encode_with(model, [t.anchor for t in triplets])
    p = encode_with(model, [t.positive for t in triplets])
    n = encode_with(model, [t.negative for t in triplets])
    return float(triplet_losses(a, p, n, cfg.margin).mean())


def train_lora(
    triplets: Sequence[Triplet],
    cfg: FinetuneConfig,
    encoder_cfg: EncoderConfig | None = None,
    progress: bool = True,
    loss_triplets: Sequence[Triplet] | None = None,
) -> TrainedAdapter:
    """LoRA on the base model's attention ``target_modules`` with ``TripletLoss`` through ``SentenceTransformerTrainer``.

    The mean triplet loss (eval mode, no dropout) over ``loss_triplets`` (default: the training
    triplets) is measured before and after training. MiniLM's own dropout is switched off when
    ``cfg.freeze_base_dropout`` (LoRA keeps ``cfg.lora_dropout``).
    """
    if not triplets:
        raise ConfigError("no training triplet: the mapping run gave no usable positive pair with a far negative")
    try:
        import peft  # noqa: F401  # add_lora needs it: missing, it is the train extra's message, not a traceback
        import torch
        from datasets import Dataset as HfDataset
        from transformers import TrainerCallback, set_seed
    except ImportError as error:
        raise MissingDependencyError.for_extra(error.name or "peft", "train") from None

    encoder_cfg = encoder_cfg or EncoderConfig()
    model = _load_base(encoder_cfg)
    measured = list(loss_triplets) if loss_triplets is not None else list(triplets)
    loss_before = _mean_loss(model, measured, cfg)
    inference_length = model.max_seq_length
    set_seed(cfg.seed)
    add_lora(model, cfg)
    model.max_seq_length = min(cfg.max_seq_length, inference_length)
    data = HfDataset.from_dict(
        {
            "anchor": [t.anchor for t in triplets],
            "positive": [t.positive for t in triplets],
            "negative": [t.negative for t in triplets],
        }
    )
    loss = _triplet_loss(model, cfg)
    history: list[float] = []
    step_seconds: list[float] = []
    tokens = [0, 0]  # real, computed (padded) token positions of the training forwards

    counting = threading.Lock()

    def count_tokens(module: Any, inputs: tuple[Any, ...]) -> None:
        mask = inputs[0]["attention_mask"]
        with counting:
            tokens[0] += int(mask.sum())
            tokens[1] += int(mask.numel())

    class _Progress(TrainerCallback):  # type: ignore[misc]  # transformers is Any to mypy (not followed)
        """Rich progress bar over optimizer steps, with the running loss; collects the loss history."""

        def __init__(self) -> None:
            self.bar: Any = None
            self.task: Any = None
            self.step_started = time.perf_counter()

        def on_train_begin(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
            if progress:
                from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

                self.bar = Progress(
                    TextColumn("fine-tuning LoRA"),
                    BarColumn(),
                    MofNCompleteColumn(),
                    TextColumn("loss {task.fields[loss]}"),
                    TimeRemainingColumn(),
                    transient=True,
                )
                self.bar.start()
                self.task = self.bar.add_task("train", total=state.max_steps, loss="-")

        def on_log(
            self, args: Any, state: Any, control: Any, logs: dict[str, Any] | None = None, **kwargs: Any
        ) -> None:
            if logs and "loss" in logs:
                history.append(float(logs["loss"]))
                if self.bar is not None:
                    self.bar.update(self.task, loss=f"{float(logs['loss']):.4f}")

        def on_step_begin(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
            self.step_started = time.perf_counter()

        def on_step_end(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
            step_seconds.append(time.perf_counter() - self.step_started)
            if self.bar is not None:
                self.bar.update(self.task, completed=state.global_step)

        def on_train_end(self, args: Any, state: Any, control: Any, **kwargs: Any) -> None:
            if self.bar is not None:
                self.bar.stop()

    from vlmgloc.semantic.encoder import usable_cores

    workers = (
        1 if encoder_cfg.device != "cpu" else int(cfg.train_workers or (1 if cfg.torch_threads else usable_cores()))
    )
    streams = _DropoutStreams()
    if workers > 1:
        for module in model.modules():
            dropouts = getattr(module, "lora_dropout", None)
            if isinstance(dropouts, torch.nn.ModuleDict):
                for key, layer in list(dropouts.items()):
                    if isinstance(layer, torch.nn.Dropout):
                        dropouts[key] = _seeded_dropout(float(layer.p), streams)
    threads = torch.get_num_threads()
    if workers > 1:
        torch.set_num_threads(1)
    elif cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    counter = model.register_forward_pre_hook(count_tokens)
    try:
        trainer_output, train_s = _run_trainer(model, data, loss, cfg, encoder_cfg, _Progress(), workers, streams)
    finally:
        counter.remove()
        torch.set_num_threads(threads)
    model.max_seq_length = inference_length
    model.eval()
    loss_after = _mean_loss(model, measured, cfg)
    return TrainedAdapter(
        model,
        int(trainer_output.global_step),
        train_s,
        history,
        loss_before,
        loss_after,
        step_seconds,
        tokens[0],
        tokens[1],
    )


def _run_trainer(
    model: Any,
    data: Any,
    loss: Any,
    cfg: FinetuneConfig,
    encoder_cfg: EncoderConfig,
    callback: Any,
    workers: int = 1,
    streams: _DropoutStreams | None = None,
) -> tuple[Any, float]:
    """One ``SentenceTransformerTrainer.train()`` in a scratch output folder (nothing is checkpointed); with
    ``workers`` > 1 each step's forward and backward run as that many batch shards side by side."""
    from sentence_transformers import SentenceTransformerTrainer, SentenceTransformerTrainingArguments
    from transformers.trainer_callback import PrinterCallback

    class ShardedTrainer(SentenceTransformerTrainer):  # type: ignore[misc]  # sentence-transformers is Any to mypy
        def training_step(self, model: Any, inputs: dict[str, Any], num_items_in_batch: Any = None) -> Any:
            if workers == 1:
                return super().training_step(model, inputs, num_items_in_batch)
            model.train()
            inputs = self._prepare_inputs(inputs)
            inputs.pop("dataset_name", None)
            columns, _ = self.collect_features(inputs)
            return self.loss.backward_in_shards(columns, int(self.state.global_step), workers, streams)

    with tempfile.TemporaryDirectory(prefix="vlmgloc-finetune-") as scratch:
        args = SentenceTransformerTrainingArguments(
            output_dir=scratch,
            num_train_epochs=cfg.epochs,
            max_steps=cfg.max_steps if cfg.max_steps else -1,
            per_device_train_batch_size=cfg.batch_size,
            learning_rate=cfg.learning_rate,
            seed=cfg.seed,
            data_seed=cfg.seed,
            save_strategy="no",
            report_to="none",
            logging_steps=1,
            disable_tqdm=True,
            use_cpu=encoder_cfg.device == "cpu",
            dataloader_num_workers=0,
        )
        trainer = ShardedTrainer(model=model, args=args, train_dataset=data, loss=loss, callbacks=[callback])
        trainer.remove_callback(PrinterCallback)  # our progress bar shows the loss; no dict per step on stdout
        started = time.perf_counter()
        output = trainer.train()
        return output, time.perf_counter() - started
