"""How the simulated VLM words what it sees: fresh phrasing on every call.

Each call draws a new wording from an object's canonical attributes: synonyms for the noun,
colour and material; attributes and "with ..." details dropped more often at distance; several
sentence templates; printed text only when large enough to read at that distance, sometimes
misread; on motion-blurred frames fewer details and garbled text. Product crops are read verbatim
only part of the time (size suffixes, transliterations, brand placement, a sibling product read
instead, a neighbouring category). Nothing here ever copies the canonical description.
"""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Any

import numpy as np

from vlmgloc.sim.catalog import BRAND_VARIANTS, CATALOGUE, CATEGORY_NEIGHBOURS, NAME_VARIANTS
from vlmgloc.sim.config import GroceryVlmConfig, VlmNoiseConfig
from vlmgloc.sim.lab_vocab import (
    CLASS_CONFUSIONS,
    COLOUR_CONFUSIONS,
    COLOUR_SYNONYMS,
    HALLUCINATIONS,
    MATERIAL_SYNONYMS,
    NOUN_SYNONYMS,
)

__all__ = [
    "misread",
    "garble",
    "describe_lab",
    "describe_product",
    "wrong_product_guess",
    "false_crop",
    "hallucinated_label",
    "GENERIC_PACKAGES",
]

LOOKALIKE = {
    "O": "0",
    "0": "O",
    "I": "1",
    "1": "I",
    "E": "F",
    "S": "5",
    "5": "S",
    "B": "8",
    "8": "B",
    "A": "4",
    "L": "I",
    "R": "P",
    "C": "G",
    "G": "C",
    "M": "N",
    "N": "M",
    "U": "V",
    "T": "I",
    "Z": "2",
    "2": "Z",
    "H": "N",
    "D": "O",
    "P": "R",
    "K": "X",
    "a": "o",
    "o": "a",
    "e": "c",
    "c": "e",
    "l": "1",
    "i": "l",
    "n": "m",
    "m": "n",
    "u": "v",
    "h": "b",
    "t": "f",
    "r": "n",
}
GENERIC_PACKAGES = {
    "Spices": "spice box",
    "Lentils": "dal packet",
    "Snacks": "snack packet",
    "Rice": "rice bag",
    "Flour": "flour bag",
    "Oil": "oil bottle",
    "Tea": "tea box",
    "Beverages": "drink bottle",
    "Sweets": "sweets box",
    "Condiments": "pickle jar",
    "Frozen": "frozen food packet",
    "Dairy": "dairy tub",
    "Personal Care": "personal care bottle",
    "Household": "cleaning product",
    "Noodles": "noodle packet",
    "Ready-to-Eat": "ready meal pouch",
    "Biscuits": "biscuit packet",
    "Dry Fruits": "dry fruit pack",
    "Pooja Items": "incense box",
    "Papad": "papad packet",
}
FALSE_CROPS = (
    "Price tag",
    "Shelf label",
    "Empty shelf space",
    "Promotional sign",
    "Shelf edge strip",
    "Unidentified item",
    "SALE sign",
    "Shopping basket",
    "Hand holding product",
    "Store flyer",
)
TEXT_PHRASES = (
    " reading '{}'",
    ' labeled "{}"',
    " with text '{}'",
    " with '{}' written on it",
    " ('{}')",
    " that says {}",
    " marked {}",
)


def _choice(rng: np.random.Generator, items: tuple[str, ...] | list[str]) -> str:
    return str(items[int(rng.integers(len(items)))])


def misread(text: str, rng: np.random.Generator, n_chars: int | None = None) -> str:
    """A near-miss reading: one or two characters swapped for look-alikes, or a word lost."""
    chars = list(text)
    spots = [i for i, c in enumerate(chars) if c in LOOKALIKE]
    if not spots or rng.random() < 0.25:
        words = text.split()
        if len(words) > 1:
            drop = int(rng.integers(len(words)))
            return " ".join(w for i, w in enumerate(words) if i != drop)
        return text[: max(1, len(text) - 1 - int(rng.integers(max(1, len(text) // 3))))]
    for i in rng.choice(spots, size=min(len(spots), n_chars or int(rng.integers(1, 3))), replace=False):
        chars[int(i)] = LOOKALIKE[chars[int(i)]]
    return "".join(chars)


def garble(text: str, rng: np.random.Generator) -> str:
    """What blur leaves of printed text: a fragment with several characters wrong."""
    keep = max(2, int(len(text) * rng.uniform(0.3, 0.7)))
    start = int(rng.integers(0, max(1, len(text) - keep + 1)))
    return misread(text[start : start + keep], rng, n_chars=3).strip() or text[:2]


def _join(parts: list[str], rng: np.random.Generator) -> str:
    if len(parts) == 1:
        return parts[0]
    if rng.random() < 0.5:
        return ", ".join(parts[:-1]) + " and " + parts[-1]
    return " and ".join(parts) if len(parts) == 2 else ", ".join(parts)


def describe_lab(
    attrs: dict[str, Any],
    rng: np.random.Generator,
    cfg: VlmNoiseConfig,
    distance: float,
    max_range: float,
    blurred: bool,
) -> str:
    """A fresh 3-15 word label for a lab object seen at ``distance`` (the paper's prompt asks for
    colour + material + object type + any readable text, 5-15 words)."""
    detail = float(np.clip(1.1 - distance / max_range, 0.25, 1.0)) * (0.5 if blurred else 1.0)
    noun = attrs["noun"]
    if noun in CLASS_CONFUSIONS and rng.random() < cfg.class_confusion * (2.0 if blurred else 1.0):
        noun = _choice(rng, CLASS_CONFUSIONS[noun])
    elif noun in NOUN_SYNONYMS and rng.random() < cfg.synonym_probability:
        noun = _choice(rng, NOUN_SYNONYMS[noun])

    colour = attrs.get("colour") or ""
    if colour:
        if colour in COLOUR_CONFUSIONS and rng.random() < cfg.colour_error * (2.0 if blurred else 1.0):
            colour = _choice(rng, COLOUR_CONFUSIONS[colour])
        if rng.random() > cfg.attribute_keep:
            colour = ""
        elif colour in COLOUR_SYNONYMS and rng.random() < 0.5 * cfg.synonym_probability:
            colour = _choice(rng, COLOUR_SYNONYMS[colour])
    material = attrs.get("material") or ""
    if material:
        if rng.random() > cfg.attribute_keep * (0.6 + 0.4 * detail):
            material = ""
        elif material in MATERIAL_SYNONYMS and rng.random() < 0.5 * cfg.synonym_probability:
            material = _choice(rng, MATERIAL_SYNONYMS[material])
    brand = attrs.get("brand") or ""
    if brand and rng.random() > 0.5 * detail:
        brand = ""

    features = [f for f in attrs.get("features", []) if rng.random() < cfg.feature_keep * detail]
    if attrs.get("state") and rng.random() < 0.5 * detail:
        features.append(str(attrs["state"]))
    features = [features[int(i)] for i in rng.permutation(len(features))]

    text_clause = ""
    text = attrs.get("text")
    if text:
        readable = distance <= cfg.text_read_range_m * float(attrs.get("text_scale", 1.0)) and not blurred
        if readable and rng.random() < cfg.text_keep:
            shown = misread(text, rng) if rng.random() < cfg.text_misread else text
            words = shown.split()
            if len(words) > 3 and rng.random() < 0.3:
                shown = " ".join(words[: int(rng.integers(2, len(words)))])
            text_clause = _choice(rng, TEXT_PHRASES).format(shown)
        elif blurred and rng.random() < 0.2:
            text_clause = _choice(rng, TEXT_PHRASES).format(garble(text, rng))
        elif rng.random() < 0.25:
            text_clause = _choice(rng, (" with text", " with a label", " with writing", " with printed text"))

    if material and material.split()[0].lower() in noun.lower():
        material = ""
    head = " ".join(w for w in (colour, material, brand, noun) if w)
    template = int(rng.integers(4))
    if template == 1 and (colour or material):
        head = noun + ", " + " ".join(w for w in (colour, material) if w) + (f" ({brand})" if brand else "")
    elif template == 2 and material and colour:
        head = " ".join(w for w in (colour, brand, noun) if w) + f" made of {material}"
    elif template == 3 and material and colour:
        head = " ".join(w for w in (material, brand, noun) if w) + f" in {colour}"
    label = head
    if features:
        label += (", " if template == 1 else " with ") + _join(features[:3], rng)
    label += text_clause
    tokens = label.split()
    words = [w for i, w in enumerate(tokens) if i == 0 or w.lower() != tokens[i - 1].lower()]
    label = " ".join(words)
    if len(words) > 15:
        label = " ".join(words[:15])
    if rng.random() < 0.3:
        label = label[0].upper() + label[1:]
    return label


def hallucinated_label(rng: np.random.Generator) -> str:
    label = _choice(rng, HALLUCINATIONS)
    if rng.random() < 0.3:
        label = _choice(rng, ("small ", "dark ", "white ", "large ")) + label
    return label


@lru_cache(maxsize=4096)
def _variant_tokens(base: str) -> tuple[str, ...]:
    return tuple(t for t in NAME_VARIANTS if re.search(rf"\b{re.escape(t)}\b", base))


def _variant_word(base: str, rng: np.random.Generator) -> str:
    tokens = _variant_tokens(base)
    if not tokens:
        return base
    token = _choice(rng, tokens)
    return re.sub(rf"\b{re.escape(token)}\b", _choice(rng, NAME_VARIANTS[token]), base, count=1)


def _brand_out(brand: str, rng: np.random.Generator, cfg: GroceryVlmConfig) -> str | None:
    if rng.random() < cfg.brand_missing:
        return None
    if brand in BRAND_VARIANTS and rng.random() < 0.25:
        return _choice(rng, BRAND_VARIANTS[brand])
    return brand


def _category_out(category: str, rng: np.random.Generator, cfg: GroceryVlmConfig) -> str:
    if rng.random() < cfg.category_error and CATEGORY_NEIGHBOURS.get(category):
        return _choice(rng, CATEGORY_NEIGHBOURS[category])
    return category


def describe_product(
    attrs: dict[str, Any], rng: np.random.Generator, cfg: GroceryVlmConfig, sharp: bool = True
) -> tuple[str, str | None, str]:
    """(product_name, brand, category) read off a crop; ``sharp`` crops may still be misidentified."""
    brand, base, category = attrs["brand"], attrs["base"], attrs["category"]
    if sharp and rng.random() < cfg.misidentify:
        spec = CATALOGUE[category]
        if rng.random() < 0.6:
            base = _choice(rng, [b for b in spec.bases if b != base] or [base])
        else:
            brand = _choice(rng, [b for b in spec.brands if b != brand] or [brand])
    if rng.random() < cfg.exact_name:
        name = f"{brand} {base}"
    else:
        shown = _variant_word(base, rng) if rng.random() < 0.5 else base
        if "(" in shown and rng.random() < 0.5:
            shown = re.sub(r"\s*\([^)]*\)", "", shown)
        form = int(rng.integers(6))
        brand_text = _choice(rng, BRAND_VARIANTS[brand]) if brand in BRAND_VARIANTS and rng.random() < 0.3 else brand
        name = (
            f"{brand_text} {shown}",
            f"{brand_text} {shown} {attrs.get('size', '')}".strip(),
            shown,
            f"{shown} ({brand_text})",
            f"{brand_text} {shown} Pack",
            f"{brand_text} {shown}".upper(),
        )[form]
    return name, _brand_out(brand, rng, cfg), _category_out(category, rng, cfg)


def wrong_product_guess(
    attrs: dict[str, Any], rng: np.random.Generator, cfg: GroceryVlmConfig
) -> tuple[str, str | None, str | None]:
    """A blurry crop's best guess: another product of the category, a generic package, or a fragment."""
    category = attrs["category"]
    roll = rng.random()
    if roll < 0.5:
        spec = CATALOGUE[category]
        brand = _choice(rng, spec.brands)
        return (
            f"{brand} {_choice(rng, spec.bases)}",
            brand if rng.random() < 0.6 else None,
            _category_out(category, rng, cfg),
        )
    if roll < 0.85:
        colour = attrs.get("colour", "")
        return f"{colour} {GENERIC_PACKAGES[category]}".strip(), None, category if rng.random() < 0.7 else None
    return garble(f"{attrs['brand']} {attrs['base']}", rng), None, None


def false_crop(rng: np.random.Generator) -> tuple[str, None, str | None]:
    """A detector crop that is no product (a price tag, a sign, an empty slot)."""
    return _choice(rng, FALSE_CROPS), None, None
