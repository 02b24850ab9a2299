"""The localization state as the ROS outputs publish it: the live core's, with optional hysteresis.

By default (``state_hold_updates`` 1) every change of the core's state is published at once, so the
state topic says what ``OUT.states.jsonl`` records. A larger ``hold`` publishes ``converged ->
recovering`` only once it lasted ``hold`` filter updates, for a stack that reacts badly to a short
``recovering``; every other change (``lost`` is already held by the core for ``lost_after_updates``,
commands reset to ``searching``, back to ``converged``) is published at once.
"""

from __future__ import annotations

from vlmgloc.live import LiveState

__all__ = ["PublishedState"]


class PublishedState:
    """Decides which state changes reach the state topic (one per node or output bag)."""

    def __init__(self, hold: int):
        self.hold = hold
        self.published: LiveState | None = None
        self._held = 0

    def observe(self, state: LiveState, updated: bool) -> LiveState | None:
        """The state to publish now after a scan's answer, or None when the published one stands."""
        if state is self.published:
            self._held = 0
            return None
        if self.published is LiveState.converged and state is LiveState.recovering:
            self._held += int(updated)
            if self._held < self.hold:
                return None
        return self.command(state)

    def command(self, state: LiveState) -> LiveState | None:
        """The state after a command (initial pose, global localization): published at once if new."""
        self._held = 0
        if state is self.published:
            return None
        self.published = state
        return state
