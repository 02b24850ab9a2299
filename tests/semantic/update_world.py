"""A hand-built room for the update-map tests: known objects, a camera, runs that see exactly what is there."""

from __future__ import annotations

import math

import numpy as np

from vlmgloc.config import Config, load_config
from vlmgloc.data import CameraModel, Frame
from vlmgloc.maps import OccupancyMap
from vlmgloc.perception.classes import lab_class_of
from vlmgloc.semantic.build import semantic_map_from_landmarks
from vlmgloc.semantic.detections import sightings_from_frames
from vlmgloc.semantic.encoder import load_encoder
from vlmgloc.semantic.landmarks import Landmark
from vlmgloc.semantic.semantic_map import SemanticMap
from vlmgloc.semantic.update import RunPoses

CAMERA = CameraModel(hfov_deg=80.5, width=640, height=480, max_range_m=10.0)

# name: (x, y, perm, label)
BEFORE: dict[str, tuple[float, float, str, str]] = {
    "cabinet": (1.0, 1.0, "S", "yellow flammables storage cabinet"),
    "door": (11.0, 9.0, "S", "light-brown wooden door with glass panel"),
    "printer": (11.0, 3.0, "S", "white laser printer on a stand"),
    "shelf": (1.0, 9.0, "S", "grey metal bookshelf with binders"),
    "sign": (6.0, 9.7, "S", "red fire extinguisher sign"),
    "chair": (4.0, 3.5, "QS", "black mesh office chair"),
    "box": (8.0, 3.5, "QS", "brown cardboard box"),
    "plant": (4.0, 7.0, "QS", "green potted plant"),
    "bin": (8.0, 7.0, "QS", "blue recycling bin"),
}


def room_map() -> OccupancyMap:
    """A 12 m x 10 m room at 0.05 m with outer walls."""
    grid = np.zeros((200, 240), dtype=np.int8)
    grid[:2, :] = grid[-2:, :] = 100
    grid[:, :2] = grid[:, -2:] = 100
    return OccupancyMap.from_array(grid, 0.05)


def config() -> Config:
    cfg = load_config("lab")
    cfg.encoder.model = "hashing"
    return cfg


def landmarks_of(objects: dict[str, tuple[float, float, str, str]]) -> list[Landmark]:
    return [
        Landmark(id=i, x=x, y=y, label=label, perm=perm, cls=lab_class_of(label), n_observations=10, variants=[label])
        for i, (x, y, perm, label) in enumerate(objects.values())
    ]


def semantic_map_of(objects: dict[str, tuple[float, float, str, str]], cfg: Config | None = None) -> SemanticMap:
    cfg = cfg or config()
    return semantic_map_from_landmarks(
        room_map(), landmarks_of(objects), cfg, load_encoder(cfg.encoder), "lab", progress=False, camera=CAMERA
    )


def loop_poses(n: int = 96) -> np.ndarray:
    """Poses on a circle around the room's centre, looking outward, inward and along the path in turn."""
    poses = []
    for i in range(n):
        angle = 2 * math.pi * i / n
        x, y = 6.0 + 3.0 * math.cos(angle), 5.0 + 2.5 * math.sin(angle)
        theta = angle + (0.0, math.pi, math.pi / 2)[i % 3]
        poses.append((x, y, (theta + math.pi) % (2 * math.pi) - math.pi))
    return np.array(poses)


def frames_seeing(
    objects: dict[str, tuple[float, float, str, str]],
    poses: np.ndarray,
    rng: np.random.Generator,
    listing: dict[str, float] | None = None,
) -> list[Frame]:
    """One frame per true pose, its annotation listing the objects in the camera cone (no gt): every
    one, or each with its ``listing`` probability (a VLM names a few of a dense shelf's products)."""
    frames = []
    for i, (x, y, theta) in enumerate(poses):
        found = []
        for name, (ox, oy, perm, label) in objects.items():
            d = math.hypot(ox - x, oy - y)
            b = (math.atan2(oy - y, ox - x) - theta + math.pi) % (2 * math.pi) - math.pi
            if abs(b) > math.radians(38) or d > 9.0:
                continue
            if listing is not None and rng.random() >= listing.get(name, 1.0):
                continue
            u = float(CAMERA.pixel_of_bearing(b)) / CAMERA.width * 1000.0
            found.append(
                {
                    "box": [300.0, u - 30.0, 700.0, u + 30.0],
                    "label": label,
                    "perm": perm,
                    "conf": 0.9,
                    "depth_m": d * math.cos(b) + float(rng.normal(0.0, 0.03)),
                }
            )
        odom = (float(x), float(y), float(theta))
        frames.append(Frame(t=float(i), odom=odom, annotation={"objects": found}))
    return frames


def run_of(
    name: str,
    objects: dict[str, tuple[float, float, str, str]],
    rng: np.random.Generator,
    shift: tuple[float, float] = (0.0, 0.0),
    confident: bool = True,
    sigma_m: float = math.nan,
    listing: dict[str, float] | None = None,
    pose_noise: tuple[float, float] = (0.0, 0.0),
) -> RunPoses:
    """A run through ``objects`` whose localizer claims the true poses moved by ``shift`` (a wrong mode),
    with Gaussian ``pose_noise`` (metres, radians) of a correct localization, its VLM naming each object
    in view with its ``listing`` probability (:func:`frames_seeing`)."""
    poses = loop_poses()
    frames = frames_seeing(objects, poses, rng, listing)
    claimed = poses + np.array([shift[0], shift[1], 0.0])
    claimed += rng.normal(0.0, 1.0, claimed.shape) * np.array([pose_noise[0], pose_noise[0], pose_noise[1]])
    n = len(frames)
    sightings = sightings_from_frames(frames, CAMERA, "lab", config().perception)
    return RunPoses(name, sightings, claimed, np.full(n, confident), np.full(n, sigma_m))
