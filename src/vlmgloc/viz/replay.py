"""Animated replay of a run: the map, the particle cloud per frame, estimate vs ground truth and the
scene text of the last semantic update (the paper's Figure 5 in motion), as a GIF or MP4.

:func:`replay_inputs` lines up an estimate trajectory (TUM), a particle recording and a dataset
sequence by frame time; :func:`render_replay` draws it with matplotlib (the map drawn once, the
moving parts updated per frame) and writes a GIF (Pillow) or an MP4 (ffmpeg on PATH).
"""

from __future__ import annotations

import logging
import math
import shutil
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import MissingDependencyError, VisualizationError
from vlmgloc.maps import OccupancyMap
from vlmgloc.viz.particle_run import ParticleRun

__all__ = [
    "ReplayInputs",
    "ReplayResult",
    "replay_inputs",
    "frame_selection",
    "last_scene_texts",
    "render_replay",
    "REPLAY_SUFFIXES",
]

log = logging.getLogger(__name__)

REPLAY_SUFFIXES = (".gif", ".mp4")
_GT = "#1a9850"
_EST = "#f46d43"
_PARTICLES = "#3a6ea5"


@dataclass
class ReplayInputs:
    """Everything a replay draws, one row per frame (N frames).

    Attributes:
        occupancy_map: the map.
        t: (N,) frame times.
        estimate: (N, 3) estimate, NaN rows where there was none.
        gt: (N, 3) ground truth, NaN rows where unknown.
        scene_texts: N entries: the scene text of the semantic update *at* that frame, None elsewhere.
        particles: the particle recording (same N frames), or None.
        title: shown above the map.
    """

    occupancy_map: OccupancyMap
    t: NDArray[np.float64]
    estimate: NDArray[np.float64]
    gt: NDArray[np.float64]
    scene_texts: list[str | None]
    particles: ParticleRun | None = None
    title: str = ""


@dataclass(frozen=True)
class ReplayResult:
    path: Path
    frames: int
    frame_indices: NDArray[np.int64]


def _match_times(reference: NDArray[np.float64], times: NDArray[np.float64], tolerance: float) -> NDArray[np.int64]:
    """For each of ``times`` the index of the nearest ``reference`` time, -1 when further than ``tolerance``."""
    order = np.argsort(reference)
    ref = reference[order]
    pos = np.clip(np.searchsorted(ref, times), 1, max(len(ref) - 1, 1))
    left, right = ref[np.maximum(pos - 1, 0)], ref[np.minimum(pos, len(ref) - 1)]
    pick = np.where(np.abs(times - left) <= np.abs(times - right), pos - 1, pos)
    pick = np.clip(pick, 0, len(ref) - 1)
    return np.where(np.abs(ref[pick] - times) <= tolerance, order[pick], -1)


def replay_inputs(
    occupancy_map: OccupancyMap,
    frame_t: NDArray[np.float64],
    frame_gt: NDArray[np.float64],
    est_t: NDArray[np.float64],
    est_poses: NDArray[np.float64],
    scene_texts: Sequence[str | None],
    particles: ParticleRun | None = None,
    title: str = "",
    est_source: str | Path = "",
) -> ReplayInputs:
    """Line up an estimate trajectory with the frames of a sequence by time.

    Estimate rows are matched to the nearest frame within a quarter of the median frame period
    (TUM files keep 9 decimals); an estimate at no frame time is refused, since it belongs to another
    run. A particle recording must cover exactly the sequence's frames (its scene texts then win:
    they are what the filter was given).
    """
    frame_t = np.asarray(frame_t, dtype=np.float64)
    n = len(frame_t)
    if n == 0:
        raise VisualizationError("the sequence has no frames to replay")
    period = float(np.median(np.diff(frame_t))) if n > 1 else 1.0
    tolerance = max(0.25 * period, 1e-6)
    estimate = np.full((n, 3), np.nan)
    if len(est_t):
        at = _match_times(frame_t, np.asarray(est_t, dtype=np.float64), tolerance)
        if np.any(at < 0):
            bad = float(np.asarray(est_t)[np.flatnonzero(at < 0)[0]])
            raise VisualizationError(
                f"estimate at t = {bad:.3f} s matches no frame of the sequence: is it the "
                "estimate of another sequence?",
                path=est_source or None,
            )
        estimate[at] = np.asarray(est_poses, dtype=np.float64)
    texts = list(scene_texts)
    if particles is not None:
        if len(particles) != n or not np.allclose(particles.t, frame_t, atol=tolerance):
            raise VisualizationError(
                f"the particle recording has {len(particles)} frames that do not line up with "
                f"the sequence's {n}: record it on the same sequence"
            )
        texts = list(particles.scene_text)
    if len(texts) != n:
        raise VisualizationError(f"{len(texts)} scene texts for {n} frames")
    return ReplayInputs(
        occupancy_map, frame_t, estimate, np.asarray(frame_gt, dtype=np.float64).reshape(n, 3), texts, particles, title
    )


def frame_selection(
    n: int, stride: int = 1, max_frames: int | None = None, start: int = 0, stop: int | None = None
) -> NDArray[np.int64]:
    """The frame indices a replay draws: every ``stride``-th of ``[start, stop)``, evenly thinned to
    ``max_frames``; the last frame of the range is always included."""
    if stride < 1:
        raise VisualizationError(f"stride must be >= 1, got {stride}")
    stop = n if stop is None else min(int(stop), n)
    start = max(int(start), 0)
    if start >= stop:
        raise VisualizationError(f"no frames to draw between frame {start} and {stop} (the sequence has {n})")
    idx = np.arange(start, stop, stride, dtype=np.int64)
    if idx[-1] != stop - 1:
        idx = np.append(idx, stop - 1)
    if max_frames is not None:
        if max_frames < 1:
            raise VisualizationError(f"max_frames must be >= 1, got {max_frames}")
        if len(idx) > max_frames:
            idx = idx[np.unique(np.linspace(0, len(idx) - 1, max_frames).round().astype(np.int64))]
    return idx


def last_scene_texts(texts: Sequence[str | None]) -> list[tuple[int, str] | None]:
    """Per frame, (frame index, text) of the latest semantic update at or before it (None before the first)."""
    out: list[tuple[int, str] | None] = []
    last: tuple[int, str] | None = None
    for i, text in enumerate(texts):
        if text is not None:
            last = (i, text)
        out.append(last)
    return out


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise MissingDependencyError.for_extra("matplotlib", "viz") from None
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _draw_map(ax: Any, occupancy_map: OccupancyMap) -> None:
    from vlmgloc.viz.drawing import occupancy_rgba

    ox, oy, _ = occupancy_map.origin
    w, h = occupancy_map.size_m
    ax.imshow(occupancy_rgba(occupancy_map), origin="lower", extent=(ox, ox + w, oy, oy + h), interpolation="nearest")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _wrap(text: str, width: int, lines: int) -> str:
    wrapped = textwrap.wrap(text or "(nothing visible)", width=width)
    return "\n".join(wrapped[:lines] + (["..."] if len(wrapped) > lines else []))


class _Frames:
    """Writes RGB frames to a GIF (Pillow, after the last one) or an MP4 (ffmpeg, streamed)."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]):
        self.path, self.fps, self.size = path, fps, size
        self.images: list[Any] = []
        self._ffmpeg = None
        if path.suffix.lower() == ".mp4":
            import subprocess

            exe = shutil.which("ffmpeg")
            if exe is None:
                raise MissingDependencyError(
                    "writing .mp4 needs ffmpeg on PATH (Debian: apt-get install ffmpeg); or write a .gif"
                )
            w, h = size
            self._tmp = path.with_name(path.stem + ".partial.mp4")
            self._ffmpeg = subprocess.Popen(
                [
                    exe,
                    "-y",
                    "-loglevel",
                    "error",
                    "-f",
                    "rawvideo",
                    "-pix_fmt",
                    "rgb24",
                    "-s",
                    f"{w}x{h}",
                    "-r",
                    f"{fps}",
                    "-i",
                    "-",
                    "-vf",
                    "pad=ceil(iw/2)*2:ceil(ih/2)*2",
                    "-pix_fmt",
                    "yuv420p",
                    "-c:v",
                    "libx264",
                    str(self._tmp),
                ],
                stdin=subprocess.PIPE,
            )

    def add(self, rgb: NDArray[np.uint8]) -> None:
        if self._ffmpeg is not None:
            assert self._ffmpeg.stdin is not None
            self._ffmpeg.stdin.write(np.ascontiguousarray(rgb).tobytes())
            return
        from PIL import Image

        self.images.append(Image.fromarray(rgb).quantize(colors=128, method=Image.Quantize.FASTOCTREE))

    def finish(self) -> None:
        if self._ffmpeg is not None:
            assert self._ffmpeg.stdin is not None
            self._ffmpeg.stdin.close()
            if self._ffmpeg.wait() != 0:
                self._tmp.unlink(missing_ok=True)
                raise VisualizationError("ffmpeg failed to write the video", path=self.path)
            self._tmp.replace(self.path)
            return
        tmp = self.path.with_name(self.path.stem + ".partial.gif")
        duration = max(int(round(1000.0 / self.fps)), 20)
        self.images[0].save(
            tmp, save_all=True, append_images=self.images[1:], duration=duration, loop=0, optimize=False, disposal=1
        )
        tmp.replace(self.path)

    def abort(self) -> None:
        if self._ffmpeg is not None:
            self._ffmpeg.kill()
            self._ffmpeg.wait()
            self._tmp.unlink(missing_ok=True)


def render_replay(
    inputs: ReplayInputs,
    out: str | Path,
    fps: float = 10.0,
    stride: int = 1,
    max_frames: int | None = None,
    start: int = 0,
    stop: int | None = None,
    width_px: int = 960,
) -> ReplayResult:
    """Draw the replay into ``out`` (``.gif`` or ``.mp4``); one animation frame per selected frame.

    Each frame shows the particles of that frame (when recorded), the ground truth and the estimate so
    far (trails) with the current poses as arrows, and on the right the time, the filter state and the
    scene text of the last semantic update.
    """
    out = Path(out)
    if out.suffix.lower() not in REPLAY_SUFFIXES:
        raise VisualizationError(f"replay output must end in {' or '.join(REPLAY_SUFFIXES)}", path=out)
    if not (math.isfinite(fps) and fps > 0):
        raise VisualizationError(f"fps must be a positive number, got {fps}")
    n = len(inputs.t)
    indices = frame_selection(n, stride, max_frames, start, stop)
    plt = _pyplot()
    from matplotlib.transforms import offset_copy

    occupancy_map = inputs.occupancy_map
    w, h = occupancy_map.size_m
    fig_w_in = 9.0  # drawn at a fixed size in inches, scaled to width_px by the dpi: same look at any width
    # at least 5 in tall so the text panel fits; a wide map is letterboxed in its (equal-aspect) axes
    map_h_in = float(np.clip(0.58 * fig_w_in * h / max(w, 1e-9), 4.2, 9.0))
    fig = plt.figure(figsize=(fig_w_in, map_h_in / 0.84), dpi=width_px / fig_w_in)
    ax = fig.add_axes((0.06, 0.09, 0.58, 0.84))
    text_ax = fig.add_axes((0.66, 0.02, 0.33, 0.96))
    text_ax.axis("off")
    _draw_map(ax, occupancy_map)
    if inputs.title:
        ax.set_title(inputs.title, fontsize=11)
    ax.tick_params(labelsize=9)
    ax.xaxis.label.set_size(9)
    ax.yaxis.label.set_size(9)
    arrow = 0.06 * max(w, h)
    cloud = ax.scatter([], [], s=3, c=_PARTICLES, alpha=0.35, linewidths=0, label="particles")
    (gt_line,) = ax.plot([], [], color=_GT, lw=2.0, label="ground truth")
    (est_line,) = ax.plot([], [], color=_EST, lw=1.6, label="estimate")
    gt_arrow = ax.quiver(
        [0.0], [0.0], [1.0], [0.0], color=_GT, angles="xy", scale_units="xy", scale=1.0 / arrow, width=0.008, zorder=4
    )
    est_arrow = ax.quiver(
        [0.0], [0.0], [1.0], [0.0], color=_EST, angles="xy", scale_units="xy", scale=1.0 / arrow, width=0.008, zorder=5
    )
    ax.legend(loc="upper right", fontsize=8, markerscale=3)
    status = text_ax.text(
        0.0, 1.0, "", va="top", ha="left", family="monospace", fontsize=10, transform=text_ax.transAxes
    )
    description = text_ax.text(
        0.0,
        1.0,
        "",
        va="top",
        ha="left",
        family="monospace",
        fontsize=9,
        transform=offset_copy(text_ax.transAxes, fig, y=-52, units="points"),
    )
    last_text = last_scene_texts(inputs.scene_texts)
    error = np.hypot(*(inputs.estimate[:, :2] - inputs.gt[:, :2]).T)
    moving = [cloud, gt_line, est_line, gt_arrow, est_arrow]
    for artist in moving + [status]:
        artist.set_animated(True)
    # Static parts (map, axes, legend, the current description) are rendered only when they change;
    # the moving parts are blitted onto that background every frame (text rendering is the slow part).
    shown: tuple[int, str] | None | str = "unset"
    background = None
    fig.canvas.draw()
    width, height = fig.canvas.get_width_height()
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = _Frames(out, fps, (width, height))
    try:
        for i in indices:
            if inputs.particles is not None:
                poses, _ = inputs.particles.frame(int(i))
                cloud.set_offsets(poses[:, :2] if len(poses) else np.zeros((0, 2)))
            gt_line.set_data(inputs.gt[: i + 1, 0], inputs.gt[: i + 1, 1])
            est_line.set_data(inputs.estimate[: i + 1, 0], inputs.estimate[: i + 1, 1])
            _set_arrow(gt_arrow, inputs.gt[i])
            _set_arrow(est_arrow, inputs.estimate[i])
            status.set_text(_status_text(inputs, int(i), error[i]))
            if last_text[i] != shown or background is None:
                shown = last_text[i]
                description.set_text(_description_text(inputs, last_text[i]))
                fig.canvas.draw()
                background = fig.canvas.copy_from_bbox(fig.bbox)
            fig.canvas.restore_region(background)
            for artist in moving:
                if artist.get_visible():
                    ax.draw_artist(artist)
            text_ax.draw_artist(status)
            rgba = np.asarray(fig.canvas.buffer_rgba())
            writer.add(rgba[..., :3].copy())
        writer.finish()
    except BaseException:
        writer.abort()
        raise
    finally:
        plt.close(fig)
    return ReplayResult(out, len(indices), indices)


def _set_arrow(quiver: Any, pose: NDArray[np.float64]) -> None:
    visible = bool(np.all(np.isfinite(pose)))
    quiver.set_visible(visible)
    if visible:
        quiver.set_offsets(np.array([[pose[0], pose[1]]]))
        quiver.set_UVC(np.array([math.cos(pose[2])]), np.array([math.sin(pose[2])]))


def _status_text(inputs: ReplayInputs, i: int, error_m: float) -> str:
    lines = [f"t = {inputs.t[i] - inputs.t[0]:6.1f} s   frame {i + 1}/{len(inputs.t)}"]
    if inputs.particles is not None:
        lines.append(f"particles shown: {int(inputs.particles.offsets[i + 1] - inputs.particles.offsets[i])}")
    if np.all(np.isfinite(inputs.estimate[i])):
        lines.append(f"estimate error: {error_m:.2f} m" if math.isfinite(error_m) else "estimate: yes")
    else:
        lines.append("estimate: none yet")
    return "\n".join(lines)


def _description_text(inputs: ReplayInputs, last: tuple[int, str] | None) -> str:
    if last is None:
        return "no semantic update yet"
    j, text = last
    return f"last VLM description (t = {inputs.t[j] - inputs.t[0]:.1f} s):\n" + _wrap(text, 36, 24)
