"""states.jsonl: write -> read round trip, arrays, and clear errors with file and line."""

from __future__ import annotations

import numpy as np
import pytest

from vlmgloc.data.states import FrameState, StateTrack, claim_summary, read_states, states_path, write_states
from vlmgloc.errors import TrajectoryError


def test_round_trip_and_track(tmp_path) -> None:
    states = [
        FrameState(0.0, "searching", withheld="confirming"),
        FrameState(0.5, "converged", np.array([1.0, 2.0, 0.5]), np.diag([0.01, 0.02, 0.03])),
        FrameState(1.0, "lost", np.array([1.5, 2.0, 0.4]), None, "scan_fit"),
    ]
    path = write_states(tmp_path / "run.states.jsonl", states)
    back = read_states(path)
    assert [s.state for s in back] == ["searching", "converged", "lost"]
    assert [s.withheld for s in back] == ["confirming", None, "scan_fit"]
    assert back[0].pose is None and back[0].covariance is None
    assert np.allclose(back[1].covariance, np.diag([0.01, 0.02, 0.03])) and np.allclose(back[2].pose, [1.5, 2.0, 0.4])
    track = StateTrack.from_states(back)
    assert list(track.converged) == [False, True, False]
    assert np.isnan(track.poses[0]).all() and np.isnan(track.covariances[2]).all()
    assert states_path(tmp_path / "run.tum") == tmp_path / "run.states.jsonl"


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ('{"t": 0, "state": "sure"}', "'state' must be one of"),
        ('{"t": "x", "state": "lost"}', "'t' must be a finite number"),
        ('{"t": 0, "state": "lost", "pose": [1, 2]}', "'pose' must be 3 finite numbers"),
        ('{"t": 0, "state": "lost", "covariance": [[1]]}', "'covariance' must be 3 x 3 finite"),
        ("not json", "not JSON"),
        ('{"t": 0, "state": "lost", "withheld": 3}', "'withheld' must be a string or null"),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path, line: str, message: str) -> None:
    path = tmp_path / "s.states.jsonl"
    path.write_text('{"t": 0, "state": "searching", "pose": null, "covariance": null}\n' + line + "\n")
    with pytest.raises(TrajectoryError, match=message) as info:
        read_states(path)
    assert info.value.path == path and info.value.line == 2


def test_a_file_without_withheld_reads_as_none(tmp_path) -> None:
    """``withheld`` came after the first states files: a line without it is read, with None."""
    path = tmp_path / "old.states.jsonl"
    path.write_text('{"t": 0, "state": "searching", "pose": null, "covariance": null}\n')
    assert read_states(path)[0].withheld is None


def test_claim_summary_counts_converged_frames_and_the_reasons_of_the_others_known_answer() -> None:
    """Ten frames: 4 converged; of the 6 others 3 scan_fit, 2 confirming, 1 with no reason recorded."""
    reasons = ["confirming", "confirming", None, "scan_fit", "scan_fit", "scan_fit"]
    states = [FrameState(float(i), "converged") for i in range(4)]
    states += [FrameState(4.0 + i, "searching", withheld=r) for i, r in enumerate(reasons)]
    summary = claim_summary(states)
    assert summary.frames == 10 and summary.converged_share == 0.4
    assert summary.withheld_shares == (("scan_fit", 0.5), ("confirming", 2 / 6), ("not recorded", 1 / 6))
    assert summary.describe(top=2) == (
        "converged on 40 % of 10 frames; the others withheld by scan_fit 50 %, confirming 33 %"
    )
    assert claim_summary(states[:4]).describe() == "converged on 100 % of 4 frames"
    assert claim_summary([]).describe() == "no frames"
