"""A small, non-symmetric hand-built world for filter tests: walls, boxes, named landmarks,
a real SemanticMap over it (HashingEncoder embeddings), and a simulated drive with scans."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vlmgloc.filter.range_model import PreparedScan
from vlmgloc.filter.types import SemanticObservation
from vlmgloc.geometry import se2_compose, se2_relative, wrap_angle
from vlmgloc.maps import OccupancyMap
from vlmgloc.semantic.encoder import HashingEncoder
from vlmgloc.semantic.pose_grid import PoseGrid
from vlmgloc.semantic.semantic_map import SemanticMap

RESOLUTION = 0.05
SIZE_M = (16.0, 10.0)
FOV = np.radians(80.0)
SEEN_RANGE_M = 6.0
CLASSES = ["cabinet", "chair", "desk", "door", "monitor", "sign"]

# (x, y, description, class): the descriptions share few words, so each place reads differently.
LANDMARKS = [
    (0.4, 1.0, "yellow flammables storage cabinet", "cabinet"),
    (0.4, 8.5, "green emergency exit door", "door"),
    (4.0, 3.4, "grey office chair with armrests", "chair"),
    (6.2, 9.6, "whiteboard covered in equations", "sign"),
    (8.6, 6.5, "wooden standing desk", "desk"),
    (10.4, 2.0, "dual curved monitors", "monitor"),
    (13.0, 3.0, "blue recycling bins", "cabinet"),
    (15.6, 5.0, "glass double doors to lobby", "door"),
    (15.6, 9.0, "poster of a mountain landscape", "sign"),
    (12.0, 9.6, "red fire extinguisher box", "cabinet"),
    (2.5, 6.0, "black leather sofa", "chair"),
    (7.0, 0.4, "robot charging dock", "desk"),
]


def build_map() -> OccupancyMap:
    w, h = int(SIZE_M[0] / RESOLUTION), int(SIZE_M[1] / RESOLUTION)
    grid = np.zeros((h, w), dtype=np.int8)

    def block(x0, y0, x1, y1):
        grid[int(y0 / RESOLUTION) : int(y1 / RESOLUTION), int(x0 / RESOLUTION) : int(x1 / RESOLUTION)] = 100

    block(0, 0, SIZE_M[0], 0.2)
    block(0, SIZE_M[1] - 0.2, SIZE_M[0], SIZE_M[1])
    block(0, 0, 0.2, SIZE_M[1])
    block(SIZE_M[0] - 0.2, 0, SIZE_M[0], SIZE_M[1])
    block(3.0, 2.0, 5.0, 3.0)  # box
    block(9.0, 5.0, 10.0, 8.0)  # pillar block
    block(6.0, 4.0, 6.3, 7.5)  # wall stub
    block(12.0, 1.5, 14.0, 2.5)  # low shelf
    block(1.5, 7.0, 3.5, 7.3)  # partition
    return OccupancyMap.from_array(grid, RESOLUTION)


def visible_landmarks(occupancy_map: OccupancyMap, poses: np.ndarray) -> np.ndarray:
    """(P, L) bool: landmark inside the FOV, within range, with a clear line of sight."""
    lm = np.array([[x, y] for x, y, _, _ in LANDMARKS])
    d = lm[None, :, :] - poses[:, None, :2]
    dist = np.hypot(d[..., 0], d[..., 1])
    bearing = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - poses[:, 2:3])
    in_view = (np.abs(bearing) <= FOV / 2) & (dist <= SEEN_RANGE_M)
    ranges = occupancy_map.raycast(poses, bearing, SEEN_RANGE_M)
    return in_view & (ranges >= dist - 0.35)


def scene_texts(occupancy_map: OccupancyMap, poses: np.ndarray) -> list[str]:
    seen = visible_landmarks(occupancy_map, poses)
    return ["; ".join(sorted(LANDMARKS[j][2] for j in np.flatnonzero(row))) for row in seen]


def class_vectors(occupancy_map: OccupancyMap, poses: np.ndarray) -> np.ndarray:
    """(P, C, 3) count, mean distance, mean relative bearing per class."""
    seen = visible_landmarks(occupancy_map, poses)
    lm = np.array([[x, y] for x, y, _, _ in LANDMARKS])
    cls = np.array([CLASSES.index(c) for *_, c in LANDMARKS])
    out = np.zeros((len(poses), len(CLASSES), 3))
    d = lm[None, :, :] - poses[:, None, :2]
    dist = np.hypot(d[..., 0], d[..., 1])
    bearing = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - poses[:, 2:3])
    for c in range(len(CLASSES)):
        mask = seen & (cls[None, :] == c)
        count = mask.sum(axis=1)
        out[:, c, 0] = count
        safe = np.maximum(count, 1)
        out[:, c, 1] = np.where(count > 0, (dist * mask).sum(axis=1) / safe, 0.0)
        out[:, c, 2] = np.where(count > 0, (bearing * mask).sum(axis=1) / safe, 0.0)
    return out


def build_semantic_map(occupancy_map: OccupancyMap, encoder: HashingEncoder, heading_bins: int = 8) -> SemanticMap:
    grid = PoseGrid.over_free_space(occupancy_map, 0.5, heading_bins, clearance_m=0.2)
    poses = grid.poses()
    texts = scene_texts(occupancy_map, poses)
    strings = sorted(set(texts) | {""})
    index = {s: i for i, s in enumerate(strings)}
    return SemanticMap(
        grid=grid,
        string_index=np.array([index[t] for t in texts]),
        strings=strings,
        string_embeddings=encoder.encode(strings),
        class_names=list(CLASSES),
        class_vectors=class_vectors(occupancy_map, poses),
        map_hash=occupancy_map.content_hash,
    )


@dataclass
class Drive:
    gt: np.ndarray  # (T, 3)
    odom: np.ndarray  # (T, 3)
    scans: list[PreparedScan]
    observations: list[SemanticObservation | None]


WAYPOINTS = [
    (1.5, 1.2),
    (7.5, 1.2),
    (11.0, 3.5),
    (14.5, 4.0),
    (14.5, 8.5),
    (10.8, 8.8),
    (7.5, 8.5),
    (7.5, 3.5),
    (4.5, 4.5),
    (1.2, 5.0),
    (1.2, 1.5),
]


def waypoint_poses(waypoints=WAYPOINTS, step_m: float = 0.15) -> np.ndarray:
    poses = []
    for (x0, y0), (x1, y1) in zip(waypoints[:-1], waypoints[1:]):
        heading = np.arctan2(y1 - y0, x1 - x0)
        n = max(int(np.hypot(x1 - x0, y1 - y0) / step_m), 1)
        for k in range(n):
            f = k / n
            poses.append((x0 + f * (x1 - x0), y0 + f * (y1 - y0), heading))
    return np.array(poses)


def simulate_drive(
    occupancy_map: OccupancyMap,
    encoder: HashingEncoder,
    rng: np.random.Generator,
    gt: np.ndarray | None = None,
    semantic_interval: int = 5,
    n_beams: int = 180,
    max_beams: int = 60,
    range_max: float = 8.0,
    kidnap_at: int | None = None,
) -> Drive:
    """Drive along ``gt`` (default: the waypoint loop). At ``kidnap_at`` the robot is carried to
    ``gt[kidnap_at]`` while the odometry reports no motion."""
    gt = waypoint_poses() if gt is None else gt
    odom = [np.array([0.0, 0.0, 0.0])]
    for i, (a, b) in enumerate(zip(gt[:-1], gt[1:]), start=1):
        rel = np.zeros(3) if i == kidnap_at else se2_relative(a, b)
        noisy = rel + rng.normal(0.0, [0.01, 0.005, 0.005])
        odom.append(se2_compose(odom[-1], noisy))
    angles = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
    ranges = occupancy_map.raycast(gt, angles, range_max) + rng.normal(0.0, 0.02, (len(gt), n_beams))
    ranges[ranges >= range_max - 1e-6] = np.nan
    scans = [PreparedScan.from_arrays(r, angles, range_max, max_beams=max_beams) for r in ranges]
    texts = scene_texts(occupancy_map, gt)
    vectors = class_vectors(occupancy_map, gt)
    embeddings = encoder.encode(texts)
    observations: list[SemanticObservation | None] = [
        SemanticObservation(embeddings[i], vectors[i], texts[i], float(i)) if i % semantic_interval == 0 else None
        for i in range(len(gt))
    ]
    return Drive(gt, np.array(odom), scans, observations)


def drive_setting(seed: int) -> tuple[OccupancyMap, HashingEncoder, SemanticMap, Drive]:
    """The map, the encoder, the semantic map built with it, and a drive along the waypoint loop (noise from `seed`)."""
    occupancy = build_map()
    encoder = HashingEncoder()
    smap = build_semantic_map(occupancy, encoder)
    return occupancy, encoder, smap, simulate_drive(occupancy, encoder, np.random.default_rng(seed))


def run(localizer, drive: Drive, start: int = 0, stop: int | None = None):
    """Step through a drive; returns the estimates."""
    out = []
    for i in range(start, len(drive.gt) if stop is None else stop):
        out.append(localizer.step(drive.odom[i], drive.scans[i], drive.observations[i]))
    return out


def error(estimate, truth) -> tuple[float, float]:
    if estimate.pose is None:
        return np.inf, np.inf
    return float(np.hypot(*(estimate.pose[:2] - truth[:2]))), float(abs(wrap_angle(estimate.pose[2] - truth[2])))
