"""Class vocabularies for FCS-MCL: sizes, and the keyword mapping tables on real VLM wording."""

from __future__ import annotations

import pytest

from vlmgloc.errors import AnnotationError
from vlmgloc.perception import GROCERY_CATEGORIES, LAB_CLASSES, class_vocabulary, grocery_category_of, lab_class_of
from vlmgloc.perception.classes import GROCERY_SYNONYMS, LAB_KEYWORDS, singular

PAPER_PROMPT_CATEGORIES = [
    "Spices",
    "Lentils",
    "Beverages",
    "Snacks",
    "Oil",
    "Tea",
    "Rice",
    "Flour",
    "Condiments",
    "Sweets",
    "Frozen",
    "Dairy",
    "Personal Care",
    "Household",
]


def test_vocabulary_sizes_and_contents() -> None:
    assert len(GROCERY_CATEGORIES) == 20 == len(set(GROCERY_CATEGORIES))
    assert list(GROCERY_CATEGORIES[:14]) == PAPER_PROMPT_CATEGORIES
    assert 15 <= len(LAB_CLASSES) <= 20 and len(set(LAB_CLASSES)) == len(LAB_CLASSES)
    assert class_vocabulary("lab") == list(LAB_CLASSES)
    assert class_vocabulary("grocery") == list(GROCERY_CATEGORIES)
    with pytest.raises(AnnotationError):
        class_vocabulary("office")


def test_tables_cover_exactly_their_vocabulary() -> None:
    assert set(GROCERY_SYNONYMS) == set(GROCERY_CATEGORIES)
    assert set(LAB_KEYWORDS) == set(LAB_CLASSES)


def test_every_category_and_class_maps_to_itself() -> None:
    for category in GROCERY_CATEGORIES:
        assert grocery_category_of(category) == category
        assert grocery_category_of(category.upper()) == category
    for cls in LAB_CLASSES:
        assert lab_class_of(cls) == cls


@pytest.mark.parametrize(
    ("text", "category"),
    [
        ("spice", "Spices"),
        ("SPICES", "Spices"),
        ("Masala", "Spices"),
        ("Spices & Masalas", "Spices"),
        ("pulses", "Lentils"),
        ("Dal", "Lentils"),
        ("Lentil", "Lentils"),
        ("drinks", "Beverages"),
        ("Soft Drinks", "Beverages"),
        ("Coffee", "Beverages"),
        ("Namkeen", "Snacks"),
        ("Biscuits", "Snacks"),
        ("Edible Oil", "Oil"),
        ("Cooking Oils", "Oil"),
        ("Hair Oil", "Personal Care"),
        ("Masala Tea", "Tea"),
        ("Basmati Rice", "Rice"),
        ("Rice Flour", "Flour"),
        ("Atta", "Flour"),
        ("Pickles", "Condiments"),
        ("Sauces & Condiments", "Condiments"),
        ("Condiment", "Condiments"),
        ("Mithai", "Sweets"),
        ("Chocolates", "Sweets"),
        ("Frozen Snacks", "Frozen"),
        ("Ice Cream", "Frozen"),
        ("Dairy Products", "Dairy"),
        ("Ghee", "Dairy"),
        ("Personal Care & Hygiene", "Personal Care"),
        ("Toothpaste", "Personal Care"),
        ("Household Cleaning", "Household"),
        ("Detergents", "Household"),
        ("Instant Noodles", "Noodles"),
        ("Pasta", "Noodles"),
        ("Dry Fruits & Nuts", "Dry Fruits"),
        ("Almonds", "Dry Fruits"),
        ("Bread", "Bakery"),
        ("Breakfast Cereals", "Cereal"),
        ("Oats", "Cereal"),
        ("Ready to Eat", "Ready Meals"),
        ("Ready-to-eat meals", "Ready Meals"),
        ("Canned Food", "Canned"),
        ("Snacks / Sweets", "Snacks"),
        ("", None),
        (None, None),
        ("Electronics", None),
        ("misc", None),
    ],
)
def test_grocery_category_table(text: str | None, category: str | None) -> None:
    assert grocery_category_of(text) == category


@pytest.mark.parametrize(
    ("label", "cls"),
    [
        ("black mesh office chair with orange cushion", "chair"),
        ("[Quasi-Static] black mesh office chair with orange fabric seat cushion and wheels", "chair"),
        ("yellow metal JUSTRITE flammables storage cabinet", "cabinet"),
        ("yellow metal JUSTRITE flammables storage cabinet with warning labels", "cabinet"),
        ("red banner with white text", "sign"),
        ("red fabric banner with white text WE DO THIS NOT BECAUSE IT IS EASY", "sign"),
        ("light-brown wooden door with rectangular glass panel, silver handle, and metal kick plate", "door"),
        ("large whiteboard with checkerboard AprilTag markers and handwritten VLA notes", "whiteboard"),
        ("white-blue mobile robot base beside a red robotic arm, blue cables", "robot"),
        ("black monitor on a workbench", "monitor"),
        ("computer tower", "computer"),
        ("black computer tower", "computer"),
        ("large monitor on desk", "monitor"),
        ("gray cubicle desk", "desk"),
        ("blue chair", "chair"),
        ("trash bin", "bin"),
        ("blue recycling bin", "bin"),
        ("cardboard boxes", "box"),
        ("tan plywood crate with latch", "box"),
        ("silver wire shelving", "shelf"),
        ("wooden bookshelves", "shelf"),
        ("black padded rolling stool", "chair"),
        ("wood and metal workbench", "table"),
        ("fire-extinguisher cabinet", "cabinet"),
        ("red fire extinguisher", "fire extinguisher"),
        ("brown wooden double doors with glass panels", "door"),
        ("black refrigerator with papers", "refrigerator"),
        ("green potted plant", "plant"),
        ("white 3D printer", "printer"),
        ("blue road bike leaning on wall", "bike"),
        ("window with blinds", "window"),
        ("grey fabric couch", "sofa"),
        ("blue-white sign reading ROOM 214", "sign"),
        ("EXIT sign above door", "sign"),
        ("blue wall fixtures", None),
        ("", None),
        (None, None),
    ],
)
def test_lab_class_table(label: str | None, cls: str | None) -> None:
    assert lab_class_of(label) == cls


@pytest.mark.parametrize(
    ("word", "single"),
    [
        ("boxes", "box"),
        ("shelves", "shelf"),
        ("benches", "bench"),
        ("batteries", "battery"),
        ("doors", "door"),
        ("glass", "glass"),
        ("bus", "bus"),
        ("tea", "tea"),
        ("bookshelves", "bookshelf"),
        ("valves", "valve"),
    ],
)
def test_singular(word: str, single: str) -> None:
    assert singular(word) == single


def test_every_simulated_store_category_has_a_class():
    """The simulator's category names (what a VLM says in an Indian grocery) all map (regression: Papad)."""
    from vlmgloc.sim.catalog import CATEGORIES

    for category in CATEGORIES:
        assert grocery_category_of(category) is not None, category
