"""A six-frame walk dataset (images, depth, one broken line) for the annotate tests, and a Gemini client for
loopback servers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from vlmgloc.data import CameraModel, DatasetWriter, Frame
from vlmgloc.maps import OccupancyMap
from vlmgloc.perception.cache import VlmCache
from vlmgloc.perception.vlm.client import VlmClient
from vlmgloc.perception.vlm.gemini import GeminiBackend
from vlmgloc.perception.vlm.retry import Retrier, RetryPolicy

CAMERA = CameraModel(hfov_deg=60.0, width=80, height=40)


LAB_ANSWER = json.dumps(
    [
        {"box": [0, 0, 500, 500], "label": "yellow flammables cabinet", "perm": "S", "conf": 0.9},
        {"box": [500, 500, 1000, 1000], "label": "black mesh office chair", "perm": "QS", "conf": 0.8},
    ]
)


SHELF_BOXES = [[100, 50, 900, 300], [100, 350, 900, 600], [100, 650, 900, 950]]


N_FRAMES = 6


def depth_mm(i: int) -> np.ndarray:
    """Left half 1000 + 100 i mm, right half 3000 mm, a strip of invalid zeros."""
    depth = np.full((40, 80), 3000, dtype=np.uint16)
    depth[:, :40] = 1000 + 100 * i
    depth[:5, :] = 0
    return depth


def make_dataset(root: Path, domain: str = "lab", stored: bool = False) -> Path:
    grid = np.zeros((20, 20), dtype=np.int8)
    writer = DatasetWriter(root, "tiny", domain, CAMERA, OccupancyMap.from_array(grid, 0.1))
    folder = root / "sequences" / "walk"
    (folder / "images").mkdir(parents=True)
    (folder / "depth").mkdir()
    frames = []
    for i in range(N_FRAMES):
        image = Image.new("RGB", (80, 40), (30 * i, 200 - 20 * i, 90))
        image.save(folder / "images" / f"{i:04d}.png")
        Image.fromarray(depth_mm(i)).save(folder / "depth" / f"{i:04d}.png")
        annotation = None
        if stored:
            annotation = (
                {
                    "objects": [
                        {"box": [0, 0, 500, 500], "label": f"poster {i}", "perm": "S", "conf": 0.7, "depth_m": 9.0}
                    ]
                }
                if domain == "lab"
                else {
                    "products": [
                        {
                            "id": "C0",
                            "product_name": f"tea {i}",
                            "brand": None,
                            "category": "Tea",
                            "is_blurry": False,
                            "box": SHELF_BOXES[0],
                            "depth_m": None,
                        }
                    ],
                    "suitable_for_localization": True,
                }
            )
        frames.append(
            Frame(
                t=float(i),
                odom=(0.1 * i, 0.0, 0.0),
                image=f"images/{i:04d}.png",
                depth=f"depth/{i:04d}.png",
                annotation=annotation,
            )
        )
    writer.write_sequence("walk", frames, kind="mapping")
    writer.close()
    with (folder / "frames.jsonl").open("a") as handle:
        handle.write("{this line is broken\n")
    return root


def read_lines(root: Path) -> list[str]:
    return (root / "sequences" / "walk" / "frames.jsonl").read_text().splitlines()


def frames_of(root: Path) -> list[dict]:
    return [json.loads(line) for line in read_lines(root)[:N_FRAMES]]


def client_for(url: str, cache_path: Path, attempts: int = 3) -> VlmClient:
    return VlmClient(
        GeminiBackend(base_url=url, timeout_s=5),
        VlmCache(cache_path),
        Retrier(RetryPolicy(max_attempts=attempts), sleep=lambda s: None),
    )
