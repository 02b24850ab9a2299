"""The month-later change: only quasi-static objects move, the structure and the routes stay clear."""

from __future__ import annotations

import numpy as np

from vlmgloc.sim import apply_month_change, make_lab_world
from vlmgloc.sim.config import ChangeConfig, LabWorldConfig


def test_month_later_moves_quasi_static_objects_only(lab) -> None:
    cfg = ChangeConfig()
    later, log = apply_month_change(lab, cfg, np.random.default_rng(3))
    before, after = lab.by_id(), later.by_id()
    assert log.moved and log.removed and log.added
    for oid, obj in before.items():
        if obj.perm == "S":
            assert oid in after and (after[oid].x, after[oid].y) == (obj.x, obj.y)
        if oid in after and (after[oid].x, after[oid].y) != (obj.x, obj.y):
            assert obj.perm == "QS" and obj.cls in cfg.movable_classes
    moved = {m["id"] for m in log.moved}
    movable = [o for o in lab.objects if o.perm == "QS" and o.cls in cfg.movable_classes]
    assert 0.05 * len(movable) <= len(moved) <= 0.4 * len(movable)
    assert all(oid not in after for oid in log.removed)
    assert np.array_equal(later.structure, lab.structure)
    assert np.array_equal(
        lab.occupancy().grid, make_lab_world(LabWorldConfig(), np.random.default_rng(0)).occupancy().grid
    )
    occ = later.occupancy()
    for a, b in later.edges:
        pts = later.nodes[a] + np.linspace(0, 1, 50)[:, None] * (later.nodes[b] - later.nodes[a])
        assert (occ.distance_at(pts) > 0.2).all()
