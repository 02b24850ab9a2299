"""The published state: the core's by default; with a hold, a short converged -> recovering is held back."""

from __future__ import annotations

from vlmgloc.live import LiveState
from vlmgloc.ros.params import NodeParams
from vlmgloc.ros.state import PublishedState

C, R, L, S = LiveState.converged, LiveState.recovering, LiveState.lost, LiveState.searching


def run(states: list[LiveState], hold: int = 3) -> list[LiveState | None]:
    published = PublishedState(hold)
    return [published.observe(state, updated=True) for state in states]


def test_a_one_step_recovering_blip_is_not_published():
    assert run([S, C, R, C, C, R, R, C]) == [S, C, None, None, None, None, None, None]


def test_recovering_that_lasts_is_published_after_hold_updates():
    assert run([C, R, R, R, R, C]) == [C, None, None, R, None, C]


def test_the_default_publishes_every_change_of_the_core_at_once():
    assert run([S, C, R, C, L, S], hold=NodeParams().state_hold_updates) == [S, C, R, C, L, S]


def test_lost_and_searching_pass_at_once():
    assert run([C, L, R, C, S]) == [C, L, R, C, S]


def test_scans_without_a_filter_update_do_not_count():
    published = PublishedState(2)
    assert published.observe(C, True) is C
    assert [published.observe(R, False) for _ in range(5)] == [None] * 5
    assert published.observe(R, True) is None and published.observe(R, True) is R


def test_commands_publish_at_once_and_only_changes():
    published = PublishedState(3)
    assert published.command(S) is S and published.command(S) is None
    assert published.observe(C, True) is C and published.command(S) is S
