"""The live view: a :class:`~vlmgloc.steps.StepObserver` that publishes each step to Foxglove.

It starts the foxglove-sdk WebSocket server on localhost (open ``ws://127.0.0.1:8765`` in the
Foxglove app; a relay in front of it accepts both the SDK's ``foxglove.sdk.v1`` subprotocol and the
older ``foxglove.websocket.v1`` that earlier app releases offer, see ``viz.ws_subprotocol``), and/or records the same channels into an MCAP file. Everything is in the ``map``
frame. Channels (schemas from ``foxglove.messages``, protobuf-encoded by the SDK):

=========================  ==================  ==================================================
topic                      schema              what
=========================  ==================  ==================================================
``/map``                   ``Grid``            occupancy map (RGBA cells), at the start and every
                                               ``static_every`` steps so late viewers get it
``/landmarks``             ``SceneUpdate``     the semantic map's landmarks (sphere + label),
                                               sent with the map
``/particles``             ``PointCloud``      the particle cloud (fields x, y, z, theta, weight)
``/estimate``              ``PoseInFrame``     the estimate (absent while the filter has no mode)
``/estimate/covariance``   ``SceneUpdate``     2-sigma ellipse of the estimate's (x, y) covariance
``/tf``                    ``FrameTransform``  ``map`` -> ``base_link`` at the estimate
``/ground_truth``          ``PoseInFrame``     ground truth where known
``/scan``                  ``PointCloud``      the scan's end points in the map frame, placed at
                                               the estimate
``/camera/image``          ``CompressedImage`` the camera image, when the step has one
``/vlm``                   ``Log``             the scene text of each semantic update and the
                                               VLM latency where known
=========================  ==================  ==================================================

Message log times are the data times of the steps (nanoseconds), kept non-decreasing.
The foxglove SDK is imported when a publisher is made (the ``viz`` extra). The SDK logs one ERROR per
bad frame a client sends; :class:`SimilarMessagesFilter` keeps that to a few lines per kind every
10 s (with a count of what it held back), so a client sending garbage cannot flood the log.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from vlmgloc.errors import MissingDependencyError, VisualizationError
from vlmgloc.geometry import yaw_to_quaternion
from vlmgloc.maps import OccupancyMap
from vlmgloc.steps import StepRecord
from vlmgloc.viz.drawing import (
    PERMANENCE_COLORS,
    PERMANENCE_NAMES,
    covariance_ellipse,
    display_subset,
    occupancy_rgba,
    scan_in_map,
)
from vlmgloc.viz.partial import finish_partial, partial_path
from vlmgloc.viz.ws_subprotocol import SubprotocolRelay

__all__ = ["FoxglovePublisher", "TOPICS", "MAP_FRAME", "ROBOT_FRAME", "DEFAULT_PORT", "SimilarMessagesFilter"]

log = logging.getLogger(__name__)

MAP_FRAME = "map"
ROBOT_FRAME = "base_link"
DEFAULT_PORT = 8765
TOPICS = {
    "/map": "foxglove.Grid",
    "/landmarks": "foxglove.SceneUpdate",
    "/particles": "foxglove.PointCloud",
    "/estimate": "foxglove.PoseInFrame",
    "/estimate/covariance": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/ground_truth": "foxglove.PoseInFrame",
    "/scan": "foxglove.PointCloud",
    "/camera/image": "foxglove.CompressedImage",
    "/vlm": "foxglove.Log",
}
"""Every topic the publisher advertises, with its schema name."""

_IMAGE_FORMATS = {".jpg": "jpeg", ".jpeg": "jpeg", ".png": "png", ".webp": "webp"}


class _Channel(Protocol):
    """What the publisher uses of a ``foxglove.channels`` channel (each takes its own message type)."""

    def log(self, message: Any, *, log_time: int | None = None) -> None: ...


_SDK_CLIENT_LOGGERS = ("foxglove.websocket.connected_client", "foxglove.websocket.server")
"""The SDK's loggers of per-client events (a message that cannot be read, an unknown channel)."""


class SimilarMessagesFilter(logging.Filter):
    """Lets at most ``burst`` records of one kind through per ``window_s`` seconds (kind: the message with
    its numbers and addresses blanked); the next one let through says how many were held back."""

    def __init__(self, burst: int = 3, window_s: float = 10.0, clock: Any = time.monotonic):
        super().__init__()
        self.burst, self.window_s, self.clock = int(burst), float(window_s), clock
        self._kinds: dict[tuple[int, str], list[float]] = {}  # kind -> [window start, passed, held back]
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        kind = (record.levelno, re.sub(r"[0-9a-fA-F:.]*[0-9][0-9a-fA-F:.]*", "#", record.getMessage()))
        now = self.clock()
        with self._lock:
            state = self._kinds.setdefault(kind, [now, 0, 0])
            if now - state[0] >= self.window_s:
                held, state[:] = int(state[2]), [now, 0, 0]
            else:
                held = 0
            if state[1] >= self.burst:
                state[2] += 1
                return False
            state[1] += 1
            if len(self._kinds) > 1000:  # never grows without bound either
                self._kinds = {kind: state}
        if held:
            record.msg, record.args = f"{record.getMessage()} ({held} similar messages held back)", None
        return True


_sdk_filter = SimilarMessagesFilter()


def _limit_sdk_client_logs() -> None:
    for name in _SDK_CLIENT_LOGGERS:
        logger = logging.getLogger(name)
        if _sdk_filter not in logger.filters:
            logger.addFilter(_sdk_filter)


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise MissingDependencyError.for_extra("foxglove-sdk", "viz") from None
    return foxglove


def _hex_rgba(color: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    value = color.lstrip("#")
    return int(value[0:2], 16) / 255.0, int(value[2:4], 16) / 255.0, int(value[4:6], 16) / 255.0, alpha


class FoxglovePublisher:
    """Publishes :class:`StepRecord`s to a Foxglove WebSocket server and/or an MCAP file.

    Args:
        occupancy_map: the prior map (the ``/map`` grid).
        landmarks: the semantic map's landmarks (objects with ``id``, ``x``, ``y``, ``label``,
            ``perm``, ``n_observations``); empty for none.
        port: serve on this port (0: any free one), None: no server.
        host: the address to bind (localhost by default: the view is for this machine).
        record: also write every message into this MCAP file (written as ``OUT.partial``: :meth:`close`
            renames it into place, :meth:`abandon` or leaving a ``with`` block on an exception keeps an
            earlier ``OUT`` and puts what was recorded beside it, see :mod:`vlmgloc.viz.partial`).
        speed: pace steps to ``speed`` x data time (0: as fast as the filter runs). The view of a
            recorded run is only watchable paced; the recording is the same either way. A gap in the
            data longer than 5 s of wall time is not waited out in full.
        static_every: republish the map and landmarks every this many steps.
        max_particles: at most this many particles per cloud message (evenly thinned).
        name: the server name Foxglove shows.
    """

    def __init__(
        self,
        occupancy_map: OccupancyMap,
        landmarks: Sequence[Any] = (),
        *,
        port: int | None = DEFAULT_PORT,
        host: str = "127.0.0.1",
        record: str | Path | None = None,
        speed: float = 0.0,
        static_every: int = 50,
        max_particles: int = 5000,
        name: str = "vlmgloc",
    ):
        if port is None and record is None:
            raise VisualizationError("the Foxglove publisher needs a port to serve on or an MCAP file to record into")
        if not (math.isfinite(speed) and speed >= 0.0):
            raise VisualizationError(f"speed must be a finite number >= 0, got {speed}")
        fg = _foxglove()
        from foxglove import channels as ch

        self._fg = fg
        self.map = occupancy_map
        self.host = host
        self.landmarks = list(landmarks)
        self.speed = float(speed)
        self.static_every = max(int(static_every), 1)
        self.max_particles = int(max_particles)
        self.context = fg.Context()
        self.server = None
        self.relay: SubprotocolRelay | None = None  # in front of the server: also speaks foxglove.websocket.v1
        self._writer = None
        self.record_path = None if record is None else Path(record)
        self._partial_path: Path | None = None
        self.steps = 0
        self.closed = False
        if self.record_path is not None:
            self.record_path.parent.mkdir(parents=True, exist_ok=True)
            self._partial_path = partial_path(self.record_path)
            try:
                self._writer = fg.open_mcap(self._partial_path, allow_overwrite=True, context=self.context)
            except Exception as error:  # the SDK raises its own FoxgloveError
                raise VisualizationError(f"cannot write an MCAP file here: {error}", path=self.record_path) from None
        self.channels: dict[str, _Channel] = {
            "/map": ch.GridChannel("/map", context=self.context),
            "/landmarks": ch.SceneUpdateChannel("/landmarks", context=self.context),
            "/particles": ch.PointCloudChannel("/particles", context=self.context),
            "/estimate": ch.PoseInFrameChannel("/estimate", context=self.context),
            "/estimate/covariance": ch.SceneUpdateChannel("/estimate/covariance", context=self.context),
            "/tf": ch.FrameTransformChannel("/tf", context=self.context),
            "/ground_truth": ch.PoseInFrameChannel("/ground_truth", context=self.context),
            "/scan": ch.PointCloudChannel("/scan", context=self.context),
            "/camera/image": ch.CompressedImageChannel("/camera/image", context=self.context),
            "/vlm": ch.LogChannel("/vlm", context=self.context),
        }
        if port is not None:
            _limit_sdk_client_logs()
            try:
                self.server = fg.start_server(name=name, host="127.0.0.1", port=0, context=self.context)
                self.relay = SubprotocolRelay(int(self.server.port), host, int(port))
            except Exception as error:
                if self.server is not None:
                    self.server.stop()
                    self.server = None
                self._close_writer(complete=False)
                raise VisualizationError(f"cannot start the Foxglove server on {host}:{port}: {error}") from None
        self._map_bytes = occupancy_rgba(self.map).tobytes()
        self._landmark_message = self._landmark_scene()
        self._last_ns = 0
        self._pace: tuple[float, float] | None = None

    # ----------------------------------------------------------------- public
    @property
    def port(self) -> int | None:
        return None if self.relay is None else self.relay.port

    @property
    def url(self) -> str | None:
        """``ws://host:port`` of the server (what to open in Foxglove), None without one."""
        return None if self.server is None else f"ws://{self.host}:{self.port}"

    def on_step(self, record: StepRecord) -> None:
        """Publish one step (and the map + landmarks on the first and every ``static_every``-th)."""
        if self.closed:
            raise VisualizationError("the Foxglove publisher is closed")
        self._wait_for_data_time(record.t)
        ns = self._log_time(record.t)
        stamp = self._fg.messages.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)
        if self.steps % self.static_every == 0:
            self.channels["/map"].log(self._map_grid(stamp), log_time=ns)
            self.channels["/landmarks"].log(self._landmark_message, log_time=ns)
        if record.particles is not None and len(record.particles):
            self.channels["/particles"].log(self._particle_cloud(record, stamp), log_time=ns)
        if record.pose is not None:
            self.channels["/estimate"].log(self._pose_in_frame(record.pose, stamp), log_time=ns)
            self.channels["/tf"].log(self._transform(record.pose, stamp), log_time=ns)
            if record.scan_points is not None:
                self.channels["/scan"].log(self._scan_cloud(record, stamp), log_time=ns)
        self.channels["/estimate/covariance"].log(self._covariance_scene(record, stamp), log_time=ns)
        if record.gt is not None:
            self.channels["/ground_truth"].log(self._pose_in_frame(record.gt, stamp), log_time=ns)
        if record.image is not None:
            image = self._image(record, stamp)
            if image is not None:
                self.channels["/camera/image"].log(image, log_time=ns)
        if record.scene_text is not None:
            self.channels["/vlm"].log(self._vlm_log(record, stamp), log_time=ns)
        self.steps += 1

    def close(self) -> None:
        """Stop the server and finish the MCAP file of a run that ended well (renamed into place)."""
        self._finish(complete=True)

    def abandon(self) -> None:
        """Stop the server and finish the MCAP file of a run that failed or was interrupted: an earlier
        file at the record path is kept, the steps recorded go to ``STEM.interrupted.mcap`` beside it."""
        self._finish(complete=False)

    def __enter__(self) -> FoxglovePublisher:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        self._finish(complete=exc_type is None)

    def _finish(self, complete: bool) -> None:
        if self.closed:
            return
        self.closed = True
        if self.relay is not None:
            self.relay.close()
            self.relay = None
        if self.server is not None:
            self.server.stop()
            self.server = None
        self._close_writer(complete)

    # ----------------------------------------------------------------- time
    def _log_time(self, t: float) -> int:
        ns = max(int(round(float(t) * 1e9)), 0)
        self._last_ns = max(ns, self._last_ns)
        return self._last_ns

    def _wait_for_data_time(self, t: float) -> None:
        if self.speed <= 0.0:
            return
        now = time.monotonic()
        if self._pace is None:
            self._pace = (now, float(t))
            return
        wall0, t0 = self._pace
        delay = wall0 + (float(t) - t0) / self.speed - now
        if delay > 0:
            time.sleep(min(delay, 5.0))

    def _close_writer(self, complete: bool) -> None:
        if self._writer is None:
            return
        self._writer.close()
        self._writer = None
        assert self._partial_path is not None and self.record_path is not None
        finish_partial(self._partial_path, self.record_path, complete, self.steps, "MCAP recording")

    # ----------------------------------------------------------------- messages
    def _pose(self, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
        m = self._fg.messages
        q = yaw_to_quaternion(float(yaw))
        return m.Pose(
            position=m.Vector3(x=float(x), y=float(y), z=float(z)),
            orientation=m.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    def _map_grid(self, stamp: Any = None) -> Any:
        m = self._fg.messages
        ox, oy, yaw = self.map.origin
        u8 = m.PackedElementFieldNumericType.Uint8
        fields = [
            m.PackedElementField(name=c, offset=i, type=u8) for i, c in enumerate(("red", "green", "blue", "alpha"))
        ]
        return m.Grid(
            timestamp=stamp,
            frame_id=MAP_FRAME,
            pose=self._pose(ox, oy, yaw, z=-0.01),
            column_count=self.map.width,
            cell_size=m.Vector2(x=self.map.resolution, y=self.map.resolution),
            row_stride=4 * self.map.width,
            cell_stride=4,
            fields=fields,
            data=self._map_bytes,
        )

    def _landmark_scene(self) -> Any:
        m = self._fg.messages
        entities = []
        for lm in self.landmarks:
            perm = getattr(lm, "perm", None)
            r, g, b, a = _hex_rgba(PERMANENCE_COLORS.get(perm, PERMANENCE_COLORS[None]))
            color = m.Color(r=r, g=g, b=b, a=a)
            label = f"{lm.label} ({PERMANENCE_NAMES.get(perm, 'product')}, seen {lm.n_observations}x)"
            entities.append(
                m.SceneEntity(
                    frame_id=MAP_FRAME,
                    id=f"landmark-{lm.id}",
                    metadata=[
                        m.KeyValuePair(key="label", value=str(lm.label)),
                        m.KeyValuePair(key="permanence", value=str(perm)),
                        m.KeyValuePair(key="sightings", value=str(lm.n_observations)),
                    ],
                    spheres=[
                        m.SpherePrimitive(
                            pose=self._pose(lm.x, lm.y, 0.0, z=0.15), size=m.Vector3(x=0.3, y=0.3, z=0.3), color=color
                        )
                    ],
                    texts=[
                        m.TextPrimitive(
                            pose=self._pose(lm.x, lm.y, 0.0, z=0.45),
                            billboard=True,
                            font_size=12.0,
                            scale_invariant=True,
                            color=m.Color(r=0.1, g=0.1, b=0.1, a=1.0),
                            text=label,
                        )
                    ],
                )
            )
        deletions = [m.SceneEntityDeletion(type=m.SceneEntityDeletionType.All)]
        return m.SceneUpdate(deletions=deletions, entities=entities)

    def _cloud(self, stamp: Any, columns: Sequence[np.ndarray], names: Sequence[str]) -> Any:
        m = self._fg.messages
        f32 = m.PackedElementFieldNumericType.Float32
        data = np.ascontiguousarray(np.column_stack(columns), dtype="<f4")
        fields = [m.PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate(names)]
        return m.PointCloud(
            timestamp=stamp,
            frame_id=MAP_FRAME,
            pose=self._pose(0.0, 0.0, 0.0),
            point_stride=4 * len(names),
            fields=fields,
            data=data.tobytes(),
        )

    def _particle_cloud(self, record: StepRecord, stamp: Any) -> Any:
        poses = np.asarray(record.particles)
        pick = display_subset(len(poses), self.max_particles)
        poses = poses[pick]
        weights = (
            np.full(len(pick), 1.0 / max(len(pick), 1)) if record.weights is None else np.asarray(record.weights)[pick]
        )
        return self._cloud(
            stamp,
            [poses[:, 0], poses[:, 1], np.full(len(poses), 0.05), poses[:, 2], weights],
            ("x", "y", "z", "theta", "weight"),
        )

    def _scan_cloud(self, record: StepRecord, stamp: Any) -> Any:
        xy = scan_in_map(np.asarray(record.scan_points), np.asarray(record.pose))
        return self._cloud(stamp, [xy[:, 0], xy[:, 1], np.full(len(xy), 0.1)], ("x", "y", "z"))

    def _pose_in_frame(self, pose: np.ndarray, stamp: Any) -> Any:
        return self._fg.messages.PoseInFrame(
            timestamp=stamp, frame_id=MAP_FRAME, pose=self._pose(pose[0], pose[1], pose[2])
        )

    def _transform(self, pose: np.ndarray, stamp: Any) -> Any:
        m = self._fg.messages
        q = yaw_to_quaternion(float(pose[2]))
        return m.FrameTransform(
            timestamp=stamp,
            parent_frame_id=MAP_FRAME,
            child_frame_id=ROBOT_FRAME,
            translation=m.Vector3(x=float(pose[0]), y=float(pose[1]), z=0.0),
            rotation=m.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    def _covariance_scene(self, record: StepRecord, stamp: Any) -> Any:
        """The 2-sigma ellipse as a flat sphere; an empty update (clearing it) without an estimate."""
        m = self._fg.messages
        deletions = [m.SceneEntityDeletion(timestamp=stamp, type=m.SceneEntityDeletionType.All)]
        if record.pose is None or record.covariance is None:
            return m.SceneUpdate(deletions=deletions)
        major, minor, angle = covariance_ellipse(np.asarray(record.covariance)[:2, :2])
        sigma_theta = math.sqrt(max(float(np.asarray(record.covariance)[2, 2]), 0.0))
        ellipse = m.SpherePrimitive(
            pose=self._pose(record.pose[0], record.pose[1], angle, z=0.02),
            size=m.Vector3(x=max(major, 0.02), y=max(minor, 0.02), z=0.02),
            color=m.Color(r=0.96, g=0.43, b=0.26, a=0.45),
        )
        entity = m.SceneEntity(
            timestamp=stamp,
            frame_id=MAP_FRAME,
            id="estimate-covariance",
            spheres=[ellipse],
            metadata=[
                m.KeyValuePair(key="sigma_theta_deg", value=f"{math.degrees(sigma_theta):.1f}"),
                m.KeyValuePair(key="converged", value=str(record.converged).lower()),
            ],
        )
        return m.SceneUpdate(deletions=deletions, entities=[entity])

    def _image(self, record: StepRecord, stamp: Any) -> Any:
        image = record.image
        if image is None:
            return None
        fmt: str | None
        if isinstance(image, (bytes, bytearray)):
            data, fmt = bytes(image), record.image_format or "jpeg"
        else:
            path = Path(image)
            fmt = record.image_format or _IMAGE_FORMATS.get(path.suffix.lower())
            try:
                data = path.read_bytes()
            except OSError as error:
                log.warning("%s: camera image not published (%s)", path, error.strerror or error)
                return None
            if fmt is None:
                jpeg = _as_jpeg(data, path)
                if jpeg is None:
                    return None
                data, fmt = jpeg, "jpeg"
        return self._fg.messages.CompressedImage(timestamp=stamp, frame_id="camera", data=data, format=fmt)

    def _vlm_log(self, record: StepRecord, stamp: Any) -> Any:
        m = self._fg.messages
        latency = "latency unknown" if record.vlm_latency_s is None else f"latency {record.vlm_latency_s:.2f} s"
        text = record.scene_text or "(nothing visible)"
        return m.Log(
            timestamp=stamp, level=m.LogLevel.Info, name="vlm", message=f"t={record.t:.2f} s, {latency}: {text}"
        )


def _as_jpeg(data: bytes, path: Path) -> bytes | None:
    """An image in a format Foxglove cannot show, re-encoded as JPEG (None when unreadable)."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            out = io.BytesIO()
            image.convert("RGB").save(out, format="JPEG", quality=85)
            return out.getvalue()
    except (UnidentifiedImageError, OSError) as error:
        log.warning("%s: camera image not published (%s)", path, error)
        return None
