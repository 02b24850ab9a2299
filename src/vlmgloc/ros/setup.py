"""Wiring shared by the ROS 1 node and ``localize-bag``: dataset + semantic map + VLM -> LiveLocalizer."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from vlmgloc.categories import Domain, Method, VlmBackendName, choices
from vlmgloc.errors import ConfigError
from vlmgloc.live import LiveLocalizer, LiveObserver
from vlmgloc.localization import Localization, open_localization
from vlmgloc.ros.params import NodeParams

if TYPE_CHECKING:
    from vlmgloc.config import Config
    from vlmgloc.data import Dataset
    from vlmgloc.perception.perceiver import ImageAnnotator
    from vlmgloc.perception.vlm.base import VlmBackend
    from vlmgloc.semantic.semantic_map import SemanticMap

__all__ = ["LiveSetup", "build_live", "NO_VLM"]

NO_VLM = "none"
"""The ``vlm`` of a node that ignores images (scans only); any other is a :class:`VlmBackendName`."""


@dataclass
class LiveSetup:
    """What :func:`build_live` made, and the observers (a viewer) the node hands its inputs to."""

    live: LiveLocalizer
    dataset: Dataset
    semantic_map: SemanticMap | None
    config: Config
    localization: Localization
    observers: tuple[LiveObserver, ...] = ()


def build_live(
    dataset_dir: str | Path,
    node: NodeParams,
    semantic_map_dir: str | Path | None = None,
    method: str = "vlmgloc",
    vlm: str = "replay",
    model: str | None = None,
    base_url: str | None = None,
    preset_name: str | None = None,
    config_file: str | Path | None = None,
    threaded: bool = True,
    vlm_latency_s: float = 0.0,
    timeout_s: float = 60.0,
    api_key_env: str | None = None,
) -> LiveSetup:
    """A ready :class:`LiveLocalizer` for the dataset's map.

    ``vlm``: ``replay`` (the dataset's stored annotations, matched by image bytes), ``openai`` /
    ``gemini`` (a live VLM), or ``none`` (images ignored: scans only). ``threaded``: VLM requests on
    worker threads (a robot) or inline at bag time (``vlm_latency_s`` after capture). ``api_key_env``:
    the environment variable holding the key for a ``base_url`` server (a provider's own key goes only
    to that provider).
    """
    from vlmgloc.config import load_config
    from vlmgloc.data import Dataset

    if vlm != NO_VLM and vlm not in set(VlmBackendName):
        raise ConfigError(f"unknown VLM '{vlm}' (choose {choices(VlmBackendName)}, or {NO_VLM})")
    data = Dataset.open(dataset_dir)
    config = node.apply_to_config(load_config(preset_name or data.domain, config_file, None))
    setup = open_localization(data, method, config, semantic_map_dir=semantic_map_dir)
    perceiver = None
    if setup.method != Method.AMCL:
        annotator = None if vlm == NO_VLM else _annotator(data, vlm, model, base_url, timeout_s, api_key_env)
        perceiver = setup.perceiver(annotator)
    params = node.live_params(method).model_copy(update={"vlm_latency_s": vlm_latency_s})
    live = setup.live(params, perceiver=perceiver, threaded=threaded)
    return LiveSetup(live, data, setup.semantic_map, setup.config, setup)


def _annotator(
    data: Dataset, vlm: str, model: str | None, base_url: str | None, timeout_s: float, api_key_env: str | None = None
) -> ImageAnnotator:
    from vlmgloc.perception.perceiver import ImageAnnotator
    from vlmgloc.perception.vlm.client import VlmClient

    if vlm == VlmBackendName.REPLAY:
        from vlmgloc.perception.vlm.replay import ReplayBackend

        backend: VlmBackend = ReplayBackend(data)
    else:
        from vlmgloc.perception.vlm import make_backend

        backend = make_backend(vlm, model=model, base_url=base_url, timeout_s=timeout_s, api_key_env=api_key_env)
    if data.domain == Domain.GROCERY:
        raise ConfigError(
            "live grocery images need the product detector; this build wires the lab front end only "
            "(give annotations, or use --vlm none)"
        )
    return ImageAnnotator(VlmClient(backend), data.domain)
