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


def test_a_change_series_moves_or_removes_its_share(lab, grocery) -> None:
    from vlmgloc.sim.change import change_series_config

    for world in (lab, grocery):
        cfg = change_series_config(ChangeConfig(), world.domain, 0.6)
        later, log = apply_month_change(world, cfg, np.random.default_rng(4))
        movable = [o for o in world.objects if o.perm == "QS" and o.cls in cfg.movable_classes]
        changed = {m["id"] for m in log.moved} | set(log.removed)
        # a swap moves its partner too, a move that would block a route is undone: about 60 %, not exactly
        assert 0.5 * len(movable) <= len(changed) <= 0.7 * len(movable)
        if world.domain == "grocery":  # a restock refills every sold-out slot with a new product
            assert len(log.added) == len(log.removed) > 0
            names = {o.attributes["product_name"] for o in later.objects if o.cls == "product"}
            assert all(later.by_id()[a].attributes["product_name"] in names for a in log.added)


def test_simulate_writes_update_runs_without_ground_truth(tmp_path) -> None:
    from tests.fixtures.worlds import small_config
    from vlmgloc.data import read_tum
    from vlmgloc.sim import simulate

    dataset = simulate(
        "lab",
        tmp_path / "d",
        seed=2,
        n_trajectories=1,
        config=small_config("lab"),
        progress=False,
        change_fraction=0.6,
        update_runs=2,
        update_duration_s=15.0,
    )
    assert dataset.update_names == ["update_00", "update_01"]
    frames = dataset.sequence("update_00").load()
    assert frames and all(f.gt is None and f.scan is not None and f.annotation is not None for f in frames)
    truth = read_tum(tmp_path / "d" / "sim" / "update_truth" / "update_00.tum")
    assert np.allclose(truth.t, [f.t for f in frames])
    assert (tmp_path / "d" / "sim" / "world_test.json").is_file()
    assert all(f.gt is not None for f in dataset.sequence("test_00").load())
    assert dataset.info.source["change_fraction"] == 0.6
