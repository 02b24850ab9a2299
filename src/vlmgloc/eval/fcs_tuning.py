"""FCS-MCL's likelihood parameters tuned on a dataset's mapping sequences (never its test trajectories).

The evaluation tunes FCS-MCL this way before its runs (cached per map), and ``vlmgloc localize
--method fcs --tune-fcs`` does the same for one run; the search itself is
:func:`vlmgloc.filter.fcs.tune_fcs_parameters`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vlmgloc.config import Config
from vlmgloc.errors import LocalizationError
from vlmgloc.semantic.observations import SemanticObservationBuilder

if TYPE_CHECKING:
    from vlmgloc.data import Dataset, Frame
    from vlmgloc.filter.fcs import FcsTuning
    from vlmgloc.semantic.semantic_map import SemanticMap

__all__ = ["fcs_queries_from_frames", "tune_fcs_on_mapping"]


def fcs_queries_from_frames(
    builder: SemanticObservationBuilder, frames: Sequence[Frame], max_queries: int = 200
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(Q, C, 3) class vectors and (Q, 3) gt poses of annotated frames with ground truth (evenly
    thinned to ``max_queries``): the tuning data for :func:`vlmgloc.filter.fcs.tune_fcs_parameters`."""
    vectors, truths = [], []
    for frame in frames:
        if frame.gt is None or frame.annotation is None:
            continue
        scene = builder.scene(frame.annotation)
        if scene is None or scene[1] is None:
            continue
        vectors.append(scene[1])
        truths.append(frame.gt)
    if len(vectors) > max_queries:
        pick = np.linspace(0, len(vectors) - 1, max_queries).astype(np.int64)
        vectors, truths = [vectors[i] for i in pick], [truths[i] for i in pick]
    c = len(builder.class_names)
    return np.asarray(vectors, dtype=np.float64).reshape(-1, c, 3), np.asarray(truths, dtype=np.float64).reshape(-1, 3)


def tune_fcs_on_mapping(
    dataset: Dataset, semantic_map: SemanticMap, config: Config, rng: np.random.Generator, max_queries: int = 200
) -> FcsTuning:
    """Tune FCS-MCL on the dataset's mapping sequences (never its test trajectories).

    Returns a :class:`vlmgloc.filter.fcs.FcsTuning`; ``.best`` goes into ``config.fcs``.
    """
    from vlmgloc.filter.fcs import tune_fcs_parameters

    builder = SemanticObservationBuilder(config, None, semantic_map.class_names, dataset.camera, dataset.domain)
    frames = [frame for sequence in dataset.mapping_sequences() for frame in sequence.frames()]
    queries, truths = fcs_queries_from_frames(builder, frames, max_queries)
    if len(queries) == 0:
        raise LocalizationError(
            "the mapping sequences have no annotated frames with gt to tune FCS-MCL on", path=dataset.root
        )
    return tune_fcs_parameters(semantic_map, queries, truths, rng, base=config.fcs)
