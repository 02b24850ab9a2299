"""The grocery catalogue: categories, brands, product names in the style of an Indian grocery store.

A store stocks a random subset of ``brand x product`` pairs (``MDH Pav Bhaji Masala``); brands are
shared across categories the way real ones are (Swad sells lentils, rice, spices and frozen food),
and many products exist from several brands, so a product's name alone is not always unique.

The catalogue itself is data (``catalog.json`` beside this module): categories beyond the paper's,
the categories a VLM confuses, brand and name spellings, and per category its brands, products,
sizes and package colours.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

from vlmgloc.perception.classes import GROCERY_CATEGORIES

__all__ = [
    "CATEGORIES",
    "PAPER_CATEGORIES",
    "CATEGORY_NEIGHBOURS",
    "BRAND_VARIANTS",
    "NAME_VARIANTS",
    "Product",
    "CategorySpec",
    "CATALOGUE",
    "draw_products",
]


@dataclass(frozen=True)
class CategorySpec:
    """What one category of the store stocks: its brands, products (bases), sizes and package colours."""

    brands: tuple[str, ...]
    bases: tuple[str, ...]
    sizes: tuple[str, ...]
    colours: tuple[str, ...]


def _load() -> dict[str, Any]:
    """``catalog.json``, the package data beside this module."""
    data: dict[str, Any] = json.loads(resources.files(__package__).joinpath("catalog.json").read_text("utf-8"))
    return data


_DATA = _load()

PAPER_CATEGORIES: tuple[str, ...] = GROCERY_CATEGORIES[:14]
"""The 14 categories named in the paper's grocery prompt (Appendix I), as the FCS vocabulary orders them."""

CATEGORIES: tuple[str, ...] = PAPER_CATEGORIES + tuple(_DATA["extra_categories"])
"""20 categories: the paper's 14 plus six every Indian grocery store has (the simulator's; the FCS-MCL
vocabulary, ``perception.classes.GROCERY_CATEGORIES``, names its own six)."""

CATEGORY_NEIGHBOURS: dict[str, tuple[str, ...]] = {k: tuple(v) for k, v in _DATA["category_neighbours"].items()}
"""Categories a VLM plausibly reports instead (a ready-to-eat curry read as Spices, papad as Snacks)."""

BRAND_VARIANTS: dict[str, tuple[str, ...]] = {k: tuple(v) for k, v in _DATA["brand_variants"].items()}
"""Brand spellings a VLM reads off the same package."""

NAME_VARIANTS: dict[str, tuple[str, ...]] = {k: tuple(v) for k, v in _DATA["name_variants"].items()}
"""Spelling and transliteration variants a VLM reads off the same package."""


CATALOGUE: dict[str, CategorySpec] = {
    name: CategorySpec(tuple(c["brands"]), tuple(c["bases"]), tuple(c["sizes"]), tuple(c["colours"]))
    for name, c in _DATA["catalogue"].items()
}
"""Per category, what the store may stock (a store draws a subset: :func:`draw_products`)."""


@dataclass(frozen=True)
class Product:
    """One distinct product (a SKU) of the store."""

    product_id: str
    brand: str
    base: str
    category: str
    size: str
    colour: str

    @property
    def name(self) -> str:
        """The name on the package, ``brand + product`` (``MDH Pav Bhaji Masala``)."""
        return f"{self.brand} {self.base}"


def draw_products(counts: dict[str, int], rng: np.random.Generator) -> list[Product]:
    """A store's assortment: ``counts[category]`` distinct brand x product pairs per category.

    A category asking for more products than its catalogue holds gets every pair once (the store
    then repeats products across its shelves, as small stores do).
    """
    products: list[Product] = []
    for category in CATEGORIES:
        want = int(counts.get(category, 0))
        if want <= 0:
            continue
        spec = CATALOGUE[category]
        pairs = [(b, p) for b in spec.brands for p in spec.bases]
        pick = rng.choice(len(pairs), size=min(want, len(pairs)), replace=False)
        for index in pick:
            brand, base = pairs[int(index)]
            products.append(
                Product(
                    product_id=f"sku{len(products):04d}",
                    brand=brand,
                    base=base,
                    category=category,
                    size=str(spec.sizes[int(rng.integers(len(spec.sizes)))]),
                    colour=str(spec.colours[int(rng.integers(len(spec.colours)))]),
                )
            )
    return products
