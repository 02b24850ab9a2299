"""One exception root for every user-facing failure.

The CLI catches :class:`VlmGlocError` and prints ``str(error)`` as one red line (exit code 1),
so each message must name the file (and line, where there is one) and the problem.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "VlmGlocError",
    "ConfigError",
    "MapError",
    "DatasetError",
    "TrajectoryError",
    "AnnotationError",
    "SemanticMapError",
    "EncoderError",
    "LocalizationError",
    "VlmBackendError",
    "ImportDataError",
    "VisualizationError",
    "MissingDependencyError",
]


class VlmGlocError(Exception):
    """Root of every error vlmgloc raises for bad input or an unusable environment.

    Args:
        message: what is wrong, in words a user can act on.
        path: the file the problem is in, if any.
        line: the 1-based line number in ``path``, if any.
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.message = message
        self.path = Path(path) if path is not None else None
        self.line = line
        super().__init__(self.__str__())

    def __str__(self) -> str:
        if self.path is None:
            return self.message
        where = f"{self.path}:{self.line}" if self.line is not None else str(self.path)
        return f"{where}: {self.message}"


class ConfigError(VlmGlocError):
    """A configuration file or override is invalid."""


class MapError(VlmGlocError):
    """An occupancy map (YAML + image) cannot be loaded or is inconsistent."""


class DatasetError(VlmGlocError):
    """A dataset folder does not follow the dataset contract."""


class TrajectoryError(VlmGlocError):
    """A trajectory file (TUM) is malformed."""


class AnnotationError(VlmGlocError):
    """A VLM annotation cannot be parsed or is invalid."""


class SemanticMapError(VlmGlocError):
    """A semantic map cannot be built, saved or loaded (or does not match its inputs)."""


class EncoderError(VlmGlocError):
    """The sentence encoder or its adapter cannot be loaded."""


class LocalizationError(VlmGlocError):
    """A localizer was given inputs it cannot use."""


class VlmBackendError(VlmGlocError):
    """A VLM back end failed (after retries) or is misconfigured."""


class ImportDataError(VlmGlocError):
    """A ROS bag, CARMEN log or other foreign recording cannot be imported."""


class VisualizationError(VlmGlocError):
    """A live view, replay, recording or map page cannot be made from what was given."""


class MissingDependencyError(VlmGlocError):
    """An optional dependency (an extra) is needed for this feature but is not installed."""

    @classmethod
    def for_extra(cls, package: str, extra: str) -> MissingDependencyError:
        return cls(f"this feature needs the '{package}' package: install it with pip install 'vlmgloc[{extra}]'")
