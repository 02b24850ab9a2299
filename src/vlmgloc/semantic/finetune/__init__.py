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

Modules: :mod:`.preparation` (data from a dataset), :mod:`.training` (LoRA), :mod:`.metrics`
(retrieval accuracy, triplet losses), :mod:`.artifacts` (adapter folder + manifest), :mod:`.pipeline`
(the whole run).
"""

from vlmgloc.semantic.finetune.artifacts import (
    MANIFEST_FORMAT,
    MANIFEST_NAME,
    dataset_hash,
    save_adapter,
    triplets_hash,
)
from vlmgloc.semantic.finetune.metrics import retrieval_accuracy, triplet_losses
from vlmgloc.semantic.finetune.pipeline import FinetuneResult, evaluate_encoders, finetune
from vlmgloc.semantic.finetune.preparation import (
    QuerySet,
    TripletData,
    frame_scenes,
    prepare_triplets,
    query_set,
    render_style,
    scene_pool,
)
from vlmgloc.semantic.finetune.training import BASE_MODEL, TrainedAdapter, encode_with, train_lora

__all__ = [
    "MANIFEST_NAME",
    "MANIFEST_FORMAT",
    "BASE_MODEL",
    "retrieval_accuracy",
    "triplet_losses",
    "QuerySet",
    "frame_scenes",
    "query_set",
    "render_style",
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
