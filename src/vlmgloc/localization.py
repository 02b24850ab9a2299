"""One setup for every entry point: dataset + method + config -> what a localizer needs.

:func:`open_localization` is where ``vlmgloc localize``, the evaluation's runs, the demo replay,
``vlmgloc replay``, the ROS node and ``localize-bag`` get their occupancy map, semantic map (loaded
and checked against the dataset's occupancy map and camera here, :func:`load_semantic_map`), query
encoder (the encoder the map was built with, here, :func:`query_encoder`) and observation builder.
:meth:`Localization.live` then makes the one stepping loop, ``vlmgloc.live.LiveLocalizer``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from vlmgloc.categories import SEMANTIC_METHODS, Method
from vlmgloc.config import Config
from vlmgloc.errors import LocalizationError, SemanticMapError
from vlmgloc.semantic.observations import SemanticObservationBuilder

if TYPE_CHECKING:
    from vlmgloc.data import Dataset, Frame
    from vlmgloc.filter.types import SemanticObservation
    from vlmgloc.live import LiveLocalizer, LiveParams, Perceiver
    from vlmgloc.maps import OccupancyMap
    from vlmgloc.perception.perceiver import ImageAnnotator
    from vlmgloc.semantic.encoder import TextEncoder
    from vlmgloc.semantic.semantic_map import SemanticMap

__all__ = ["Localization", "open_localization", "load_semantic_map", "query_encoder", "check_method"]

log = logging.getLogger(__name__)


def check_method(method: str) -> Method:
    """``method`` as a :class:`Method`, or a clear error naming the choices."""
    if method not in tuple(Method):
        raise LocalizationError(f"unknown method '{method}' (choose from {', '.join(Method)})")
    return Method(method)


def load_semantic_map(
    dataset: Dataset, folder: str | Path | None = None, warn: Callable[[str], None] | None = None
) -> SemanticMap:
    """The semantic map in ``folder`` (default ``DATASET/semantic_map``), checked against the dataset's
    occupancy map (a mismatch is an error) and camera (a map built for another camera is used with a
    warning: ``warn``, default the log)."""
    from vlmgloc.semantic.semantic_map import SemanticMap
    from vlmgloc.semantic.visibility import map_camera_mismatch

    semantic_map = SemanticMap.load(
        Path(folder) if folder is not None else dataset.root / "semantic_map", occupancy_map=dataset.map
    )
    mismatch = map_camera_mismatch(semantic_map.visibility, dataset.camera)
    if mismatch is not None:
        (warn or log.warning)(mismatch)
    return semantic_map


def _name_encoder(config: Config, semantic_map: SemanticMap, name: str | None) -> None:
    """Set ``config.encoder`` to ``name`` (minilm, hashing or a LoRA adapter folder), else to the
    encoder the map's own config names."""
    if name is None:
        built_with = semantic_map.config.get("encoder") if isinstance(semantic_map.config, dict) else None
        if isinstance(built_with, dict):
            config.encoder.model = str(built_with.get("model", config.encoder.model))
            config.encoder.adapter = built_with.get("adapter")
    elif name.lower() == "hashing":
        config.encoder.model, config.encoder.adapter = "hashing", None
    elif name.lower() in ("minilm", "all-minilm-l6-v2"):
        config.encoder.model, config.encoder.adapter = "all-MiniLM-L6-v2", None
    else:
        config.encoder.adapter = str(Path(name).expanduser())


def query_encoder(
    config: Config,
    semantic_map: SemanticMap,
    name: str | TextEncoder | None = None,
    folder: str | Path | None = None,
) -> TextEncoder:
    """The query encoder: ``name`` (minilm, hashing or a LoRA adapter folder, or an encoder object used
    as given), else the encoder the map was built with; it must match the map's fingerprint.
    ``config.encoder`` is updated to what was loaded (so the config written beside a result names it)."""
    from vlmgloc.semantic.encoder import load_encoder

    if name is None or isinstance(name, str):
        _name_encoder(config, semantic_map, name)
        encoder = load_encoder(config.encoder)
    else:
        encoder = name
    if semantic_map.encoder_fingerprint and encoder.fingerprint != semantic_map.encoder_fingerprint:
        raise SemanticMapError(
            f"semantic map was built with encoder '{semantic_map.encoder_fingerprint}', but the query encoder is "
            f"'{encoder.fingerprint}': pass the matching --encoder or rebuild the map",
            path=None if folder is None else Path(folder),
        )
    return encoder


@dataclass
class Localization:
    """What one localization of a dataset needs, made by :func:`open_localization`.

    Attributes:
        dataset: the dataset (its occupancy map, camera, domain).
        method: the localization method.
        config: the resolved configuration (``encoder`` set to the query encoder's).
        semantic_map: the semantic map (None for AMCL).
        encoder: the query encoder (VLM-GLoc only; None otherwise).
        builder: annotations -> observations as the map was built (None for AMCL, and where the
            caller brings its observations: ``open_localization(..., observations_ready=True)``).
    """

    dataset: Dataset
    method: Method
    config: Config
    semantic_map: SemanticMap | None
    encoder: TextEncoder | None
    builder: SemanticObservationBuilder | None

    @property
    def occupancy_map(self) -> OccupancyMap:
        return self.dataset.map

    @property
    def semantic(self) -> bool:
        """True for the methods that weigh particles with semantic observations."""
        return self.method in SEMANTIC_METHODS

    def _builder(self) -> SemanticObservationBuilder:
        if self.builder is None:
            raise LocalizationError(f"this {self.method} setup was opened without an observation builder")
        return self.builder

    def observations(self, frames: Sequence[Frame]) -> list[SemanticObservation | None] | None:
        """One observation per frame (every ``semantic_interval``-th annotated one), None for AMCL."""
        return self._builder().build_observations(frames) if self.semantic else None

    def perceiver(self, annotator: ImageAnnotator | None = None) -> Perceiver | None:
        """The live core's image/annotation front end with this setup's builder (None for AMCL)."""
        from vlmgloc.live import Perceiver

        return Perceiver.from_builder(annotator, self._builder()) if self.semantic else None

    def live(
        self,
        params: LiveParams | None = None,
        *,
        seed: int | None = None,
        perceiver: Perceiver | None = None,
        threaded: bool = False,
    ) -> LiveLocalizer:
        """The live core for this setup (``params.method`` is this setup's method)."""
        from vlmgloc.live import LiveLocalizer, LiveParams

        params = (params or LiveParams()).model_copy(update={"method": self.method})
        return LiveLocalizer(
            self.occupancy_map, self.semantic_map, self.config, perceiver, params, threaded=threaded, seed=seed
        )


def open_localization(
    dataset: Dataset,
    method: str,
    config: Config,
    *,
    semantic_map_dir: str | Path | None = None,
    encoder: str | TextEncoder | None = None,
    semantic_map: SemanticMap | None = None,
    warn: Callable[[str], None] | None = None,
    observations_ready: bool = False,
) -> Localization:
    """Everything ``method`` needs on ``dataset``.

    Args:
        semantic_map_dir: the semantic map folder (default ``DATASET/semantic_map``); semantic methods only.
        encoder: the query encoder's name (minilm, hashing or a LoRA adapter folder) or an encoder
            object (default: the one the map was built with); VLM-GLoc only.
        semantic_map: an already loaded map (an evaluation worker's), used as given.
        warn: where a camera mismatch of the map is said (default: the log).
        observations_ready: the caller brings the observations (the evaluation's cache, made with the
            map's encoder): no query encoder is loaded and no builder made.
    """
    chosen = check_method(method)
    if chosen not in SEMANTIC_METHODS:
        return Localization(dataset, chosen, config, None, None, None)
    if semantic_map is None:
        semantic_map = load_semantic_map(dataset, semantic_map_dir, warn)
    if observations_ready:
        return Localization(dataset, chosen, config, semantic_map, None, None)
    query = query_encoder(config, semantic_map, encoder, semantic_map_dir) if chosen == Method.VLMGLOC else None
    builder = SemanticObservationBuilder(config, query, semantic_map.class_names, dataset.camera, dataset.domain)
    return Localization(dataset, chosen, config, semantic_map, query, builder)
