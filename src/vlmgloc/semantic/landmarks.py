"""Landmarks: VLM detections from the mapping run, placed in the map frame and fused per object.

A detection's bearing comes from its box centre (camera model) and its range from ``depth_m`` (or the
median valid depth in its box); with the frame's ``gt`` pose this gives a map-frame point. Detections
of one object are fused by spatial proximity plus label similarity (character-trigram Jaccard: no
encoder needed), and objects seen fewer than ``min_observations`` times are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vlmgloc.errors import SemanticMapError

__all__ = ["Landmark"]


@dataclass
class Landmark:
    """One fused object of the mapping run.

    Attributes:
        id: index in the landmark table.
        x, y: fused map-frame position (metres).
        label: representative description (the medoid of the label variants).
        perm: permanence "S" or "QS" (majority of the sightings).
        cls: fixed class (lab class or grocery category) by majority, or None.
        n_observations: sightings fused into this object.
        variants: every distinct label seen for it, most frequent first (for fine-tuning).
        variant_counts: how often each variant was seen.
    """

    id: int
    x: float
    y: float
    label: str
    perm: str = "S"
    cls: str | None = None
    n_observations: int = 1
    variants: list[str] = field(default_factory=list)
    variant_counts: list[int] = field(default_factory=list)

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id, "x": self.x, "y": self.y, "label": self.label, "perm": self.perm, "cls": self.cls,
            "n_observations": self.n_observations, "variants": list(self.variants),
            "variant_counts": list(self.variant_counts),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Landmark":
        try:
            return cls(
                id=int(data["id"]), x=float(data["x"]), y=float(data["y"]), label=str(data["label"]),
                perm=str(data.get("perm", "S")), cls=data.get("cls"),
                n_observations=int(data.get("n_observations", 1)),
                variants=[str(v) for v in data.get("variants", [])],
                variant_counts=[int(c) for c in data.get("variant_counts", [])],
            )
        except (KeyError, TypeError, ValueError) as error:
            raise SemanticMapError(f"bad landmark record {data!r}: {error}") from None
