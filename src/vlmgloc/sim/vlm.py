"""The simulated VLM: turns the objects a camera sees into annotations in the dataset contract.

Per frame it is given the visible objects (range, bearing; see ``visibility``) and whether the
image is motion-blurred, and returns what a real VLM would: the lab schema (box, label, perm,
conf, depth_m per object) or the grocery schema (the detector's product crops C0, C1, ... with
product_name, brand, category, is_blurry, box, depth_m, and suitable_for_localization). Objects
are missed (more at distance, at the image edge, small ones, on blurred frames), invented,
mis-tagged and re-worded on every call; see ``docs/simulator.md`` for every rate.

``depth_m`` is the median depth in the box as a depth camera measures it: the distance along the
optical axis (z-depth), not the Euclidean range; range = depth_m / cos(bearing). Set
``VlmNoiseConfig.depth_kind = "range"`` to write the range instead.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vlmgloc.data import CameraModel
from vlmgloc.sim.config import CameraConfig, GroceryVlmConfig, VlmNoiseConfig
from vlmgloc.sim.phrasing import (
    describe_lab,
    describe_product,
    false_crop,
    hallucinated_label,
    wrong_product_guess,
)
from vlmgloc.sim.world import WorldObject

__all__ = ["project_boxes", "noisy_depth", "miss_probability", "lab_annotation", "grocery_annotation", "Sighting"]

Sighting = tuple[WorldObject, float, float, list[float], float]
"""(object, range m, bearing rad, box [y1, x1, y2, x2] 0-1000 before noise, z-depth m) of one visible object."""


def project_boxes(
    cams: NDArray[np.float64],
    xy: NDArray[np.float64],
    normal: NDArray[np.float64],
    width: NDArray[np.float64],
    z: NDArray[np.float64],
    camera: CameraModel,
    cam_height: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Image boxes of N objects seen from N camera poses (pinhole, clipped to the image).

    The box spans the bearings of the object's two horizontal ends (along its surface when it has a
    normal, so a shelf product seen at a slant is narrow; across the sight line otherwise) and the
    rows of its bottom and top at its z-depth. Returns boxes (N, 4) ``[y1, x1, y2, x2]`` in 0-1000,
    z-depths (N,), and whether each box lies in the image and is at least a pixel wide and high.
    """
    dx, dy = xy[:, 0] - cams[:, 0], xy[:, 1] - cams[:, 1]
    c, s = np.cos(cams[:, 2]), np.sin(cams[:, 2])
    forward = c * dx + s * dy
    r = np.maximum(np.hypot(dx, dy), 1e-9)
    faced = ~np.isnan(normal)
    n = np.where(faced, normal, 0.0)
    tx = np.where(faced, -np.sin(n), -dy / r)
    ty = np.where(faced, np.cos(n), dx / r)
    fx, fy, cx, cy = camera.intrinsics()
    us = []
    for sign in (-1.0, 1.0):
        ex, ey = dx + sign * 0.5 * width * tx, dy + sign * 0.5 * width * ty
        f = c * ex + s * ey
        lat = -s * ex + c * ey
        bearing = np.clip(np.arctan2(lat, np.maximum(f, 1e-3)), -1.45, 1.45)
        us.append(cx - fx * np.tan(bearing))
    u1 = np.maximum(0.0, np.minimum(us[0], us[1]))
    u2 = np.minimum(float(camera.width), np.maximum(us[0], us[1]))
    safe = np.maximum(forward, 1e-3)
    v1 = np.maximum(0.0, cy - fy * (z[:, 1] - cam_height) / safe)
    v2 = np.minimum(float(camera.height), cy - fy * (z[:, 0] - cam_height) / safe)
    valid = (forward > 0.05) & (u2 - u1 >= 1.0) & (v2 - v1 >= 1.0)
    boxes = np.column_stack([v1 / camera.height, u1 / camera.width, v2 / camera.height, u2 / camera.width]) * 1000.0
    return boxes, forward, valid


def _jitter_box(box: list[float], rng: np.random.Generator, jitter: float) -> list[int]:
    h, w = box[2] - box[0], box[3] - box[1]
    n = rng.standard_normal(8).tolist()
    y1 = box[0] + jitter * h * n[0] + 2.0 * n[4]
    x1 = box[1] + jitter * w * n[1] + 2.0 * n[5]
    y2 = box[2] + jitter * h * n[2] + 2.0 * n[6]
    x2 = box[3] + jitter * w * n[3] + 2.0 * n[7]
    y1, y2 = sorted((min(1000.0, max(0.0, y1)), min(1000.0, max(0.0, y2))))
    x1, x2 = sorted((min(1000.0, max(0.0, x1)), min(1000.0, max(0.0, x2))))
    return [int(round(y1)), int(round(x1)), int(round(max(y2, y1 + 1))), int(round(max(x2, x1 + 1)))]


def noisy_depth(z: float, rng: np.random.Generator, cfg: VlmNoiseConfig, max_range: float) -> float | None:
    """Median box depth: Gaussian noise growing with z^2, sometimes the background, sometimes invalid."""
    u_missing, u_background, u_offset = rng.random(3).tolist()
    if u_missing < cfg.depth_missing:
        return None
    depth = z + float(rng.standard_normal()) * (cfg.depth_sigma_m + cfg.depth_sigma_per_m2 * z * z)
    if u_background < cfg.depth_background:
        depth += 0.3 + 2.2 * u_offset
    return round(min(max(depth, 0.1), max_range * 1.5), 2)


def miss_probability(
    distance: float,
    bearing: float,
    size_m: float,
    blurred: bool,
    cfg: VlmNoiseConfig,
    max_range: float,
    hfov_rad: float,
    base: float | None = None,
) -> float:
    """Chance an object in view is left out: base + linear in range + at the image edge + small + blur."""
    p = cfg.miss_base if base is None else base
    p += cfg.miss_at_max_range * min(1.0, distance / max_range)
    edge_start = 0.5 * hfov_rad * (1.0 - cfg.fov_edge_fraction)
    if abs(bearing) > edge_start:
        p += cfg.miss_at_fov_edge * (abs(bearing) - edge_start) / max(1e-9, 0.5 * hfov_rad - edge_start)
    if size_m < 0.3 and distance > 3.0:
        p += cfg.miss_small_object
    if blurred:
        p += cfg.blur_extra_miss
    return float(min(0.98, p))


def _perm_tag(obj: WorldObject, rng: np.random.Generator, cfg: VlmNoiseConfig) -> str:
    if obj.perm == "D":
        return "QS" if rng.random() < cfg.dynamic_as_qs else "D"
    if rng.random() < cfg.perm_mistag:
        return "QS" if obj.perm == "S" else "S"
    return obj.perm


def lab_annotation(
    sightings: list[Sighting], blurred: bool, cam: CameraConfig, cfg: VlmNoiseConfig, rng: np.random.Generator
) -> dict[str, Any]:
    """One lab-prompt answer: ``{"objects": [{box, label, perm, conf, depth_m?}, ...]}``."""
    hfov = math.radians(cam.hfov_deg)
    found: list[tuple[float, dict[str, Any]]] = []
    for obj, distance, bearing, box, z in sightings:
        if rng.random() < miss_probability(distance, bearing, obj.width_m, blurred, cfg, cam.max_range_m, hfov):
            continue
        conf = float(np.clip(rng.normal(cfg.conf_mean, cfg.conf_std) - 0.15 * distance / cam.max_range_m, 0.05, 0.99))
        if blurred:
            conf *= float(rng.uniform(*cfg.blur_conf_factor))
        item: dict[str, Any] = {
            "box": _jitter_box(box, rng, cfg.box_jitter),
            "label": describe_lab(obj.attributes, rng, cfg, distance, cam.max_range_m, blurred),
            "perm": _perm_tag(obj, rng, cfg),
            "conf": round(conf, 2),
        }
        depth = noisy_depth(z if cfg.depth_kind == "z" else distance, rng, cfg, cam.max_range_m)
        if depth is not None:
            item["depth_m"] = depth
        found.append(((box[2] - box[0]) * (box[3] - box[1]) * float(rng.uniform(0.5, 1.5)), item))
    for _ in range(int(rng.poisson(cfg.hallucinations_per_frame * (1.5 if blurred else 1.0)))):
        x1 = float(rng.uniform(0, 900))
        y1 = float(rng.uniform(0, 800))
        box = [y1, x1, y1 + float(rng.uniform(40, 200)), x1 + float(rng.uniform(30, 150))]
        found.append(
            (
                float(rng.uniform(0, 5000)),
                {
                    "box": _jitter_box(box, rng, 0.0),
                    "label": hallucinated_label(rng),
                    "perm": "S" if rng.random() < 0.3 else "QS",
                    "conf": round(float(rng.uniform(*cfg.hallucination_conf)), 2),
                    "depth_m": round(float(rng.uniform(0.5, cam.max_range_m)), 2),
                },
            )
        )
    found.sort(key=lambda pair: -pair[0])
    return {"objects": [item for _, item in found[: cfg.max_objects]]}


def grocery_annotation(
    pose: np.ndarray,
    sightings: list[Sighting],
    blurred: bool,
    camera: CameraModel,
    cam: CameraConfig,
    cfg: VlmNoiseConfig,
    gcfg: GroceryVlmConfig,
    rng: np.random.Generator,
) -> dict[str, Any]:
    """One grocery-prompt answer over the detector's crop grid:
    ``{"products": [{id, product_name, brand, category, is_blurry, box, depth_m}], "suitable_for_localization"}``."""
    hfov = math.radians(cam.hfov_deg)
    crops: list[tuple[float, WorldObject | None, list[float], float, float]] = []
    for obj, distance, bearing, box, z in sightings:
        z = z if cfg.depth_kind == "z" else distance
        width_px = (box[3] - box[1]) / 1000.0 * camera.width
        if width_px < gcfg.min_crop_px:
            continue
        p_miss = miss_probability(
            distance, bearing, obj.width_m, blurred, cfg, cam.max_range_m, hfov, base=gcfg.detector_miss
        )
        if rng.random() < p_miss:
            continue
        incidence = 0.0
        if obj.normal is not None:
            view = math.atan2(pose[1] - obj.y, pose[0] - obj.x)
            incidence = abs(math.remainder(view - obj.normal, 2 * math.pi))
        score = (box[2] - box[0]) * (box[3] - box[1]) * float(rng.uniform(0.6, 1.4))
        crops.append((score, obj, box, z, incidence))
    for _ in range(int(rng.poisson(gcfg.false_crops_per_frame))):
        x1, y1 = float(rng.uniform(0, 950)), float(rng.uniform(0, 900))
        box = [y1, x1, y1 + float(rng.uniform(20, 100)), x1 + float(rng.uniform(20, 80))]
        crops.append((float(rng.uniform(0, 3000)), None, box, float(rng.uniform(0.6, cam.max_range_m)), 0.0))
    crops.sort(key=lambda c: -c[0])
    products: list[dict[str, Any]] = []
    for index, (_, crop_obj, box, z, incidence) in enumerate(crops[: gcfg.max_crops]):
        width_px = (box[3] - box[1]) / 1000.0 * camera.width
        if crop_obj is None:
            name, brand, category = false_crop(rng)
            blurry = bool(rng.random() < 0.4)
        else:
            if blurred:
                p_blurry = gcfg.blurry_frame
            else:
                small = (gcfg.blurry_crop_px - width_px) / max(1e-6, gcfg.blurry_crop_px - gcfg.min_crop_px)
                p_blurry = gcfg.blurry_clear_crop + gcfg.blurry_small_crop * min(1.0, max(0.0, small))
                p_blurry += gcfg.blurry_oblique * min(1.0, incidence / math.radians(80.0)) ** 2
            blurry = bool(rng.random() < p_blurry)
            if blurry and rng.random() >= gcfg.blurry_correct_guess:
                name, brand, category = wrong_product_guess(crop_obj.attributes, rng, gcfg)
            else:
                name, brand, category = describe_product(crop_obj.attributes, rng, gcfg, sharp=not blurry)
        item: dict[str, Any] = {
            "id": f"C{index}",
            "product_name": name,
            "brand": brand,
            "category": category,
            "is_blurry": blurry,
            "box": _jitter_box(box, rng, cfg.box_jitter),
        }
        depth = noisy_depth(z, rng, cfg, cam.max_range_m)
        if depth is not None:
            item["depth_m"] = depth
        products.append(item)
    suitable = any(not p["is_blurry"] for p in products)
    return {"products": products, "suitable_for_localization": suitable}
