"""Find and read the JSON value in a raw VLM answer, however it arrives.

VLMs wrap JSON in markdown fences or prose, leave trailing commas, use single quotes or Python
literals (``True``/``None``), put unescaped quotes inside strings, and get cut off mid-answer when
they hit their output limit. :func:`extract_json` tries the strict ``json`` decoder first and only
then a small lenient reader that repairs these, and it reports every repair it made.

A truncated container comes back as :class:`CutList` / :class:`CutDict`: it holds the elements that
were complete before the cut, plus the cut element itself if that was a container (so the caller can
count it as dropped). A cut scalar (half a string or number) is left out.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any

__all__ = ["CutList", "CutDict", "is_cut", "JsonExtraction", "extract_json", "loads_lenient"]

_MAX_START_POSITIONS = 64
_MAX_INT_DIGITS = 400
_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[ \t]*\r?\n?(.*?)(```|\Z)", re.DOTALL)
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_IDENT = re.compile(r"[A-Za-z_$][A-Za-z0-9_$-]*")
_LITERALS: dict[str, Any] = {
    "true": True,
    "false": False,
    "null": None,
    "True": True,
    "False": False,
    "None": None,
    "TRUE": True,
    "FALSE": False,
    "NULL": None,
    "NaN": float("nan"),
    "nan": float("nan"),
    "Infinity": float("inf"),
    "inf": float("inf"),
    "undefined": None,
}
_CLOSERS = ",:}]"


class CutList(list[Any]):
    """A JSON array whose text ended before its closing bracket."""


class CutDict(dict[str, Any]):
    """A JSON object whose text ended before its closing brace."""


def is_cut(value: Any) -> bool:
    """True for a container that was truncated."""
    return isinstance(value, (CutList, CutDict))


@dataclass
class JsonExtraction:
    """The JSON value found in a text, how it was found, and what had to be repaired."""

    value: Any = None
    found: bool = False
    truncated: bool = False
    repairs: list[str] = field(default_factory=list)


class _EndOfText(Exception):
    """The text ended inside a value."""


class _Syntax(Exception):
    """The text is not (repairable) JSON at this position."""


class _Reader:
    """A forgiving recursive-descent JSON reader over ``text`` starting at ``pos``."""

    def __init__(self, text: str, pos: int) -> None:
        self.text = text
        self.pos = pos
        self.repairs: set[str] = set()

    def skip_space(self) -> None:
        text, n = self.text, len(self.text)
        while self.pos < n:
            ch = text[self.pos]
            if ch in " \t\r\n\ufeff\u00a0":
                self.pos += 1
            elif text.startswith("//", self.pos) or (ch == "#" and self._line_start()):
                end = text.find("\n", self.pos)
                self.pos = n if end < 0 else end + 1
                self.repairs.add("removed comments")
            elif text.startswith("/*", self.pos):
                end = text.find("*/", self.pos + 2)
                self.pos = n if end < 0 else end + 2
                self.repairs.add("removed comments")
            else:
                break

    def _line_start(self) -> bool:
        before = self.text[: self.pos].rstrip(" \t")
        return before == "" or before.endswith("\n")

    def at_end(self) -> bool:
        return self.pos >= len(self.text)

    def peek(self) -> str:
        if self.at_end():
            raise _EndOfText
        return self.text[self.pos]

    def value(self) -> tuple[Any, bool]:
        """Read one value; returns (value, complete)."""
        self.skip_space()
        ch = self.peek()
        if ch == "{":
            return self.object()
        if ch == "[":
            return self.array()
        if ch in "\"'\u201c\u2018":
            return self.string(), True
        if ch in "+-.0123456789":
            return self.number()
        match = _IDENT.match(self.text, self.pos)
        if match is None:
            raise _Syntax(f"unexpected character {ch!r}")
        word = match.group(0)
        self.pos = match.end()
        if word in _LITERALS:
            if word not in ("true", "false", "null"):
                self.repairs.add("converted non-JSON literals")
            if self.at_end() and any(lit.startswith(word) and lit != word for lit in _LITERALS):
                raise _EndOfText
            return _LITERALS[word], True
        if self.at_end():
            raise _EndOfText
        self.repairs.add("quoted bare words")
        return word, True

    def number(self) -> tuple[Any, bool]:
        if self.text.startswith("-Infinity", self.pos) or self.text.startswith("-inf", self.pos):
            self.pos += 9 if self.text.startswith("-Infinity", self.pos) else 4
            self.repairs.add("converted non-JSON literals")
            return float("-inf"), True
        match = _NUMBER.match(self.text, self.pos)
        if match is None:
            raise _Syntax(f"bad number at {self.text[self.pos : self.pos + 10]!r}")
        self.pos = match.end()
        if self.at_end():
            raise _EndOfText  # the number may have been cut mid-digits
        token = match.group(0)
        if self.text[self.pos] == "%":
            self.pos += 1
            self.repairs.add("quoted percentages")
            return token + "%", True
        if re.fullmatch(r"[+-]?\d+", token) and len(token) <= _MAX_INT_DIGITS:
            return int(token), True
        return float(token), True  # a longer integer reads as a float (inf when too large)

    def string(self) -> str:
        quote = self.text[self.pos]
        closing = {"\u201c": "\u201d", "\u2018": "\u2019"}.get(quote, quote)
        if quote != '"':
            self.repairs.add("converted single or typographic quotes")
        self.pos += 1
        out: list[str] = []
        text, n = self.text, len(self.text)
        while True:
            if self.pos >= n:
                raise _EndOfText
            ch = text[self.pos]
            if ch == "\\":
                if self.pos + 1 >= n:
                    raise _EndOfText
                esc = text[self.pos + 1]
                if esc == "u":
                    digits = text[self.pos + 2 : self.pos + 6]
                    if len(digits) < 4:
                        raise _EndOfText
                    try:
                        out.append(chr(int(digits, 16)))
                    except ValueError:
                        out.append("\\u")
                        self.pos += 2
                        continue
                    self.pos += 6
                    continue
                out.append({"n": "\n", "t": "\t", "r": "\r", "b": "\b", "f": "\f"}.get(esc, esc))
                self.pos += 2
                continue
            if ch == closing or (ch == quote and quote == '"'):
                if self._closes_string(self.pos + 1):
                    self.pos += 1
                    return "".join(out)
                self.repairs.add("kept unescaped quotes inside strings")
            elif ch == "\n" and quote != '"':
                raise _Syntax("newline inside a single-quoted string")
            out.append(ch)
            self.pos += 1

    def _closes_string(self, after: int) -> bool:
        """A quote closes its string only if what follows is structure (or the end)."""
        text, n = self.text, len(self.text)
        i = after
        while i < n and text[i] in " \t\r":
            i += 1
        if i >= n or text[i] == "\n":
            return True
        return text[i] in _CLOSERS

    def key(self) -> str:
        self.skip_space()
        ch = self.peek()
        if ch in "\"'\u201c\u2018":
            return self.string()
        match = _IDENT.match(self.text, self.pos) or _NUMBER.match(self.text, self.pos)
        if match is None:
            raise _Syntax(f"expected an object key, found {ch!r}")
        self.pos = match.end()
        if self.at_end():
            raise _EndOfText
        self.repairs.add("quoted bare keys")
        return match.group(0)

    def array(self) -> tuple[list[Any], bool]:
        self.pos += 1
        items: list[Any] = []
        expecting_value = True
        while True:
            try:
                self.skip_space()
                ch = self.peek()
            except _EndOfText:
                return CutList(items), False
            if ch == "]":
                if expecting_value and items:
                    self.repairs.add("removed trailing commas")
                self.pos += 1
                return items, True
            if ch == ",":
                if expecting_value:
                    self.repairs.add("removed extra commas")
                self.pos += 1
                expecting_value = True
                continue
            if not expecting_value:
                self.repairs.add("inserted missing commas")
            try:
                item, complete = self.value()
            except _EndOfText:
                return CutList(items), False
            if not complete:
                items.append(item)
                return CutList(items), False
            items.append(item)
            expecting_value = False

    def object(self) -> tuple[dict[str, Any], bool]:
        self.pos += 1
        items: dict[str, Any] = {}
        expecting_key = True
        while True:
            try:
                self.skip_space()
                ch = self.peek()
            except _EndOfText:
                return CutDict(items), False
            if ch == "}":
                if expecting_key and items:
                    self.repairs.add("removed trailing commas")
                self.pos += 1
                return items, True
            if ch == ",":
                if expecting_key:
                    self.repairs.add("removed extra commas")
                self.pos += 1
                expecting_key = True
                continue
            if not expecting_key:
                self.repairs.add("inserted missing commas")
            try:
                name = self.key()
                self.skip_space()
                sep = self.peek()
                if sep not in ":=":
                    raise _Syntax(f"expected ':' after key {name!r}, found {sep!r}")
                self.pos += 1
                item, complete = self.value()
            except _EndOfText:
                return CutDict(items), False
            if not complete:
                items[str(name)] = item
                return CutDict(items), False
            items[str(name)] = item
            expecting_key = False


def loads_lenient(text: str, start: int = 0) -> tuple[Any, bool, set[str]]:
    """Read one JSON-like value at ``start``; returns (value, complete, repairs).

    Raises ValueError if the text at ``start`` is not a JSON value even after repairs.
    """
    reader = _Reader(text, start)
    try:
        value, complete = reader.value()
    except _EndOfText:
        raise ValueError("the text ends before any value") from None
    except _Syntax as error:
        raise ValueError(str(error)) from None
    except RecursionError:
        raise ValueError("nested too deeply") from None
    return value, complete, reader.repairs


def _candidate_texts(text: str) -> list[tuple[str, list[str]]]:
    """The fenced blocks (in order), then the whole text."""
    candidates: list[tuple[str, list[str]]] = []
    for match in _FENCE.finditer(text):
        body = match.group(2)
        note = ["removed markdown fences"]
        if match.group(3) == "":
            note.append("the markdown fence was never closed")
        if body.strip():
            candidates.append((body, note))
    candidates.append((text, []))
    return candidates


def _starts(text: str) -> list[int]:
    starts = [i for i, ch in enumerate(text) if ch in "[{"]
    return starts[:_MAX_START_POSITIONS]


def _holds_objects(value: Any) -> bool:
    if isinstance(value, dict):
        return True
    return isinstance(value, list) and any(isinstance(item, dict) for item in value)


def extract_json(text: str) -> JsonExtraction:
    """Find the JSON array or object a VLM answered with, repairing what can be repaired.

    Candidates are tried in order: fenced blocks, then the whole text; within each, every ``[`` or
    ``{`` from the left. The first value that is an object, or an array holding an object, wins;
    failing that, the first array (an empty answer ``[]`` is a valid answer).
    """
    fallback: JsonExtraction | None = None
    decoder = json.JSONDecoder()
    for candidate, notes in _candidate_texts(text):
        for start in _starts(candidate):
            repairs = list(notes)
            try:
                value, end = decoder.raw_decode(candidate, start)
                complete = True
                if candidate[:start].strip() or candidate[end:].strip():
                    repairs.append("ignored text around the JSON")
            except (ValueError, RecursionError):
                try:
                    value, complete, fixes = loads_lenient(candidate, start)
                except ValueError:
                    continue
                repairs.extend(sorted(fixes))
                if candidate[:start].strip():
                    repairs.append("ignored text around the JSON")
            if not isinstance(value, (list, dict)):
                continue
            result = JsonExtraction(value=value, found=True, truncated=not complete, repairs=repairs)
            if _holds_objects(value):
                return result
            if fallback is None:
                fallback = result
    return fallback if fallback is not None else JsonExtraction()
