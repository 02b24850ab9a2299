"""The project's closed sets of names, defined once as ``str``-valued enums.

Each member *is* its string (``Domain.LAB == "lab"``, ``f"{Domain.LAB}" == "lab"``), so YAML, JSON
and command-line values keep working unchanged; pydantic fields of these types accept the plain
strings and reject anything else with the list of choices.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any

__all__ = [
    "Domain",
    "Method",
    "EvaluatedMethod",
    "SEMANTIC_METHODS",
    "RangeMode",
    "Perm",
    "VlmBackendName",
    "choices",
]


class _Category(StrEnum):
    """A ``StrEnum`` that pydantic validates as an enum and serializes as its plain string.

    Serializing by value also accepts a field whose default was given as the bare string.
    """

    @classmethod
    def __get_pydantic_core_schema__(cls, source: type[Any], handler: Any) -> Any:
        from pydantic_core import core_schema

        schema = handler(source)
        schema["serialization"] = core_schema.plain_serializer_function_ser_schema(
            lambda value, info: str(value) if info.mode == "json" else value, info_arg=True
        )
        return schema


class Domain(_Category):
    """The two kinds of environment, which differ in their VLM front end and parameter preset."""

    LAB = "lab"
    GROCERY = "grocery"


class Method(_Category):
    """Localization methods: ours, the range-only AMCL baseline, and the FCS-MCL class-vector baseline."""

    VLMGLOC = "vlmgloc"
    AMCL = "amcl"
    FCS = "fcs"


SEMANTIC_METHODS: tuple[Method, ...] = (Method.VLMGLOC, Method.FCS)
"""The methods that need a semantic map."""


class EvaluatedMethod(_Category):
    """A method at one operating point: a row of an evaluation's tables (a key of results.json's
    ``methods``). ``<method>`` runs the recommended settings, ``<method>-paper`` the paper's: VLM-GLoc
    as Appendix A gives it, AMCL as nav2_amcl ships it, FCS-MCL as Section 5 describes it."""

    VLMGLOC = "vlmgloc"
    VLMGLOC_PAPER = "vlmgloc-paper"
    AMCL = "amcl"
    AMCL_PAPER = "amcl-paper"
    FCS = "fcs"
    FCS_PAPER = "fcs-paper"

    @property
    def method(self) -> Method:
        """The localizer this row runs."""
        return Method(self.value.removesuffix("-paper"))

    @property
    def paper(self) -> bool:
        """Whether this row runs the paper's operating point."""
        return self.value.endswith("-paper")

    @classmethod
    def at(cls, method: str, paper: bool) -> EvaluatedMethod:
        """The row of ``method`` at the paper's (``paper``) or the recommended operating point."""
        return cls(f"{Method(method).value}-paper" if paper else Method(method).value)


class RangeMode(_Category):
    """How the range model enters VLM-GLoc's weights (``config.semantic.range_mode``)."""

    REWEIGHT = "reweight"
    RERANK = "rerank"


class Perm(_Category):
    """Permanence of a lab object (Section 4.1): static, quasi-static (moves between visits), dynamic."""

    STATIC = "S"
    QUASI_STATIC = "QS"
    DYNAMIC = "D"

    @property
    def tag(self) -> str:
        """The word written in scene strings: ``[Static]``, ``[Quasi-Static]``, ``[Dynamic]``."""
        return _TAGS[self]


class VlmBackendName(_Category):
    """Where image descriptions come from: Gemini, any OpenAI-compatible server, or the answers a
    dataset already stores (replay, matched by image bytes)."""

    GEMINI = "gemini"
    OPENAI = "openai"
    REPLAY = "replay"


_TAGS = {Perm.STATIC: "Static", Perm.QUASI_STATIC: "Quasi-Static", Perm.DYNAMIC: "Dynamic"}


def choices(kind: type[StrEnum]) -> str:
    """``"a, b or c"``: the members of ``kind`` for an error message."""
    values = [member.value for member in kind]
    return values[0] if len(values) == 1 else ", ".join(values[:-1]) + " or " + values[-1]
