"""Lenient parsing of VLM annotations: raw answer text or a decoded dict -> a typed annotation.

:func:`parse_vlm_text` reads raw VLM text; :func:`annotation_from_dict` reads a dataset frame's
already-parsed ``annotation``. Both keep each item whose fields can be trusted (after repairing
spelling and types), drop the others, and say why. Neither raises for a broken answer unless the
caller asks for ``strict``. Finding the JSON in the text (fences, prose, syntax repairs, truncation)
is :mod:`vlmgloc.perception.lenient_json`; the typed models are :mod:`vlmgloc.perception.annotations`.
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from vlmgloc.categories import Domain, Perm
from vlmgloc.config import PerceptionConfig
from vlmgloc.errors import AnnotationError
from vlmgloc.perception.annotations import (
    Annotation,
    Box,
    GroceryAnnotation,
    GroceryProduct,
    LabAnnotation,
    LabObject,
    check_domain,
    empty_annotation,
)
from vlmgloc.perception.lenient_json import extract_json, is_cut

__all__ = [
    "MAX_ITEMS_PER_ANSWER",
    "ParseResult",
    "parse_vlm_text",
    "parse_annotation_data",
    "annotation_from_dict",
    "normalize_perm",
    "strip_control",
]

logger = logging.getLogger(__name__)

_BOX_KEYS = ("box", "box_2d", "bbox", "bounding_box", "box2d")
_LABEL_KEYS = ("label", "description", "name", "object")
_PERM_KEYS = ("perm", "permanence", "permanence_tag", "tag")
_CONF_KEYS = ("conf", "confidence", "score")
_DEPTH_KEYS = ("depth_m", "depth", "distance_m", "distance")
_NAME_KEYS = ("product_name", "name", "product", "label")
_BLUR_KEYS = ("is_blurry", "blurry", "blur")
_SUITABLE_KEYS = ("suitable_for_localization", "suitable", "suitable_for_localisation")
_LAB_LIST_KEYS = ("objects", "detections", "items", "results")
_GROCERY_LIST_KEYS = ("products", "items", "detections", "results")
_NULL_WORDS = frozenset(
    {
        "",
        "null",
        "none",
        "n/a",
        "na",
        "nil",
        "unknown",
        "not visible",
        "unreadable",
        "not readable",
        "-",
        "--",
        "?",
        "unidentified",
        "unbranded",
        "no brand",
    }
)
_PERM_WORDS: dict[str, Perm] = {
    **dict.fromkeys(("s", "static", "structural", "structure", "permanent", "fixed"), Perm.STATIC),
    **dict.fromkeys(("qs", "quasistatic", "quasi", "semistatic", "movable", "moveable"), Perm.QUASI_STATIC),
    **dict.fromkeys(("d", "dynamic", "transient"), Perm.DYNAMIC),
}
_LABEL_TAG = re.compile(
    r"^\s*(?:\[\s*(static|quasi[-\s_]?static|dynamic|qs|s|d|blurry|blurred|unclear|unreadable)\s*\]"
    r"|(static|quasi[-\s_]?static|dynamic)\s*:)\s*[:\-]?\s*",
    re.IGNORECASE,
)
_BLUR_TAGS = frozenset({"blurry", "blurred", "unclear", "unreadable"})
_BOX_STRING = re.compile(r"[\s\[\]\(\),;:+\-.\d]*")
_BOX_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)")
_ESCAPE = re.compile(r"\x1b(?:\[[0-?]*[ -/]*[@-~]|\][^\x07\x1b]*(?:\x07|\x1b\\)?|[@-Z\\-_])|\x9b[0-?]*[ -/]*[@-~]")
_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")
_TRUE_WORDS = frozenset({"true", "yes", "y", "1", "blurry", "t"})
_FALSE_WORDS = frozenset({"false", "no", "n", "0", "sharp", "clear", "f"})


MAX_ITEMS_PER_ANSWER: int = PerceptionConfig.model_fields["max_objects_per_answer"].default
"""The default cap on the objects of one answer (``perception.max_objects_per_answer``)."""


@dataclass
class ParseResult:
    """A parsed annotation and the account of how it was obtained.

    ``kept``/``dropped`` count items (objects or products); ``problems`` says why each dropped item
    was dropped and names any field or structure that was discarded; ``repairs`` lists the
    syntax fixes applied to the text (fences removed, trailing commas, ...).
    """

    annotation: Annotation
    kept: int
    dropped: int
    problems: list[str] = field(default_factory=list)
    repairs: list[str] = field(default_factory=list)
    truncated: bool = False
    capped: int = 0

    @property
    def clean(self) -> bool:
        """True when nothing was dropped or discarded."""
        return not self.problems


def _pick(item: dict[str, Any], keys: tuple[str, ...]) -> tuple[bool, Any]:
    """The first of ``keys`` present in ``item`` (keys compared case-insensitively)."""
    for key in keys:
        if key in item:
            return True, item[key]
    lowered = {str(k).strip().lower(): v for k, v in item.items()}
    for key in keys:
        if key in lowered:
            return True, lowered[key]
    return False, None


def _show(value: Any, limit: int = 40) -> str:
    """A short printable repr of an answer value for a problem message."""
    try:
        text = repr(value)
    except ValueError:  # an integer too long to print
        return "<a number too long to print>"
    return strip_control(text if len(text) <= limit else text[: limit - 3] + "...")


def strip_control(text: str) -> str:
    """``text`` without terminal escape sequences, control characters or bidi overrides (each becomes a space).

    VLM answers (and hand-edited datasets) can carry ANSI colour codes or cursor movements that would
    be stored verbatim and replayed on the user's terminal when a label is printed.
    """
    return _CONTROL.sub(" ", _ESCAPE.sub(" ", text))


def _clean_text(value: Any) -> str | None:
    """Whitespace-collapsed text, or None for missing/placeholder values."""
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        try:
            value = str(value)
        except ValueError:  # an integer too long to print
            return None
    if not isinstance(value, str):
        return None
    return _clean_string(value)


@lru_cache(maxsize=1 << 16)
def _clean_string(value: str) -> str | None:
    """:func:`_clean_text` of a string (cached: a mapping run repeats its names, brands and ids)."""
    text = " ".join(strip_control(value).split())
    return None if text.lower() in _NULL_WORDS else text


def _number(value: Any, allow_percent: bool = False, allow_unit: str | None = None) -> tuple[float | None, bool]:
    """Read a number from a JSON value or a string; returns (number, was_percent)."""
    if isinstance(value, bool) or value is None:
        return None, False
    if isinstance(value, (int, float)):
        try:
            return float(value), False
        except OverflowError:  # a 400-digit integer: not a usable number (the caller drops it with a reason)
            return math.inf, False
    if not isinstance(value, str):
        return None, False
    text = value.strip().lower()
    percent = False
    if allow_percent and text.endswith("%"):
        text, percent = text[:-1].strip(), True
    if allow_unit is not None:
        text = re.sub(r"\s*(m|meters?|metres?)$", "", text)
    try:
        number = float(text)
    except ValueError:
        return None, False
    return number, percent


def normalize_perm(value: Any) -> Perm | None:
    """``"S"``/``"QS"``/``"D"`` for any usual spelling (``[Static]``, ``quasi static``, ``QS``), else None."""
    if not isinstance(value, str):
        return None
    key = re.sub(r"[^a-z]", "", value.lower())
    return _PERM_WORDS.get(key)


def _box(value: Any) -> tuple[Box | None, str | None]:
    """A validated box, or (None, reason). Only unambiguous layouts are accepted."""
    numbers: list[Any]
    if isinstance(value, str):
        if not _BOX_STRING.fullmatch(value):
            return None, f"box {_show(value)} is not four numbers"
        numbers = _BOX_NUMBER.findall(value)
    elif isinstance(value, dict):
        lowered = {str(k).lower(): v for k, v in value.items()}
        layouts = (("ymin", "xmin", "ymax", "xmax"), ("y1", "x1", "y2", "x2"), ("top", "left", "bottom", "right"))
        for names in layouts:
            if all(name in lowered for name in names):
                numbers = [lowered[name] for name in names]
                break
        else:
            return None, f"box {_show(value)} has no unambiguous corner names"
    elif isinstance(value, (list, tuple)):
        numbers = list(value)
        if len(numbers) == 1 and isinstance(numbers[0], (list, tuple, str)):
            return _box(numbers[0])
    else:
        return None, f"box {_show(value)} is not a list of four numbers"
    if len(numbers) != 4:
        return None, f"box has {len(numbers)} values, not 4"
    coords: list[float] = []
    for raw in numbers:
        number, _ = _number(raw)
        if number is None:
            return None, f"box value {_show(raw)} is not a number"
        if not math.isfinite(number):
            return None, "box has NaN or infinite values"
        coords.append(number)
    if any(c < 0.0 or c > 1000.0 for c in coords):
        return None, f"box {coords} is outside the 0-1000 range"
    y1, x1, y2, x2 = coords
    if y1 > y2 or x1 > x2:
        return None, f"box {coords} is not [y1, x1, y2, x2] with y1 <= y2 and x1 <= x2"
    if max(coords) <= 1.0 and not all(c.is_integer() for c in coords):
        return None, f"box {coords} looks normalized to 0-1, not 0-1000"
    return (y1, x1, y2, x2), None


def _depth(item: dict[str, Any], problems: list[str], where: str) -> float | None:
    present, raw = _pick(item, _DEPTH_KEYS)
    if not present or raw is None:
        return None
    depth, _ = _number(raw, allow_unit="m")
    if depth is None or not math.isfinite(depth) or depth <= 0.0:
        problems.append(f"{where}: depth_m {_show(raw)} discarded (not a positive finite number)")
        return None
    return depth


def _bool(value: Any) -> bool | None:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)) and value in (0, 1):
        return bool(value)
    if isinstance(value, str):
        word = value.strip().lower()
        if word in _TRUE_WORDS:
            return True
        if word in _FALSE_WORDS:
            return False
    return None


def _usable_item(item: Any, where: str, problems: list[str]) -> bool:
    """Whether an answer item is a complete JSON object (else the reason is noted in ``problems``)."""
    if not isinstance(item, dict):
        problems.append(f"{where}: dropped, not an object ({type(item).__name__})")
        return False
    if is_cut(item):
        problems.append(f"{where}: dropped, cut off by the end of the answer")
        return False
    return True


def _lab_object(item: Any, where: str, problems: list[str]) -> LabObject | None:
    if not _usable_item(item, where, problems):
        return None
    _, raw_label = _pick(item, _LABEL_KEYS)
    label = _clean_text(raw_label)
    tag_perm: Perm | None = None
    tag_blurry = False
    while label is not None and (match := _LABEL_TAG.match(label)):
        tag = (match.group(1) or match.group(2)).lower()
        if tag in _BLUR_TAGS:
            tag_blurry = True
        else:
            tag_perm = tag_perm or normalize_perm(tag)
        label = _clean_text(label[match.end() :])
    if label is None:
        problems.append(f"{where}: dropped, no label")
        return None
    has_perm, raw_perm = _pick(item, _PERM_KEYS)
    perm = normalize_perm(raw_perm) if has_perm and raw_perm is not None else tag_perm
    if perm is None:
        why = f"unknown permanence {_show(raw_perm)}" if has_perm and raw_perm is not None else "no permanence"
        problems.append(f"{where}: dropped, {why} ('{label}')")
        return None
    has_conf, raw_conf = _pick(item, _CONF_KEYS)
    if not has_conf or raw_conf is None:
        conf = 1.0
        problems.append(f"{where}: no confidence, taken as 1.0 ('{label}')")
    else:
        number, percent = _number(raw_conf, allow_percent=True)
        if number is None or not math.isfinite(number):
            problems.append(f"{where}: dropped, confidence {_show(raw_conf)} is not a number ('{label}')")
            return None
        if percent or (1.0 < number <= 100.0 and (number.is_integer() or number >= 10.0)):
            number /= 100.0
        if not 0.0 <= number <= 1.0:
            problems.append(f"{where}: dropped, confidence {_show(raw_conf)} outside 0..1 ('{label}')")
            return None
        conf = number
    has_box, raw_box = _pick(item, _BOX_KEYS)
    box: Box | None = None
    if has_box and raw_box is not None:
        box, reason = _box(raw_box)
        if box is None:
            problems.append(f"{where}: dropped, {reason} ('{label}')")
            return None
    blurry = tag_blurry
    has_blur, raw_blur = _pick(item, _BLUR_KEYS)
    if has_blur and raw_blur is not None:
        flag = _bool(raw_blur)
        if flag is None:
            problems.append(f"{where}: dropped, is_blurry {_show(raw_blur)} is not true/false ('{label}')")
            return None
        blurry = blurry or flag
    return LabObject(
        box=box, label=label, perm=perm, conf=conf, depth_m=_depth(item, problems, where), is_blurry=blurry
    )


def _grocery_product(item: Any, index: int, where: str, problems: list[str]) -> GroceryProduct | None:
    if not _usable_item(item, where, problems):
        return None
    _, raw_name = _pick(item, _NAME_KEYS)
    name = _clean_text(raw_name)
    if name is None:
        problems.append(f"{where}: dropped, no product_name")
        return None
    _, raw_id = _pick(item, ("id",))
    product_id = _clean_text(raw_id)
    if product_id is None:
        product_id = f"#{index}"
        problems.append(f"{where}: no id, named '{product_id}' ('{name}')")
    has_blur, raw_blur = _pick(item, _BLUR_KEYS)
    blurry = _bool(raw_blur) if has_blur else False
    if blurry is None:
        problems.append(f"{where}: dropped, is_blurry {_show(raw_blur)} is not true/false ('{name}')")
        return None
    has_box, raw_box = _pick(item, _BOX_KEYS)
    box: Box | None = None
    if has_box and raw_box is not None:
        box, reason = _box(raw_box)
        if box is None:
            problems.append(f"{where}: dropped, {reason} ('{name}')")
            return None
    _, raw_brand = _pick(item, ("brand",))
    _, raw_category = _pick(item, ("category",))
    return GroceryProduct(
        id=product_id,
        product_name=name,
        brand=_clean_text(raw_brand),
        category=_clean_text(raw_category),
        is_blurry=blurry,
        box=box,
        depth_m=_depth(item, problems, where),
    )


def _items_of(
    data: Any, domain: str, problems: list[str], repairs: list[str]
) -> tuple[list[Any], dict[str, Any] | None]:
    """The list of items in a top-level value, and the top-level object it came from (if any)."""
    list_keys = _LAB_LIST_KEYS if domain == Domain.LAB else _GROCERY_LIST_KEYS
    item_keys = _LABEL_KEYS if domain == Domain.LAB else _NAME_KEYS
    if isinstance(data, list):
        return data, None
    if not isinstance(data, dict):
        problems.append(f"answer is a {type(data).__name__}, not a JSON object or array")
        return [], None
    present, items = _pick(data, list_keys)
    if present:
        if items is None:
            return [], data
        if isinstance(items, list):
            return items, data
        if isinstance(items, dict):
            repairs.append("read a single item outside a list")
            return [items], data
        problems.append(f"'{list_keys[0]}' is a {type(items).__name__}, not a list")
        return [], data
    if _pick(data, item_keys)[0]:
        repairs.append("read a single item outside a list")
        return [data], None
    lists = [
        (key, value)
        for key, value in data.items()
        if isinstance(value, list) and any(isinstance(v, dict) for v in value)
    ]
    if len(lists) == 1:
        repairs.append(f"read the items from '{lists[0][0]}'")
        return lists[0][1], data
    if data:
        problems.append(f"answer has no '{list_keys[0]}' list (keys: {', '.join(map(str, list(data)[:8]))})")
    return [], data


def _build(
    data: Any, domain: str, problems: list[str], repairs: list[str], max_items: int
) -> tuple[Annotation, int, int, int]:
    """(annotation, kept, dropped, capped): at most ``max_items`` items are kept, the rest counted as capped."""
    items, top = _items_of(data, domain, problems, repairs)
    kept: list[Any] = []
    dropped = capped = 0
    for index, item in enumerate(items):
        if len(kept) >= max_items:
            capped = len(items) - index
            problems.append(
                f"the answer has {len(items)} items; kept the first {max_items} "
                f"(perception.max_objects_per_answer), ignored the other {capped}"
            )
            break
        where = f"item {index}"
        parsed = (
            _lab_object(item, where, problems)
            if domain == Domain.LAB
            else _grocery_product(item, index, where, problems)
        )
        if parsed is None:
            dropped += 1
        else:
            kept.append(parsed)
    if domain == Domain.LAB:
        return LabAnnotation(tuple(kept)), len(kept), dropped, capped
    suitable: bool | None = None
    if top is not None:
        present, raw = _pick(top, _SUITABLE_KEYS)
        if present:
            suitable = _bool(raw)
            if suitable is None:
                problems.append(f"suitable_for_localization {_show(raw)} is not true/false; decided by the products")
    if suitable is None:
        suitable = bool(kept)
    return GroceryAnnotation(tuple(kept), suitable_for_localization=suitable), len(kept), dropped, capped


def _raise_if_strict(result: ParseResult, strict: bool, path: str | Path | None, line: int | None) -> ParseResult:
    if strict and result.problems:
        shown = "; ".join(result.problems[:5])
        more = f" (+{len(result.problems) - 5} more)" if len(result.problems) > 5 else ""
        raise AnnotationError(f"annotation rejected: {shown}{more}", path=path, line=line)
    return result


def _unwrap_json_string(text: str) -> str:
    """The inner text of an answer that is one JSON string holding the JSON (``"[{\\"box\\": ...}]"``)."""
    stripped = text.strip()
    if len(stripped) >= 2 and stripped[0] == '"' and stripped[-1] == '"':
        try:
            inner = json.loads(stripped)
        except ValueError:
            return text
        if isinstance(inner, str) and inner.strip()[:1] in ("[", "{"):
            return inner
    return text


def parse_vlm_text(
    text: str | None,
    domain: str,
    *,
    strict: bool = False,
    path: str | Path | None = None,
    line: int | None = None,
    max_items: int = MAX_ITEMS_PER_ANSWER,
) -> ParseResult:
    """Parse a raw VLM answer for ``domain`` ("lab" or "grocery").

    Never raises for a broken answer: an unreadable one gives an empty annotation with the reason in
    ``problems``. With ``strict=True`` any problem raises :class:`AnnotationError` (naming ``path``
    and ``line`` when given). At most ``max_items`` objects are kept (``capped`` counts the rest).
    """
    check_domain(domain)
    problems: list[str] = []
    if text is None or not str(text).strip():
        problems.append("empty answer")
        return _raise_if_strict(ParseResult(empty_annotation(domain), 0, 0, problems), strict, path, line)
    inner = _unwrap_json_string(str(text))
    extraction = extract_json(inner)
    if not extraction.found:
        problems.append("no JSON object or array found in the answer")
        return _raise_if_strict(ParseResult(empty_annotation(domain), 0, 0, problems), strict, path, line)
    if extraction.truncated:
        problems.append("answer was cut off; kept the items completed before the cut")
    repairs = list(extraction.repairs)
    if inner is not text:
        repairs.insert(0, "decoded an answer given as one JSON string")
    annotation, kept, dropped, capped = _build(extraction.value, domain, problems, repairs, max_items)
    result = ParseResult(annotation, kept, dropped, problems, repairs, extraction.truncated, capped)
    return _raise_if_strict(result, strict, path, line)


def parse_annotation_data(
    data: Any,
    domain: str,
    *,
    strict: bool = False,
    path: str | Path | None = None,
    line: int | None = None,
    max_items: int = MAX_ITEMS_PER_ANSWER,
) -> ParseResult:
    """Like :func:`parse_vlm_text` for an already-decoded value (a dataset frame's ``annotation``)."""
    check_domain(domain)
    problems: list[str] = []
    if data is None:
        return ParseResult(empty_annotation(domain), 0, 0, problems)
    if isinstance(data, str):
        return parse_vlm_text(data, domain, strict=strict, path=path, line=line, max_items=max_items)
    repairs: list[str] = []
    annotation, kept, dropped, capped = _build(data, domain, problems, repairs, max_items)
    result = ParseResult(annotation, kept, dropped, problems, repairs, capped=capped)
    return _raise_if_strict(result, strict, path, line)


def annotation_from_dict(
    data: Any,
    domain: str,
    *,
    strict: bool = False,
    path: str | Path | None = None,
    line: int | None = None,
    max_items: int = MAX_ITEMS_PER_ANSWER,
) -> Annotation:
    """The typed annotation of a dataset frame's ``annotation`` dict (lenient; dropped items logged, items
    past ``max_items`` ignored with a warning)."""
    result = parse_annotation_data(data, domain, strict=strict, path=path, line=line, max_items=max_items)
    where = "" if path is None else (f"{path}:{line}: " if line is not None else f"{path}: ")
    if result.capped:
        logger.warning("%sannotation: kept the first %d of %d objects", where, result.kept, result.kept + result.capped)
    if result.problems:
        logger.debug(
            "%sannotation: kept %d, dropped %d: %s", where, result.kept, result.dropped, "; ".join(result.problems)
        )
    return result.annotation
