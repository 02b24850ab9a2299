"""Replays: frame selection and alignment by hand, a GIF with the expected frame count, the CLI end to end."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from vlmgloc.cli import main
from vlmgloc.errors import VisualizationError
from vlmgloc.maps import OccupancyMap
from vlmgloc.viz.replay import frame_selection, last_scene_texts, render_replay, replay_inputs

pytest.importorskip("matplotlib")


def test_frame_selection_keeps_the_last_frame_and_thins_evenly() -> None:
    assert list(frame_selection(10)) == list(range(10))
    assert list(frame_selection(10, stride=4)) == [0, 4, 8, 9]
    assert list(frame_selection(10, start=3, stop=6)) == [3, 4, 5]
    assert list(frame_selection(101, max_frames=5)) == [0, 25, 50, 75, 100]
    for bad in ({"stride": 0}, {"start": 10}, {"max_frames": 0}):
        with pytest.raises(VisualizationError):
            frame_selection(10, **bad)


def test_last_scene_texts_carry_the_latest_update() -> None:
    assert last_scene_texts([None, "a", None, "", None]) == [None, (1, "a"), (1, "a"), (3, ""), (3, "")]


def square_map() -> OccupancyMap:
    grid = np.zeros((40, 40), dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    return OccupancyMap.from_array(grid, 0.1, (0.0, 0.0, 0.0))


def test_estimates_are_matched_to_frames_by_time() -> None:
    t = np.arange(6) * 0.2
    gt = np.column_stack([t, t, np.zeros(6)])
    inputs = replay_inputs(
        square_map(), t, gt, np.array([0.4 + 1e-7, 1.0]), np.array([[1, 1, 0], [2, 2, 0.0]]), [None] * 6
    )
    assert np.isnan(inputs.estimate[[0, 1, 3, 4]]).all()
    assert list(inputs.estimate[2]) == [1, 1, 0] and list(inputs.estimate[5]) == [2, 2, 0]
    with pytest.raises(VisualizationError, match="matches no frame"):
        replay_inputs(square_map(), t, gt, np.array([0.3]), np.zeros((1, 3)), [None] * 6)


def test_gif_has_one_frame_per_selected_frame(tmp_path: Path) -> None:
    n = 12
    t = np.arange(n) * 0.5
    gt = np.column_stack([1.0 + 0.2 * np.arange(n), np.full(n, 2.0), np.zeros(n)])
    texts = [None, None, "a red chair; a desk"] + [None] * (n - 3)
    inputs = replay_inputs(square_map(), t, gt, t[3:], gt[3:] + [0.1, 0.0, 0.0], texts)
    result = render_replay(inputs, tmp_path / "run.gif", fps=5, stride=2, width_px=480)
    assert list(result.frame_indices) == [0, 2, 4, 6, 8, 10, 11] and result.frames == 7
    with Image.open(result.path) as gif:
        assert gif.n_frames == result.frames == len(frame_selection(n, stride=2))
        assert gif.size[0] == 480 and gif.info["duration"] == 200
    assert not list(tmp_path.glob("*.partial*"))
    with pytest.raises(VisualizationError, match=".gif or .mp4"):
        render_replay(inputs, tmp_path / "run.avi")


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed (Debian: apt-get install ffmpeg)")
def test_mp4_through_ffmpeg(tmp_path: Path) -> None:
    t = np.arange(4) * 0.5
    gt = np.column_stack([1.0 + t, np.full(4, 2.0), np.zeros(4)])
    result = render_replay(replay_inputs(square_map(), t, gt, t, gt, [None] * 4), tmp_path / "run.mp4", width_px=320)
    assert result.frames == 4 and result.path.read_bytes()[4:8] == b"ftyp"


def test_replay_command_on_a_localized_run(localized_run, tmp_path: Path, capsys) -> None:
    from vlmgloc.data import Dataset

    n = len(Dataset.open(localized_run.dataset).sequence("test_00").load())
    out = tmp_path / "run.gif"
    assert (
        main(
            [
                "replay",
                str(localized_run.dataset),
                "--sequence",
                "test_00",
                "--est",
                str(localized_run.estimate),
                "--particles",
                str(localized_run.particles),
                "--out",
                str(out),
                "--stride",
                "5",
                "--width",
                "480",
            ]
        )
        == 0
    )
    with Image.open(out) as gif:
        assert gif.n_frames == len(frame_selection(n, stride=5))
    # without particles the scene texts come from the dataset and the config beside the estimate
    assert (
        main(
            [
                "replay",
                str(localized_run.dataset),
                "--sequence",
                "test_00",
                "--est",
                str(localized_run.estimate),
                "--out",
                str(tmp_path / "plain.gif"),
                "--max-frames",
                "3",
                "--width",
                "400",
            ]
        )
        == 0
    )
    with Image.open(tmp_path / "plain.gif") as gif:
        assert gif.n_frames == 3
    capsys.readouterr()
    assert (
        main(
            [
                "replay",
                str(localized_run.dataset),
                "--sequence",
                "test_00",
                "--est",
                str(localized_run.estimate),
                "--particles",
                str(localized_run.estimate),
                "--out",
                str(tmp_path / "x.gif"),
            ]
        )
        == 1
    )
    assert "not a particle recording" in capsys.readouterr().err
