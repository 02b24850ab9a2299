"""What an evaluation prepares before its runs: semantic maps, observation caches and their keys.

Each map-side configuration gets one semantic map under ``OUT/maps/<variant>`` and each (sequence,
encoder, perception settings) one observation cache under ``OUT/cache``, both reused while their key
(a hash of everything they depend on) matches. FCS-MCL's likelihood is tuned on the mapping
sequences once per map. Also the layout of the runs' estimate files and the ground truth they are
scored against.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config
from vlmgloc.data.contract import Frame
from vlmgloc.data.dataset import Dataset
from vlmgloc.errors import DatasetError, VlmGlocError
from vlmgloc.eval.ablations import BASELINE, map_side_settings, result_settings
from vlmgloc.eval.observation_cache import ObservationTable
from vlmgloc.eval.runner import config_hash

__all__ = [
    "file_hash",
    "estimate_path",
    "ground_truth",
    "encoder_identity",
    "Encoders",
    "prepare_map",
    "prepare_observations",
    "tuned_fcs",
    "map_vocabulary",
    "Maps",
]

log = logging.getLogger(__name__)


def file_hash(path: Path) -> str:
    digest = hashlib.sha1()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def estimate_path(out_dir: Path, method: str, variant: str, sequence: str, seed: int) -> Path:
    """Where a run's TUM estimate goes (baseline runs under ``estimates/<method>/``)."""
    base = out_dir / "estimates"
    if variant != BASELINE:
        base = base / "ablations" / variant
    return base / method / f"{sequence}_seed{seed}.tum"


def ground_truth(frames: Sequence[Frame], sequence: str, root: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    missing = [i for i, f in enumerate(frames) if f.gt is None]
    if missing:
        raise DatasetError(
            f"test sequence '{sequence}' has {len(missing)} frame(s) without gt (first: frame "
            f"{missing[0]}); evaluation needs ground truth",
            path=Path(root) / "sequences" / sequence,
        )
    t = np.array([f.t for f in frames], dtype=np.float64)
    return t, np.array([f.gt for f in frames], dtype=np.float64)


def encoder_identity(config: Config) -> dict[str, Any]:
    identity: dict[str, Any] = result_settings(config)["encoder"]
    if config.encoder.adapter:
        from vlmgloc.semantic.encoder import adapter_fingerprint

        identity["adapter"] = adapter_fingerprint(config.encoder.adapter)
    return identity


class Encoders:
    """Loads each distinct encoder once, only if something must be built."""

    def __init__(self) -> None:
        self._loaded: dict[str, Any] = {}

    def get(self, config: Config) -> Any:
        key = config_hash(config.encoder.model_dump(mode="json"))
        if key not in self._loaded:
            from vlmgloc.semantic.encoder import load_encoder

            log.info(
                "loading encoder %s%s",
                config.encoder.model,
                f" + adapter {config.encoder.adapter}" if config.encoder.adapter else "",
            )
            self._loaded[key] = load_encoder(config.encoder)
        return self._loaded[key]


def prepare_map(
    dataset: Dataset, variant: str, config: Config, key: str, out_dir: Path, encoders: Encoders, progress: bool
) -> Path:
    """Build (or reuse) the semantic map for a map-side configuration under ``OUT/maps/<variant>``."""
    from vlmgloc.semantic.build import build_semantic_map
    from vlmgloc.semantic.semantic_map import SemanticMap

    folder = out_dir / "maps" / variant
    key_file = folder / "evaluation-key.txt"
    if key_file.is_file() and key_file.read_text().strip() == key:
        try:
            SemanticMap.load(folder, occupancy_map=dataset.map)
            log.info("reusing semantic map %s", folder)
            return folder
        except VlmGlocError as error:
            log.warning("rebuilding semantic map: %s", error)
    log.info("building semantic map for variant '%s' in %s", variant, folder)
    started = time.perf_counter()
    semantic_map = build_semantic_map(dataset, config, encoders.get(config), progress=progress)
    semantic_map.save(folder)
    key_file.write_text(key + "\n")
    log.info(
        "semantic map built in %.1f s (%d cells, %d strings)",
        time.perf_counter() - started,
        semantic_map.n_cells,
        len(semantic_map.strings),
    )
    return folder


def prepare_observations(
    dataset: Dataset,
    sequence: str,
    config: Config,
    class_names: Sequence[str],
    dim: int,
    key: str,
    path: Path,
    encoders: Encoders,
) -> Path:
    """Compute (or reuse) one sequence's query observations for one encoder + perception configuration."""
    if ObservationTable.key_of(path) == key:
        return path
    from vlmgloc.semantic.observations import SemanticObservationBuilder

    frames = dataset.sequence(sequence).load()
    builder = SemanticObservationBuilder(config, encoders.get(config), class_names, dataset.camera, dataset.domain)
    observations = builder.build_observations(frames)
    table = ObservationTable.from_observations(observations, [f.t for f in frames], dim, len(class_names))
    return table.save(path, key)


def tuned_fcs(dataset: Dataset, config: Config, map_folder: Path, key: str) -> Config:
    """``config`` with FCS-MCL's likelihood parameters chosen on the mapping sequences (cached by key)."""

    from vlmgloc.config import FcsConfig
    from vlmgloc.eval.fcs_tuning import tune_fcs_on_mapping
    from vlmgloc.semantic.semantic_map import SemanticMap

    path = map_folder / f"fcs-tuning-{key}.json"
    if path.is_file():
        best = FcsConfig.model_validate(json.loads(path.read_text())["best"])
    else:
        log.info("tuning FCS-MCL's likelihood on the mapping sequences (never the test trajectories)")
        started = time.perf_counter()
        semantic_map = SemanticMap.load(map_folder, occupancy_map=dataset.map)
        tuning = tune_fcs_on_mapping(dataset, semantic_map, config, np.random.default_rng(0))
        best = tuning.best
        path.write_text(
            json.dumps(
                {"best": best.model_dump(mode="json"), "score": tuning.score, "queries": tuning.n_queries}, indent=1
            )
        )
        log.info("FCS-MCL tuned in %.1f s: %s", time.perf_counter() - started, best.model_dump())
    return config.model_copy(update={"fcs": best})


def map_vocabulary(folder: Path) -> tuple[list[str], int]:
    """The FCS class names and embedding size of a saved semantic map (what the observations must match)."""
    from vlmgloc.semantic.semantic_map import SemanticMap

    semantic_map = SemanticMap.load(folder)
    return list(semantic_map.class_names), semantic_map.dim


class Maps:
    """Semantic maps of one evaluation, one per map-side configuration (built once, reused by key)."""

    def __init__(self, dataset: Dataset, out_dir: Path, encoders: Encoders, progress: bool, given: Path | None = None):
        self.dataset, self.out_dir, self.encoders, self.progress = dataset, out_dir, encoders, progress
        self.given = given
        self.occupancy_hash = dataset.map.content_hash
        self.mapping_hash = config_hash(
            [file_hash(s.frames_path) for s in dataset.mapping_sequences() if s.frames_path.is_file()]
        )
        self._folders: dict[str, Path] = {}

    def key(self, config: Config) -> str:
        from vlmgloc.semantic.detections import camera_mount_of

        parts: list[object] = [
            map_side_settings(config),
            encoder_identity(config),
            self.occupancy_hash,
            self.mapping_hash,
        ]
        mount = camera_mount_of(self.dataset)
        if mount is not None:  # only datasets with extrinsics: the keys of the others stay as they were
            parts.append(list(mount))
        return config_hash(*parts)

    def folder(self, variant: str, config: Config) -> Path:
        key = self.key(config)
        if key not in self._folders and self.given is not None and variant == BASELINE:
            from vlmgloc.semantic.semantic_map import SemanticMap

            SemanticMap.load(self.given, occupancy_map=self.dataset.map)
            log.info("using the given semantic map %s", self.given)
            self._folders[key] = Path(self.given)
        if key not in self._folders:
            self._folders[key] = prepare_map(
                self.dataset, variant, config, key, self.out_dir, self.encoders, self.progress
            )
        return self._folders[key]
