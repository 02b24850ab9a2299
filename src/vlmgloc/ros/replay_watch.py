"""``--vlm replay`` is never silent: it answers only images stored in the dataset.

The replay back end matches an image by its bytes against the dataset's annotated images. On a robot
or a bag the dataset never saw, every request misses and the filter runs on scans alone. This module
refuses a dataset with no stored image at the start and warns, loudly and repeatedly, while images
keep missing; ``localize-bag`` fails at the end when none was answered.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from vlmgloc.errors import ConfigError
from vlmgloc.live import LiveLocalizer

if TYPE_CHECKING:
    from vlmgloc.perception.vlm.replay import ReplayBackend

__all__ = ["ReplayWatch", "INSTEAD"]

INSTEAD = "use --vlm openai / gemini (a live VLM, --base-url for a local server) or --vlm none (scans only)"
MISSES_BEFORE_WARNING = 3


class ReplayWatch:
    """Watches the VLM counts of a live core whose back end is the dataset replay.

    Args:
        live: the live core (its ``perception.counts``).
        backend: its replay back end.
        every_misses: repeat the warning after this many more unanswered images while nothing answers.
    """

    def __init__(self, live: LiveLocalizer, backend: ReplayBackend, every_misses: int = 25):
        self.live = live
        self.backend = backend
        self.every_misses = every_misses
        self._warned_at = 0

    @classmethod
    def attach(cls, live: LiveLocalizer, every_misses: int = 25) -> ReplayWatch | None:
        """A watch when ``live`` asks the replay back end, else None; refuses a dataset with nothing stored."""
        from vlmgloc.perception.vlm.replay import ReplayBackend

        annotator = getattr(live.perceiver, "annotator", None)
        backend = getattr(getattr(annotator, "client", None), "backend", None)
        if not isinstance(backend, ReplayBackend):
            return None
        root = backend.source.root
        if backend.stored_images == 0:
            raise ConfigError(
                f"--vlm replay answers only images stored in the dataset, and {root} holds no annotated image: "
                f"{INSTEAD}",
                path=root,
            )
        return cls(live, backend, every_misses)

    def start_line(self) -> str:
        """What to say at start: where the answers come from."""
        return (
            f"--vlm replay: VLM answers come from the {self.backend.stored_images} annotated images stored in "
            f"{self.backend.source.root}; any other image goes unanswered ({INSTEAD})"
        )

    def warning(self) -> str | None:
        """A warning to log now, while images are offered and none has been answered, else None."""
        counts = self.live.perception.counts
        missed = counts.failed
        if counts.applied or counts.superseded or missed < MISSES_BEFORE_WARNING:
            return None
        if self._warned_at and missed - self._warned_at < self.every_misses:
            return None
        self._warned_at = missed
        return (
            f"--vlm replay answered none of the {missed} images so far: they are not stored in "
            f"{self.backend.source.root}, so localization runs on scans alone; {INSTEAD}"
        )

    def nothing_answered(self) -> bool:
        """True when images went to the VLM and none was answered."""
        counts = self.live.perception.counts
        return counts.failed > 0 and counts.applied == 0 and counts.superseded == 0
