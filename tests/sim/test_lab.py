"""The lab world: repeated classes, look-alike chairs, deterministic builder, the floor plan's measures."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from vlmgloc.errors import ConfigError
from vlmgloc.sim import make_lab_world
from vlmgloc.sim.config import LabWorldConfig


def test_lab_repeats_classes_and_most_chairs_look_alike(lab) -> None:
    classes = collections.Counter(o.cls for o in lab.objects)
    for cls in ("chair", "desk", "monitor", "computer", "cabinet", "door", "whiteboard", "sign", "robot", "bike"):
        assert classes[cls] >= 1, cls
    assert classes["chair"] >= 20 and classes["monitor"] >= 20
    chairs = collections.Counter(o.description for o in lab.objects if o.cls == "chair")
    assert chairs.most_common(1)[0][1] >= 0.35 * classes["chair"]  # the same black mesh chair
    assert len(chairs) >= 3  # but variants exist
    assert {o.perm for o in lab.objects} == {"S", "QS"}
    texts = [o.attributes["text"] for o in lab.objects if o.attributes.get("text")]
    assert len(set(texts)) >= 6
    area = lab.size_m[0] * lab.size_m[1]
    assert 300 <= area <= 400
    occ = lab.occupancy()
    assert (occ.distance_at(lab.nodes) >= 0.3).all()


def test_world_builders_are_deterministic() -> None:
    a = make_lab_world(LabWorldConfig(), np.random.default_rng(7)).to_json()
    b = make_lab_world(LabWorldConfig(), np.random.default_rng(7)).to_json()
    c = make_lab_world(LabWorldConfig(), np.random.default_rng(8)).to_json()
    assert a == b and a != c


def test_the_floor_plan_is_where_the_measures_put_it(lab) -> None:
    """Default lab (24 x 14.5 m, 0.15 m walls, 4 blocks of two 1.7 x 1.6 m cubicles, 3 per column): aisles of
    (24 - 2 * 0.15 - 4 * 3.4) / 5 = 2.02 m, blocks from y = 0.15 + 0.55 * (7.6 - 0.3 - 4.8) = 1.525 m for 4.8 m,
    rooms of (24 - 0.3) / 4 = 5.925 m from the corridor's north wall (9.6 + 0.15) to 14.35 m."""
    regions = lab.regions
    assert regions["corridor"] == pytest.approx((0.0, 7.6, 24.0, 9.6))
    for i in range(4):
        x0 = 0.15 + 2.02 + i * (3.4 + 2.02)
        assert regions[f"block_{i}"] == pytest.approx((x0, 1.525, x0 + 3.4, 6.325))
    rooms = sorted(name for name in regions if name.startswith("room_"))
    assert len(rooms) == 4 and any(name.endswith("robot_lab") for name in rooms)
    for r, name in enumerate(rooms):
        assert regions[name] == pytest.approx((0.15 + r * 5.925, 9.75, 0.15 + (r + 1) * 5.925, 14.35))


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"height_m": 12.0}, "rooms need >= 3 m north of the corridor"),
        ({"n_cubicle_blocks": 6}, "leave aisles of"),
        ({"cubicles_per_column": 4}, "do not fit south of the corridor"),
    ],
)
def test_a_floor_that_does_not_fit_is_a_config_error(change: dict, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        make_lab_world(LabWorldConfig(**change), np.random.default_rng(0))
