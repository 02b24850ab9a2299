"""Triplet mining on plain items: pair kinds, block split, far/hard negatives, sampling."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.errors import ConfigError
from vlmgloc.perception.scene import SceneItem
from vlmgloc.semantic.triplets import (
    AugmentPlan,
    FrameScenes,
    PositivePair,
    RenderStyle,
    ScenePool,
    build_pairs,
    class_matrix,
    mine_negatives,
    sample_pairs,
    split_blocks,
)

CHAIR = SceneItem("black mesh office chair", "QS", "chair")
DESK = SceneItem("wooden desk", "QS", "desk")
DOOR = SceneItem("brown wooden door", "S", "door")
BAG = SceneItem("grey backpack", "QS", "backpack")
CABINET = SceneItem("yellow flammables cabinet", "S", "cabinet")
STYLE = RenderStyle()


def frame(index, x, cell, passes, map_text=""):
    return FrameScenes(index, (x, 0.0, 0.0), cell, tuple(tuple(p) for p in passes), map_text)


def test_build_pairs_makes_each_kind_with_the_right_sides():
    frames = [
        frame(
            0, 0.0, 7, [[CHAIR, DESK, DOOR], [CHAIR, DOOR]], "[Static] brown wooden door; [Quasi-Static] wooden desk"
        ),
        frame(1, 0.1, 7, [[CHAIR, DOOR, BAG], [CHAIR, DOOR, BAG]]),
    ]
    pairs, table = build_pairs(frames, STYLE, AugmentPlan(), np.random.default_rng(0))
    kinds = [p.kind for p in pairs]
    assert kinds.count("query_map") == 2  # both passes of frame 0 against its map string
    assert kinds.count("vlm_pair") == 1  # frame 1's two passes are the same text: skipped
    assert kinds.count("same_cell") == 1
    qm = [p for p in pairs if p.kind == "query_map"]
    assert {p.positive for p in qm} == {frames[0].map_text}
    assert all(table.texts[p.base] == p.anchor for p in pairs)
    assert table.classes[qm[0].base] == frozenset({"chair", "desk", "door"})
    assert len(table.texts) == 3


def test_augmented_pairs_perturb_the_query_side_of_query_map_and_the_positive_of_vlm_pair():
    frames = [frame(0, 0.0, 3, [[CHAIR, DESK, DOOR, BAG], [CHAIR, DESK, DOOR, CABINET]], "map string")]
    plan = AugmentPlan(("quasi_static_dropout", "subset_drop"), qs_variant_cap=2)
    pairs, table = build_pairs(frames, STYLE, plan, np.random.default_rng(1), kinds=("query_map", "vlm_pair"))
    augmented_qm = [p for p in pairs if p.kind == "query_map" and p.augmentation]
    augmented_vp = [p for p in pairs if p.kind == "vlm_pair" and p.augmentation]
    assert augmented_qm and augmented_vp
    for p in augmented_qm:
        assert p.positive == "map string"
        assert p.anchor != table.texts[p.base]  # the anchor was perturbed, the base is the original
    first = STYLE.text(frames[0].passes[0])
    assert all(p.anchor == first for p in augmented_vp)
    assert len({p.positive for p in augmented_vp}) == len(augmented_vp)
    with pytest.raises(ConfigError):
        build_pairs(frames, STYLE, plan, np.random.default_rng(1), kinds=("nope",))


def test_split_blocks_holds_out_whole_blocks_near_the_fraction():
    rng = np.random.default_rng(2)
    xy = rng.uniform(0, 20, size=(400, 2))
    split = split_blocks(xy, 4.0, 0.2, rng)
    held = split.is_heldout(xy)
    assert 0.2 <= held.mean() < 0.2 + 0.15
    blocks = split.block_of(xy)
    for block in split.heldout:
        members = (blocks == np.array(block)).all(axis=1)
        assert held[members].all()
    assert not split_blocks(xy, 4.0, 0.0, rng).is_heldout(xy).any()
    with pytest.raises(ConfigError):
        split_blocks(xy, 0.0, 0.2, rng)


def unit(v):
    v = np.asarray(v, dtype=np.float32)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def make_pool():
    # text 0 at x=1 (near), 1 and 2 far but 2 only in a held-out block, 3 far and very similar, 4 far no class
    texts = ["near chair", "far chair", "heldout chair", "far chair twin", "far door"]
    emb = unit([[1, 0, 0], [0.6, 0.8, 0], [1, 0.05, 0], [0.99, 0.1, 0], [0.98, 0, 0.2]])
    classes = class_matrix([{"chair"}, {"chair"}, {"chair"}, {"chair"}, {"door"}], ["chair", "door"])
    loc_xy = np.array([[1.0, 0], [10.0, 0], [12.0, 0], [11.0, 0], [9.0, 0]])
    loc_text = np.arange(5)
    trainable = np.array([True, True, False, True, True])
    return ScenePool(texts, emb, classes, loc_xy, loc_text, trainable)


def test_hard_negatives_are_far_similar_class_sharing_and_never_held_out():
    pool = make_pool()
    pair = PositivePair("anchor", "positive", (0.0, 0.0), frozenset({"chair"}), "query_map", 0)
    anchors = unit([[1, 0, 0]])
    anchor_classes = class_matrix([{"chair"}], ["chair", "door"])
    out = mine_negatives(
        [pair] * 20, anchors, pool, anchor_classes, 3.0, np.random.default_rng(3), hard_top=1, random_fraction=0.0
    )
    assert {t.negative for t in out} == {"far chair twin"}  # not "far door" (more similar, no shared class)
    assert all(t.hard for t in out)
    wide = mine_negatives(
        [pair] * 200, anchors, pool, anchor_classes, 3.0, np.random.default_rng(4), hard_top=8, random_fraction=0.5
    )
    assert {t.negative for t in wide} == {"far chair", "far chair twin", "far door"}
    assert {t.negative for t in wide if t.hard} == {"far chair", "far chair twin"}


def test_a_text_that_also_occurs_near_the_anchor_is_not_a_negative():
    pool = make_pool()
    pool = ScenePool(
        pool.texts,
        pool.embeddings,
        pool.classes,
        np.vstack([pool.location_xy, [[2.0, 0]]]),
        np.r_[pool.location_text, 3],
        np.r_[pool.trainable, True],
    )
    pair = PositivePair("far chair", "positive", (0.0, 0.0), frozenset({"chair"}), "vlm_pair", 0)
    out = mine_negatives(
        [pair] * 30,
        unit([[1, 0, 0]]),
        pool,
        class_matrix([{"chair"}], ["chair", "door"]),
        3.0,
        np.random.default_rng(5),
        hard_top=8,
        random_fraction=0.0,
    )
    # "far chair" equals the anchor, the twin also occurs 2 m away, so only the door (no shared class) is left
    assert len(out) == 30 and {t.negative for t in out} == {"far door"}
    lonely = PositivePair("a", "b", (100.0, 100.0), frozenset(), "vlm_pair", 0)
    assert (
        len(mine_negatives([lonely], unit([[1, 0, 0]]), pool, np.zeros((1, 2), bool), 500.0, np.random.default_rng(6)))
        == 0
    )


def test_sample_pairs_caps_and_prefers_query_map():
    pairs = [
        PositivePair(f"a{i}", f"p{i}", (0.0, 0.0), frozenset(), "query_map" if i % 2 else "vlm_pair", i)
        for i in range(2000)
    ]
    kept = sample_pairs(pairs, 500, np.random.default_rng(7))
    assert len(kept) == 500 and len({p.anchor for p in kept}) == 500
    share = np.mean([p.kind == "query_map" for p in kept])
    assert 0.6 < share < 0.74  # weight 2:1 without replacement
    assert sample_pairs(pairs[:10], 500, np.random.default_rng(7)) == pairs[:10]
