"""LoRA training of MiniLM with ``TripletLoss`` through ``SentenceTransformerTrainer`` (torch imported lazily)."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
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
    "train_lora",
    "encode_with",
]

BASE_MODEL = "all-MiniLM-L6-v2"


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
        import torch
        from datasets import Dataset as HfDataset
        from peft import LoraConfig
        from sentence_transformers.losses import TripletDistanceMetric, TripletLoss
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
    model.add_adapter(
        LoraConfig(
            r=cfg.rank,
            lora_alpha=cfg.lora_alpha,
            lora_dropout=cfg.lora_dropout,
            target_modules=list(cfg.target_modules),
            bias="none",
        )
    )
    model.max_seq_length = min(cfg.max_seq_length, inference_length)
    data = HfDataset.from_dict(
        {
            "anchor": [t.anchor for t in triplets],
            "positive": [t.positive for t in triplets],
            "negative": [t.negative for t in triplets],
        }
    )
    loss = TripletLoss(model, distance_metric=TripletDistanceMetric.COSINE, triplet_margin=cfg.margin)
    history: list[float] = []

    class _Progress(TrainerCallback):  # type: ignore[misc]  # transformers is Any to mypy (not followed)
        """Rich progress bar over optimizer steps, with the running loss; collects the loss history."""

        def __init__(self) -> None:
            self.bar: Any = None
            self.task: Any = None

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


def _run_trainer(
    model: Any, data: Any, loss: Any, cfg: FinetuneConfig, encoder_cfg: EncoderConfig, callback: Any
) -> tuple[Any, float]:
    """One ``SentenceTransformerTrainer.train()`` in a scratch output folder (nothing is checkpointed)."""
    from sentence_transformers import SentenceTransformerTrainer, SentenceTransformerTrainingArguments
    from transformers.trainer_callback import PrinterCallback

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
        trainer = SentenceTransformerTrainer(
            model=model, args=args, train_dataset=data, loss=loss, callbacks=[callback]
        )
        trainer.remove_callback(PrinterCallback)  # our progress bar shows the loss; no dict per step on stdout
        started = time.perf_counter()
        output = trainer.train()
        return output, time.perf_counter() - started
