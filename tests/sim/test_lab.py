"""The lab world: repeated classes, look-alike chairs, deterministic builder."""

from __future__ import annotations

import collections

import numpy as np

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
