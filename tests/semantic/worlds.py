"""Small hand-built worlds for the semantic tests: known objects, a camera, mapping frames that see them."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from vlmgloc.data import CameraModel, DatasetWriter, Frame
from vlmgloc.maps import OccupancyMap

CAMERA = CameraModel(hfov_deg=80.5, width=640, height=480, max_range_m=10.0)

# name: (x, y, perm, label variants); the two chairs are 1.2 m apart with near-identical labels,
# the desk sits 0.4 m from chair A, the poster is seen in only two frames.
OBJECTS: dict[str, tuple[float, float, str, list[str]]] = {
    "chair_a": (
        3.0,
        2.0,
        "QS",
        ["black mesh office chair", "black office chair with mesh back", "black mesh office chair with wheels"],
    ),
    "chair_b": (4.2, 2.0, "QS", ["black mesh office chair", "black office chair, mesh back"]),
    "desk": (3.3, 2.3, "QS", ["wooden desk with metal legs", "light wooden office desk"]),
    "cabinet": (6.0, 4.0, "S", ["yellow metal JUSTRITE flammables cabinet", "yellow flammables storage cabinet"]),
    "door": (1.0, 4.5, "S", ["light-brown wooden door with glass panel", "wooden door with a glass window"]),
}
POSTER = (7.0, 1.0, "S", "red safety poster on the wall")


def box_for(bearing: float, rng: np.random.Generator) -> list[float]:
    u = float(CAMERA.pixel_of_bearing(bearing)) + rng.normal(0.0, 3.0)
    centre = u / CAMERA.width * 1000.0
    return [300.0, centre - 40.0, 700.0, centre + 40.0]


def mapping_frames(rng: np.random.Generator, n: int = 24, depth_sigma: float = 0.05) -> list[Frame]:
    """Poses on a circle around the objects, each looking at the centre; two VLM passes per frame."""
    frames = []
    centre = np.array([4.0, 3.0])
    for i in range(n):
        angle = 2 * math.pi * i / n
        x, y = centre + 2.6 * np.array([math.cos(angle), math.sin(angle)])
        theta = math.atan2(centre[1] - y, centre[0] - x) + rng.normal(0, 0.2)
        passes = []
        for pass_number in range(2):
            objects = []
            for ox, oy, perm, variants in OBJECTS.values():
                d = math.hypot(ox - x, oy - y)
                b = math.atan2(oy - y, ox - x) - theta
                b = (b + math.pi) % (2 * math.pi) - math.pi
                if abs(b) > math.radians(38) or d > 9.0:
                    continue
                label = variants[(i + pass_number) % len(variants)]
                objects.append(
                    {
                        "box": box_for(b, rng),
                        "label": label,
                        "perm": perm,
                        "conf": 0.9,
                        "depth_m": d * math.cos(b) + rng.normal(0.0, depth_sigma),
                    }
                )  # z-depth
            if pass_number == 0 and i in (0, 1):  # the poster: two sightings only
                d = math.hypot(POSTER[0] - x, POSTER[1] - y)
                b = math.atan2(POSTER[1] - y, POSTER[0] - x) - theta
                objects.append(
                    {"box": box_for(b, rng), "label": POSTER[3], "perm": "S", "conf": 0.9, "depth_m": d * math.cos(b)}
                )
            objects.append(
                {"box": [0, 0, 100, 100], "label": "person walking", "perm": "D", "conf": 0.9, "depth_m": 2.0}
            )
            objects.append({"box": [0, 0, 100, 100], "label": "blurry thing", "perm": "S", "conf": 0.1, "depth_m": 2.0})
            passes.append({"objects": objects})
        frames.append(
            Frame(t=float(i), odom=(x, y, theta), gt=(x, y, theta), annotation=passes[0], extra_annotations=passes[1:])
        )
    return frames


def room_map() -> OccupancyMap:
    """A 9 m x 7 m room at 0.05 m with outer walls."""
    grid = np.zeros((140, 180), dtype=np.int8)
    grid[:2, :] = grid[-2:, :] = 100
    grid[:, :2] = grid[:, -2:] = 100
    return OccupancyMap.from_array(grid, 0.05)


def write_dataset(root: Path, rng: np.random.Generator) -> Path:
    writer = DatasetWriter(root, "room", "lab", CAMERA, room_map())
    writer.write_sequence("mapping", mapping_frames(rng), kind="mapping")
    writer.close()
    return root
