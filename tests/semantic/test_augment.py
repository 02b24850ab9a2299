"""Quasi-static augmentations: each named perturbation on hand-made item lists, seeded and input-preserving."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from vlmgloc.errors import ConfigError
from vlmgloc.perception.scene import SceneItem, parse_scene_string, scene_string
from vlmgloc.semantic.augment import (
    AUGMENTATIONS,
    augment_positive,
    composed_perturbation,
    dynamic_removal,
    item_shuffle,
    quasi_static_dropout,
    quasi_static_variants,
    render_items,
    subset_drop,
)

ITEMS = [
    SceneItem("light-brown wooden door with glass panel", "S", "door"),
    SceneItem("black mesh office chair", "QS", "chair"),
    SceneItem("grey fabric backpack", "QS", "backpack"),
    SceneItem("person in a red jacket", "D", None),
    SceneItem("yellow JUSTRITE flammables cabinet", "S", "cabinet"),
    SceneItem("silver laptop on a desk", "QS", "laptop"),
]
QS_TEXTS = {item.text for item in ITEMS if item.perm == "QS"}


def texts(items: list[SceneItem]) -> list[str]:
    return [item.text for item in items]


def removed(after: list[SceneItem], before: list[SceneItem] = ITEMS) -> Counter:
    return Counter(texts(before)) - Counter(texts(after))


def test_quasi_static_dropout_removes_one_or_two_quasi_static_items_only():
    rng = np.random.default_rng(0)
    counts = set()
    for _ in range(50):
        out = quasi_static_dropout(ITEMS, rng)
        gone = removed(out)
        assert set(gone) <= QS_TEXTS
        counts.add(sum(gone.values()))
        assert [t for t in texts(ITEMS) if t not in gone] == texts(out)  # order kept
    assert counts == {1, 2}
    assert len(ITEMS) == 6  # input untouched


def test_quasi_static_dropout_without_quasi_static_items_is_identity_and_keeps_one_item():
    rng = np.random.default_rng(1)
    static = [item for item in ITEMS if item.perm == "S"]
    assert quasi_static_dropout(static, rng) == static
    lone = [SceneItem("black chair", "QS")]
    assert quasi_static_dropout(lone, rng) == lone


def test_dynamic_removal_drops_exactly_the_dynamic_items():
    out = dynamic_removal(ITEMS, np.random.default_rng(2))
    assert removed(out) == Counter({"person in a red jacket": 1})
    assert dynamic_removal(out, np.random.default_rng(3)) == out


def test_item_shuffle_is_a_seeded_permutation():
    out = item_shuffle(ITEMS, np.random.default_rng(4))
    assert sorted(texts(out)) == sorted(texts(ITEMS))
    assert out == item_shuffle(ITEMS, np.random.default_rng(4))
    orders = {tuple(texts(item_shuffle(ITEMS, np.random.default_rng(s)))) for s in range(10)}
    assert len(orders) > 5


def test_subset_drop_removes_one_or_two_items_of_any_permanence():
    rng = np.random.default_rng(5)
    counts, perms = set(), set()
    for _ in range(100):
        gone = removed(subset_drop(ITEMS, rng))
        counts.add(sum(gone.values()))
        perms |= {item.perm for item in ITEMS if item.text in gone}
    assert counts == {1, 2}
    assert perms == {"S", "QS", "D"}
    assert len(subset_drop(ITEMS[:2], rng, 2, 2)) == 1  # never empties the scene


def test_bad_drop_ranges_raise():
    with pytest.raises(ConfigError):
        subset_drop(ITEMS, np.random.default_rng(0), 3, 1)
    with pytest.raises(ConfigError):
        composed_perturbation(ITEMS, np.random.default_rng(0), probability=1.5)


def test_composed_perturbation_removes_dynamic_and_changes_the_scene():
    rng = np.random.default_rng(6)
    for _ in range(30):
        out = composed_perturbation(ITEMS, rng)
        assert all(item.perm != "D" for item in out)
        gone = removed(out)
        assert gone["person in a red jacket"] == 1
        assert sum(gone.values()) <= 1 + 2 + 2
        assert out  # never empty
    a = composed_perturbation(ITEMS, np.random.default_rng(7))
    assert a == composed_perturbation(ITEMS, np.random.default_rng(7))


def test_quasi_static_variants_enumerate_all_single_and_pair_removals():
    out = quasi_static_variants(ITEMS, np.random.default_rng(8), max_removed=2, cap=100)
    assert len(out) == 3 + 3  # C(3,1) + C(3,2)
    removals = [frozenset(removed(v)) for v in out]
    assert len(set(removals)) == 6
    assert all(r <= QS_TEXTS for r in removals)
    assert [len(r) for r in removals] == [1, 1, 1, 2, 2, 2]


def test_quasi_static_variants_are_capped_by_a_seeded_subset():
    full = quasi_static_variants(ITEMS, np.random.default_rng(9), cap=100)
    capped = quasi_static_variants(ITEMS, np.random.default_rng(9), cap=4)
    assert len(capped) == 4
    assert all(v in full for v in capped)
    assert quasi_static_variants(ITEMS, np.random.default_rng(9), cap=0) == []
    only_two = [SceneItem("chair", "QS"), SceneItem("bag", "QS")]
    assert len(quasi_static_variants(only_two, np.random.default_rng(0), cap=10)) == 2  # pair would empty it


def test_augment_positive_gives_distinct_real_changes():
    rng = np.random.default_rng(10)
    out = augment_positive(ITEMS, rng, list(AUGMENTATIONS), qs_variant_cap=3)
    original = scene_string(ITEMS)
    all_texts = [t for _, t in out]
    assert original not in all_texts
    assert len(set(all_texts)) == len(all_texts)
    names = [n for n, _ in out]
    assert "quasi_static_dropout" in names and "dynamic_removal" in names
    assert names.count("quasi_static_variant") <= 3
    shuffled = dict(out).get("item_shuffle")
    if shuffled is not None:
        assert sorted(shuffled.split("; ")) == sorted(original.split("; "))
    with pytest.raises(ConfigError, match="unknown augmentation"):
        augment_positive(ITEMS, rng, ["rotate"])


def test_render_and_parse_round_trip():
    text = render_items(ITEMS)
    assert text == scene_string(ITEMS)
    parsed = parse_scene_string(text)
    assert sorted((i.text, i.perm) for i in parsed) == sorted((i.text, i.perm) for i in ITEMS)
    assert render_items(ITEMS, keep_order=True).startswith("[Static] light-brown wooden door")
