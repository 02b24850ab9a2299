"""FCS-MCL's count scale: measured as the share of the map's view a query reports (known answers)."""

from __future__ import annotations

import numpy as np

from vlmgloc.config import FcsConfig
from vlmgloc.filter.fcs import COUNT_SCALE_RANGE, count_scale_of
from vlmgloc.filter.semantic_model import class_vector_log_likelihood


def _vectors(counts: list[list[float]]) -> np.ndarray:
    out = np.zeros((len(counts), len(counts[0]), 3))
    out[:, :, 0] = counts
    return out


def test_count_scale_is_the_median_reported_share_of_the_view():
    cells = _vectors([[6, 4], [10, 10], [0, 0]])  # 10, 20 and 0 items in view
    queries = _vectors([[3, 2], [2, 2], [9, 9], [1, 0]])
    near = np.array(
        [
            [True, False, False],  # 5 of 10
            [False, True, False],  # 4 of 20
            [True, True, False],  # 18 of the near cells' mean 15
            [False, False, True],  # the near cell sees nothing: left out
        ]
    )
    assert count_scale_of(queries, cells, near) == np.median([0.5, 0.2, 1.2])
    assert count_scale_of(queries[:1] * 0, cells, near[:1]) == COUNT_SCALE_RANGE[0]  # clipped
    assert count_scale_of(queries[3:], cells, near[3:]) == 1.0  # nothing to measure on


def test_scaled_counts_favour_the_cell_that_sees_what_the_query_reports():
    """A query of 3 + 2 items: the true cell sees 9 + 6 (a third of it reported), a wall-facing cell 3 + 2.
    Raw counts prefer the wall; counts scaled by a third prefer the true cell."""
    query = _vectors([[3, 2]])[0]
    cells = _vectors([[9, 6], [3, 2]])
    cells[:, :, 1:] = query[None, :, 1:]  # same distances and bearings: only counts differ
    raw = class_vector_log_likelihood(query, cells, FcsConfig(count_scale=1.0))
    scaled = class_vector_log_likelihood(query, cells, FcsConfig(count_scale=1 / 3))
    assert raw[1] > raw[0] and scaled[0] > scaled[1]
    assert scaled[0] == 0.0  # a third of the view is exactly what was reported: no penalty
