"""Error messages that point users somewhere must point at something that exists."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_FOR_EXTRA = re.compile(r'for_extra\(\s*(?:"([^"]+)"|[^,]+),\s*"([^"]+)"\s*\)')


def _extras() -> dict[str, list[str]]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]


def _requirement_names(requirements: list[str], extras: dict[str, list[str]]) -> set[str]:
    names: set[str] = set()
    for requirement in requirements:
        nested = re.fullmatch(r"vlmgloc\[([a-z,]+)\]", requirement)
        if nested:
            for extra in nested.group(1).split(","):
                names |= _requirement_names(extras[extra], extras)
        else:
            names.add(re.split(r"[<>=!~\[ ;]", requirement, maxsplit=1)[0].lower())
    return names


def test_every_missing_dependency_message_names_a_real_extra_holding_the_package():
    """``pip install 'vlmgloc[EXTRA]'`` in a MissingDependencyError must install that package
    (three messages named extras that pyproject.toml does not have: faiss, encoder, finetune)."""
    extras = _extras()
    calls = [
        (path, match.group(1), match.group(2))
        for path in sorted((ROOT / "src" / "vlmgloc").rglob("*.py"))
        for match in _FOR_EXTRA.finditer(path.read_text())
    ]
    assert len(calls) >= 15
    for path, package, extra in calls:
        assert extra in extras, f"{path.relative_to(ROOT)}: extra '{extra}' is not in pyproject.toml"
        if package is not None:
            assert package.lower() in _requirement_names(extras[extra], extras), (
                f"{path.relative_to(ROOT)}: vlmgloc[{extra}] does not install {package}"
            )
