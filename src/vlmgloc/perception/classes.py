"""Fixed class vocabularies for the FCS-MCL baseline (ShelfAware-style class vectors).

The baseline reduces each rich VLM description to one generic class: a grocery product to one of
20 categories (:data:`GROCERY_CATEGORIES`), a lab object to one of 20 object classes
(:data:`LAB_CLASSES`). The mapping is by keyword tables (below, and in ``docs/perception.md``),
matched on lower-cased, singularized word tokens, so it is deterministic and dependency-free.
"""

from __future__ import annotations

import re
from functools import lru_cache

from vlmgloc.categories import Domain
from vlmgloc.errors import AnnotationError

__all__ = [
    "GROCERY_CATEGORIES",
    "LAB_CLASSES",
    "GROCERY_SYNONYMS",
    "LAB_KEYWORDS",
    "grocery_category_of",
    "lab_class_of",
    "class_vocabulary",
    "singular",
]

GROCERY_CATEGORIES: tuple[str, ...] = (
    # the 14 categories the paper's grocery prompt names, in its order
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
    # six more common, distinct grocery categories
    "Noodles",
    "Dry Fruits",
    "Bakery",
    "Cereal",
    "Ready Meals",
    "Canned",
)

GROCERY_SYNONYMS: dict[str, tuple[str, ...]] = {
    "Spices": (
        "spice",
        "masala",
        "spice mix",
        "seasoning",
        "herb",
        "salt",
        "chili powder",
        "chilli powder",
        "turmeric",
        "garam masala",
        "whole spice",
        "ground spice",
    ),
    "Lentils": (
        "lentil",
        "dal",
        "dhal",
        "daal",
        "pulse",
        "legume",
        "bean",
        "pea",
        "chickpea",
        "gram",
        "rajma",
        "moong",
        "toor",
        "urad",
        "masoor",
    ),
    "Beverages": (
        "beverage",
        "drink",
        "soft drink",
        "juice",
        "soda",
        "coffee",
        "water",
        "energy drink",
        "cold drink",
        "sharbat",
        "syrup",
    ),
    "Snacks": (
        "snack",
        "namkeen",
        "chip",
        "crisp",
        "biscuit",
        "cookie",
        "cracker",
        "wafer",
        "mixture",
        "bhujia",
        "savory",
        "savoury",
        "papad",
        "papadum",
        "appalam",
    ),
    "Oil": ("oil", "edible oil", "cooking oil", "ghee oil", "vanaspati"),
    "Tea": ("tea", "chai", "green tea", "tea bag"),
    "Rice": ("rice", "basmati", "poha"),
    "Flour": ("flour", "atta", "besan", "maida", "sooji", "suji", "semolina", "rava", "grain flour"),
    "Condiments": (
        "condiment",
        "sauce",
        "pickle",
        "achar",
        "chutney",
        "ketchup",
        "paste",
        "vinegar",
        "mayonnaise",
        "dressing",
        "spread",
        "jam",
        "peanut butter",
    ),
    "Sweets": ("sweet", "mithai", "candy", "chocolate", "dessert", "confectionery", "sugar", "jaggery", "gur", "honey"),
    "Frozen": ("frozen", "frozen food", "ice cream"),
    "Dairy": ("dairy", "milk", "ghee", "paneer", "cheese", "yogurt", "yoghurt", "curd", "butter", "cream"),
    "Personal Care": (
        "personal care",
        "personal hygiene",
        "hygiene",
        "soap",
        "shampoo",
        "toothpaste",
        "cosmetic",
        "beauty",
        "skin care",
        "hair care",
        "hair oil",
        "toiletry",
        "body care",
    ),
    "Household": (
        "household",
        "cleaning",
        "cleaner",
        "detergent",
        "dishwash",
        "home care",
        "incense",
        "agarbatti",
        "pooja",
        "puja",
        "kitchenware",
        "home",
    ),
    "Noodles": ("noodle", "pasta", "vermicelli", "sevai", "seviyan", "macaroni", "spaghetti", "instant noodle"),
    "Dry Fruits": (
        "dry fruit",
        "dried fruit",
        "nut",
        "almond",
        "cashew",
        "raisin",
        "pistachio",
        "walnut",
        "date",
        "dry fruits and nut",
    ),
    "Bakery": ("bakery", "bread", "rusk", "cake", "bun", "toast", "baked good"),
    "Cereal": ("cereal", "breakfast cereal", "oat", "muesli", "cornflake", "corn flake", "granola", "breakfast"),
    "Ready Meals": (
        "ready meal",
        "ready to eat",
        "ready-to-eat",
        "instant food",
        "instant mix",
        "ready mix",
        "meal kit",
        "ready to cook",
        "instant meal",
    ),
    "Canned": ("canned", "canned food", "tinned", "can", "tin"),
}
"""Category -> the words/phrases (singular, lower case) that name it, besides its own name."""

LAB_CLASSES: tuple[str, ...] = (
    "chair",
    "sofa",
    "desk",
    "table",
    "monitor",
    "computer",
    "sign",
    "cabinet",
    "door",
    "whiteboard",
    "robot",
    "bike",
    "shelf",
    "bin",
    "printer",
    "plant",
    "box",
    "refrigerator",
    "window",
    "fire extinguisher",
)

LAB_KEYWORDS: dict[str, tuple[str, ...]] = {
    "chair": ("chair", "stool", "armchair", "office chair", "seat"),
    "sofa": ("sofa", "couch", "loveseat", "bean bag"),
    "desk": ("desk", "workstation", "cubicle"),
    "table": ("table", "workbench", "bench", "counter", "countertop", "work table"),
    "monitor": ("monitor", "screen", "display", "tv", "television", "projector screen"),
    "computer": ("computer", "pc", "laptop", "desktop computer", "server", "computer tower", "keyboard"),
    "sign": (
        "sign",
        "signage",
        "banner",
        "poster",
        "placard",
        "plaque",
        "notice",
        "flag",
        "bulletin board",
        "notice board",
        "corkboard",
        "cork board",
        "exit sign",
        "room number",
    ),
    "cabinet": ("cabinet", "locker", "cupboard", "drawer", "wardrobe", "filing cabinet", "file cabinet"),
    "door": ("door", "doorway", "gate", "double door"),
    "whiteboard": ("whiteboard", "white board", "blackboard", "chalkboard", "dry erase board"),
    "robot": ("robot", "robotic arm", "robot arm", "manipulator", "quadruped", "drone", "turtlebot", "rover"),
    "bike": ("bike", "bicycle", "scooter", "e-bike", "motorcycle"),
    "shelf": ("shelf", "shelving", "bookshelf", "bookcase", "rack", "shelving unit", "storage rack"),
    "bin": (
        "bin",
        "trash can",
        "garbage can",
        "wastebasket",
        "waste basket",
        "recycling bin",
        "trash",
        "dustbin",
        "bucket",
        "tote",
    ),
    "printer": ("printer", "3d printer", "copier", "photocopier", "scanner"),
    "plant": ("plant", "potted plant", "tree", "flower", "planter"),
    "box": ("box", "crate", "carton", "cardboard box", "package", "parcel"),
    "refrigerator": (
        "refrigerator",
        "fridge",
        "freezer",
        "microwave",
        "vending machine",
        "water cooler",
        "coffee machine",
        "coffee maker",
    ),
    "window": ("window", "blind", "glass wall", "window blind"),
    "fire extinguisher": ("fire extinguisher", "extinguisher"),
}
"""Class -> the words/phrases (singular, lower case) that name it in a free-text label."""

_SPLIT_HEAD = re.compile(
    r",|;|\(|\s(?:with|on|beside|next to|near|under|above|below|behind|in front of|against|containing|"
    r"holding|showing|displaying|reading|labeled|labelled|featuring|attached to|mounted on|inside|"
    r"underneath|that|which|bearing|having)\s"
)
_CATEGORY_SPLIT = re.compile(r"&|/|,|;|\+|\band\b|\bor\b")
_WORD = re.compile(r"[a-z0-9]+")
_NO_SINGULAR = frozenset(
    {
        "glass",
        "grass",
        "chassis",
        "series",
        "canvas",
        "bus",
        "status",
        "lens",
        "gas",
        "species",
        "mess",
        "press",
        "dress",
        "cress",
        "hummus",
        "asparagus",
        "couscous",
    }
)
_IRREGULAR = {
    "shelves": "shelf",
    "knives": "knife",
    "leaves": "leaf",
    "shelving": "shelf",
    "boxes": "box",
    "benches": "bench",
    "couches": "couch",
    "dishes": "dish",
    "noodles": "noodle",
    "masalas": "masala",
    "teas": "tea",
    "pulses": "pulse",
    "spices": "spice",
    "sauces": "sauce",
    "juices": "juice",
    "cases": "case",
    "packages": "package",
    "pickles": "pickle",
    "beverages": "beverage",
    "crates": "crate",
    "tvs": "tv",
    "pcs": "pc",
    "blinds": "blind",
    "doors": "door",
    "chocolates": "chocolate",
    "biscuits": "biscuit",
    "dates": "date",
    "grains": "grain",
}


def singular(word: str) -> str:
    """A simple English singular of one lower-case word (``boxes`` -> ``box``, ``shelves`` -> ``shelf``)."""
    if word in _IRREGULAR:
        return _IRREGULAR[word]
    if len(word) <= 3 or word in _NO_SINGULAR or word.endswith(("ss", "us", "is")):
        return word
    if word.endswith("ies"):
        return word[:-3] + "y"
    if word.endswith("lves") and not word.endswith("alves"):
        return word[:-3] + "f"
    if word.endswith(("xes", "ches", "shes", "sses", "zes")):
        return word[:-2]
    if word.endswith("s"):
        return word[:-1]
    return word


def _tokens(text: str) -> list[str]:
    return [singular(w) for w in _WORD.findall(text.lower().replace("-", " "))]


def _phrase_table(table: dict[str, tuple[str, ...]], names: tuple[str, ...]) -> dict[tuple[str, ...], str]:
    phrases: dict[tuple[str, ...], str] = {}
    for name in names:
        for phrase in (name, *table.get(name, ())):
            key = tuple(_tokens(phrase))
            if key and key not in phrases:
                phrases[key] = name
    return phrases


_LAB_PHRASES = _phrase_table(LAB_KEYWORDS, LAB_CLASSES)
_GROCERY_PHRASES = _phrase_table(GROCERY_SYNONYMS, GROCERY_CATEGORIES)
_LAB_MAX = max(len(k) for k in _LAB_PHRASES)
_GROCERY_MAX = max(len(k) for k in _GROCERY_PHRASES)


def _matches(tokens: list[str], phrases: dict[tuple[str, ...], str], longest: int) -> list[tuple[int, int, str]]:
    """All (start, end, name) phrase matches, the longest one at each start."""
    found = []
    for start in range(len(tokens)):
        for size in range(min(longest, len(tokens) - start), 0, -1):
            name = phrases.get(tuple(tokens[start : start + size]))
            if name is not None:
                found.append((start, start + size, name))
                break
    return found


def _strip_tag(label: str) -> str:
    return re.sub(r"^\s*\[[^\]]*\]\s*", "", label)


@lru_cache(maxsize=1 << 16)
def lab_class_of(label: str | None) -> str | None:
    """The generic lab class of a free-text label, or None.

    The head phrase (the text before the first ``with``/``on``/``beside``/comma...) is searched for
    class keywords and the rightmost match wins (English head nouns come last: "computer tower"
    -> computer, "storage cabinet" -> cabinet, "cabinet door" -> door). If the head phrase has no
    keyword, the leftmost keyword anywhere in the label wins.
    """
    if not label:
        return None
    text = _strip_tag(label).lower()
    head = _SPLIT_HEAD.split(f" {text} ", maxsplit=1)[0]
    head_matches = _matches(_tokens(head), _LAB_PHRASES, _LAB_MAX)
    if head_matches:
        return max(head_matches, key=lambda m: (m[1], m[1] - m[0]))[2]
    all_matches = _matches(_tokens(text), _LAB_PHRASES, _LAB_MAX)
    return all_matches[0][2] if all_matches else None


@lru_cache(maxsize=1 << 16)
def grocery_category_of(text: str | None) -> str | None:
    """One of :data:`GROCERY_CATEGORIES` for a VLM category string, or None.

    The text is split at ``&``/``and``/``/``/commas; the first part that names a category decides.
    Within a part, "frozen" wins (it is the aisle, whatever is frozen), otherwise the rightmost
    match (the head noun: "Rice Flour" -> Flour, "Masala Tea" -> Tea).
    """
    if not text:
        return None
    for part in _CATEGORY_SPLIT.split(text.lower()):
        matches = _matches(_tokens(part), _GROCERY_PHRASES, _GROCERY_MAX)
        if not matches:
            continue
        if any(name == "Frozen" for _, _, name in matches):
            return "Frozen"
        return max(matches, key=lambda m: (m[1], m[1] - m[0]))[2]
    return None


def class_vocabulary(domain: str) -> list[str]:
    """The fixed class list of a domain, in a stable order (the FCS class-vector axis)."""
    if domain == Domain.LAB:
        return list(LAB_CLASSES)
    if domain == Domain.GROCERY:
        return list(GROCERY_CATEGORIES)
    raise AnnotationError(f"unknown domain '{domain}' (choose 'lab' or 'grocery')")
