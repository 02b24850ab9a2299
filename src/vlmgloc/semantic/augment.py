"""Quasi-static text augmentation of positive scene descriptions (Section 4.2, Appendix A).

The paper trains the encoder on (anchor, positive, negative) triplets and perturbs the positives so
that the embedding of a place survives month-scale change: quasi-static items (chairs, bags, monitors)
come and go, dynamic items (people) appear, the VLM lists items in another order or misses some.
Each perturbation is a named function over a list of :class:`~vlmgloc.perception.scene.SceneItem`
taking an explicit ``np.random.Generator`` (same seed, same variant); none mutates its input.

Scene strings sort their items (``perception.scene.scene_string``), so an item order is only visible
in text rendered with :func:`render_items` (``keep_order=True``); that is how :func:`item_shuffle`
reaches the encoder.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from itertools import combinations
from typing import TYPE_CHECKING

import numpy as np

from vlmgloc.errors import ConfigError

if TYPE_CHECKING:
    from vlmgloc.perception.scene import SceneItem

__all__ = [
    "QUASI_STATIC",
    "DYNAMIC",
    "Augmentation",
    "quasi_static_dropout",
    "dynamic_removal",
    "item_shuffle",
    "subset_drop",
    "composed_perturbation",
    "quasi_static_variants",
    "AUGMENTATIONS",
    "ORDER_SENSITIVE",
    "augment_positive",
    "render_items",
]

QUASI_STATIC = "QS"
DYNAMIC = "D"

Augmentation = Callable[[Sequence["SceneItem"], np.random.Generator], list["SceneItem"]]
"""An augmentation: items and a generator in, a new item list out."""


def _check_range(low: int, high: int) -> None:
    if low < 0 or high < low:
        raise ConfigError(f"item drop range must satisfy 0 <= low <= high, got ({low}, {high})")


def _drop_indices(
    items: Sequence[SceneItem], candidates: list[int], rng: np.random.Generator, low: int, high: int, keep_at_least: int
) -> list[SceneItem]:
    """Remove between ``low`` and ``high`` of ``candidates`` (never leaving fewer than ``keep_at_least`` items)."""
    _check_range(low, high)
    most = min(high, len(candidates), max(len(items) - keep_at_least, 0))
    if most <= 0:
        return list(items)
    least = min(low, most)
    count = int(rng.integers(least, most + 1))
    if count == 0:
        return list(items)
    dropped = set(rng.choice(np.asarray(candidates, dtype=np.int64), size=count, replace=False).tolist())
    return [item for i, item in enumerate(items) if i not in dropped]


def quasi_static_dropout(
    items: Sequence[SceneItem], rng: np.random.Generator, low: int = 1, high: int = 2
) -> list[SceneItem]:
    """Remove ``low``..``high`` random quasi-static items: the month-later scene without a moved chair or bag.

    With fewer QS items than ``low`` all of them go, except that one item of the scene always stays.
    """
    candidates = [i for i, item in enumerate(items) if item.perm == QUASI_STATIC]
    return _drop_indices(items, candidates, rng, low, high, keep_at_least=1)


def dynamic_removal(items: Sequence[SceneItem], rng: np.random.Generator) -> list[SceneItem]:
    """Remove every dynamic item (people, carts): what the filter does to a query with a passer-by.

    Deterministic; ``rng`` is accepted so all augmentations share one signature and compose.
    """
    return [item for item in items if item.perm != DYNAMIC]


def item_shuffle(items: Sequence[SceneItem], rng: np.random.Generator) -> list[SceneItem]:
    """The same items in a random order: the VLM lists objects in no fixed order."""
    order = rng.permutation(len(items))
    return [items[i] for i in order.tolist()]


def subset_drop(items: Sequence[SceneItem], rng: np.random.Generator, low: int = 1, high: int = 2) -> list[SceneItem]:
    """Remove ``low``..``high`` random items of any permanence (a missed detection), keeping at least one."""
    return _drop_indices(items, list(range(len(items))), rng, low, high, keep_at_least=1)


def composed_perturbation(
    items: Sequence[SceneItem], rng: np.random.Generator, probability: float = 0.5
) -> list[SceneItem]:
    """Dynamic removal, then each of QS dropout, subset drop and shuffle with ``probability``.

    At least one of the three random steps is applied, so the result is a real perturbation
    whenever the scene allows one.
    """
    if not 0.0 <= probability <= 1.0:
        raise ConfigError(f"perturbation probability must be in [0, 1], got {probability}")
    steps: list[Augmentation] = [quasi_static_dropout, subset_drop, item_shuffle]
    chosen = rng.random(len(steps)) < probability
    if not chosen.any():
        chosen[int(rng.integers(len(steps)))] = True
    out = dynamic_removal(items, rng)
    for step, on in zip(steps, chosen.tolist()):
        if on:
            out = step(out, rng)
    return out


def quasi_static_variants(
    items: Sequence[SceneItem], rng: np.random.Generator, max_removed: int = 2, cap: int = 8
) -> list[list[SceneItem]]:
    """Every variant with 1..``max_removed`` quasi-static items removed (at most ``cap``, drawn without replacement).

    Variants are enumerated single removals first, then pairs, each in index order; when there are
    more than ``cap`` a uniform random subset of them is kept, in enumeration order. A variant never
    removes every item.
    """
    if cap < 0 or max_removed < 0:
        raise ConfigError(f"variant cap and max_removed must be >= 0, got cap={cap}, max_removed={max_removed}")
    qs = [i for i, item in enumerate(items) if item.perm == QUASI_STATIC]
    variants: list[list[SceneItem]] = []
    for size in range(1, max_removed + 1):
        if size >= len(items):
            break
        for removed in combinations(qs, size):
            gone = set(removed)
            variants.append([item for i, item in enumerate(items) if i not in gone])
    if len(variants) > cap:
        keep = np.sort(rng.choice(len(variants), size=cap, replace=False))
        variants = [variants[i] for i in keep.tolist()]
    return variants


AUGMENTATIONS: dict[str, Augmentation] = {
    "quasi_static_dropout": quasi_static_dropout,
    "dynamic_removal": dynamic_removal,
    "item_shuffle": item_shuffle,
    "subset_drop": subset_drop,
    "composed_perturbation": composed_perturbation,
}
"""The single-output augmentations by name (``quasi_static_variants`` returns several and is separate)."""


ORDER_SENSITIVE = frozenset({"item_shuffle", "composed_perturbation"})
"""Augmentations whose item order is part of the result (rendered with ``keep_order``)."""


def augment_positive(
    items: Sequence[SceneItem],
    rng: np.random.Generator,
    names: Sequence[str],
    qs_variant_cap: int = 0,
    drop_range: tuple[int, int] = (1, 2),
    include_perm_tags: bool = True,
    max_items: int | None = None,
) -> list[tuple[str, str]]:
    """Distinct perturbed texts of a positive as ``(augmentation name, text)``.

    One copy per named augmentation, then up to ``qs_variant_cap`` exhaustive QS variants (named
    ``quasi_static_variant``). Order-sensitive results are rendered as ordered; the rest through the
    shared scene string. Texts equal to the unperturbed scene string, to an earlier copy, or empty
    are dropped, so every returned text is a real change.
    """
    unknown = [name for name in names if name not in AUGMENTATIONS]
    if unknown:
        raise ConfigError(f"unknown augmentation(s) {', '.join(unknown)} (choose from {', '.join(AUGMENTATIONS)})")
    low, high = drop_range

    def text_of(candidate: Sequence[SceneItem], keep_order: bool) -> str:
        return render_items(candidate, include_perm_tags, max_items, keep_order=keep_order)

    seen = {text_of(items, False), ""}
    out: list[tuple[str, str]] = []

    def add(name: str, candidate: list[SceneItem]) -> None:
        text = text_of(candidate, name in ORDER_SENSITIVE)
        if text not in seen:
            seen.add(text)
            out.append((name, text))

    for name in names:
        if name == "quasi_static_dropout":
            add(name, quasi_static_dropout(items, rng, low, high))
        elif name == "subset_drop":
            add(name, subset_drop(items, rng, low, high))
        else:
            add(name, AUGMENTATIONS[name](items, rng))
    if qs_variant_cap > 0:
        for variant in quasi_static_variants(items, rng, max_removed=high, cap=qs_variant_cap):
            add("quasi_static_variant", variant)
    return out


def render_items(
    items: Sequence[SceneItem], include_perm_tags: bool = True, max_items: int | None = None, keep_order: bool = False
) -> str:
    """Text of an item list: the shared ``scene_string`` (sorted), or joined as given with ``keep_order``."""
    from vlmgloc.perception.scene import ITEM_SEPARATOR, item_string, scene_string

    if not keep_order:
        return scene_string(items, include_perm_tags=include_perm_tags, max_items=max_items)
    chosen = [item for item in items if item.text]
    if max_items is not None:
        chosen = chosen[:max_items]
    return ITEM_SEPARATOR.join(item_string(item, include_perm_tags) for item in chosen)
