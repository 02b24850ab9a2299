"""The adapter folder: peft's files plus ``manifest.json`` (format, provenance hashes, metrics)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vlmgloc.semantic.finetune.training import TrainedAdapter
from vlmgloc.semantic.triplets import Triplet

if TYPE_CHECKING:
    from vlmgloc.data import Dataset

__all__ = [
    "MANIFEST_NAME",
    "MANIFEST_FORMAT",
    "dataset_hash",
    "triplets_hash",
    "save_adapter",
]

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "vlmgloc-lora-adapter/1"


def dataset_hash(dataset: Dataset) -> str:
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
