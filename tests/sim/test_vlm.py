"""The simulated VLM behaves like a real one: misses, re-phrases, mis-tags, blurs, caps crops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vlmgloc.data import CameraModel
from vlmgloc.sim.catalog import CATEGORIES, PAPER_CATEGORIES, Product
from vlmgloc.sim.config import CameraConfig, GroceryVlmConfig, VlmNoiseConfig
from vlmgloc.sim.grocery import product_object
from vlmgloc.sim.phrasing import describe_lab, describe_product, misread
from vlmgloc.sim.vlm import grocery_annotation, lab_annotation, miss_probability, project_boxes
from vlmgloc.sim.world import WorldObject

LAB_CAM = CameraConfig(hfov_deg=80.5, max_range_m=10.0, height_m=0.45)
GROCERY_CAM = CameraConfig(hfov_deg=60.0, max_range_m=6.0, height_m=1.4)
QUIET = VlmNoiseConfig(hallucinations_per_frame=0.0)


def chair(**attrs) -> WorldObject:
    base = {
        "noun": "office chair",
        "colour": "black",
        "material": "mesh",
        "features": ["orange seat cushion", "wheels"],
    }
    base.update(attrs)
    return WorldObject(
        id="chair_000",
        cls="chair",
        x=2.0,
        y=0.0,
        perm="QS",
        z=(0.0, 1.1),
        width_m=0.6,
        attributes=base,
        description="black mesh office chair with orange seat cushion and wheels",
    )


def sighting(obj: WorldObject, camera: CameraModel, cam: CameraConfig, pose=(0.0, 0.0, 0.0)):
    boxes, depth, valid = project_boxes(
        np.array([pose]),
        np.array([[obj.x, obj.y]]),
        np.array([np.nan if obj.normal is None else obj.normal]),
        np.array([obj.width_m]),
        np.array([obj.z]),
        camera,
        cam.height_m,
    )
    assert valid[0]
    d = math.hypot(obj.x - pose[0], obj.y - pose[1])
    return (obj, d, math.atan2(obj.y - pose[1], obj.x - pose[0]) - pose[2], boxes[0].tolist(), float(depth[0]))


def test_miss_rate_of_a_clear_close_object_matches_the_parameter() -> None:
    rng = np.random.default_rng(0)
    s = sighting(chair(), CameraModel(hfov_deg=80.5, width=640, height=480), LAB_CAM)
    n = 4000
    found = sum(len(lab_annotation([s], False, LAB_CAM, QUIET, rng)["objects"]) for _ in range(n))
    expected = 1.0 - miss_probability(2.0, 0.0, 0.6, False, QUIET, 10.0, math.radians(80.5))
    assert expected == pytest.approx(1.0 - QUIET.miss_base - QUIET.miss_at_max_range * 0.2)
    assert found / n == pytest.approx(expected, abs=0.025)


def test_misses_grow_with_distance_edge_and_blur() -> None:
    hfov = math.radians(80.5)
    base = miss_probability(1.0, 0.0, 0.6, False, QUIET, 10.0, hfov)
    assert miss_probability(9.0, 0.0, 0.6, False, QUIET, 10.0, hfov) > base + 0.4
    assert miss_probability(1.0, 0.99 * hfov / 2, 0.6, False, QUIET, 10.0, hfov) > base + 0.25
    assert miss_probability(1.0, 0.0, 0.6, True, QUIET, 10.0, hfov) > base + 0.2
    assert miss_probability(4.0, 0.0, 0.1, False, QUIET, 10.0, hfov) > miss_probability(
        4.0, 0.0, 0.6, False, QUIET, 10.0, hfov
    )


def test_phrasing_differs_between_calls_and_rarely_copies_the_canonical_text() -> None:
    rng = np.random.default_rng(1)
    obj = chair()
    labels = [describe_lab(obj.attributes, rng, QUIET, 2.0, 10.0, False) for _ in range(200)]
    assert len(set(labels)) > 40
    assert sum(label == obj.description for label in labels) < 20
    assert all(1 <= len(label.split()) <= 15 for label in labels)
    assert np.mean(["chair" in label.lower() or "stool" in label.lower() for label in labels]) > 0.9
    far = [describe_lab(obj.attributes, rng, QUIET, 9.5, 10.0, False) for _ in range(200)]
    assert np.mean([len(x.split()) for x in far]) < np.mean([len(x.split()) for x in labels])


def test_text_is_read_only_close_enough_and_sometimes_misread() -> None:
    rng = np.random.default_rng(2)
    sign = {
        "noun": "sign",
        "colour": "blue-white",
        "material": "plastic",
        "features": [],
        "text": "2104 ROBOTICS LAB",
        "text_scale": 1.0,
    }
    close = [describe_lab(sign, rng, QUIET, 1.5, 10.0, False) for _ in range(400)]
    far = [describe_lab(sign, rng, QUIET, 6.0, 10.0, False) for _ in range(400)]
    blurred = [describe_lab(sign, rng, QUIET, 1.5, 10.0, True) for _ in range(400)]
    assert np.mean(["2104" in x for x in close]) > 0.5
    assert not any("2104 ROBOTICS" in x for x in far)
    assert np.mean(["2104 ROBOTICS LAB" in x for x in blurred]) == 0.0
    assert misread("ROBOTICS", np.random.default_rng(3)) != "ROBOTICS"


def test_dynamic_objects_are_mostly_tagged_d_and_static_sometimes_mistagged() -> None:
    rng = np.random.default_rng(4)
    camera = CameraModel(hfov_deg=80.5, width=640, height=480)
    cfg = VlmNoiseConfig(hallucinations_per_frame=0.0, miss_base=0.0, miss_at_max_range=0.0)
    person = WorldObject(
        id="p",
        cls="person",
        x=2.0,
        y=0.0,
        perm="D",
        z=(0.0, 1.75),
        width_m=0.5,
        attributes={"noun": "person", "colour": "blue", "material": "", "features": ["hoodie"]},
    )
    tags = [
        o["perm"]
        for _ in range(3000)
        for o in lab_annotation([sighting(person, camera, LAB_CAM)], False, LAB_CAM, cfg, rng)["objects"]
    ]
    assert np.mean([t == "QS" for t in tags]) == pytest.approx(cfg.dynamic_as_qs, abs=0.025)
    assert set(tags) <= {"D", "QS"}
    static = chair()
    static.perm = "S"
    tags = [
        o["perm"]
        for _ in range(3000)
        for o in lab_annotation([sighting(static, camera, LAB_CAM)], False, LAB_CAM, cfg, rng)["objects"]
    ]
    assert np.mean([t == "QS" for t in tags]) == pytest.approx(cfg.perm_mistag, abs=0.02)


def test_blurred_frames_lower_confidence() -> None:
    rng = np.random.default_rng(5)
    camera = CameraModel(hfov_deg=80.5, width=640, height=480)
    s = sighting(chair(), camera, LAB_CAM)
    sharp = [o["conf"] for _ in range(500) for o in lab_annotation([s], False, LAB_CAM, QUIET, rng)["objects"]]
    blurry = [o["conf"] for _ in range(500) for o in lab_annotation([s], True, LAB_CAM, QUIET, rng)["objects"]]
    assert np.mean(sharp) > 0.7 and np.mean(blurry) < 0.5


def test_hallucinations_appear_at_their_rate() -> None:
    rng = np.random.default_rng(6)
    cfg = VlmNoiseConfig(hallucinations_per_frame=0.5)
    n = [len(lab_annotation([], False, LAB_CAM, cfg, rng)["objects"]) for _ in range(3000)]
    assert np.mean(n) == pytest.approx(0.5, abs=0.05)


def products_on_a_shelf(n: int, rng: np.random.Generator) -> list[WorldObject]:
    objs = []
    for i in range(n):
        p = Product(f"sku{i:04d}", "MDH", "Pav Bhaji Masala" if i % 2 else "Chana Masala", "Spices", "100g", "red")
        objs.append(product_object(f"p{i}", p, 2.5, -1.5 + 3.0 * i / max(1, n - 1), 1.05, 0.4, math.pi, rng))
    return objs


def grocery_sightings(objs: list[WorldObject], camera: CameraModel):
    return [sighting(o, camera, GROCERY_CAM) for o in objs]


def test_grocery_crop_grid_ids_cap_and_suitability() -> None:
    rng = np.random.default_rng(7)
    camera = CameraModel(hfov_deg=60.0, width=640, height=480)
    gcfg = GroceryVlmConfig(max_crops=8, false_crops_per_frame=0.0)
    sightings = grocery_sightings(products_on_a_shelf(20, rng), camera)
    ann = grocery_annotation(np.zeros(3), sightings, False, camera, GROCERY_CAM, QUIET, gcfg, rng)
    assert 1 <= len(ann["products"]) <= 8
    assert [p["id"] for p in ann["products"]] == [f"C{i}" for i in range(len(ann["products"]))]
    for product in ann["products"]:
        assert set(product) - {"depth_m"} == {"id", "product_name", "brand", "category", "is_blurry", "box"}
        assert product["category"] == "Spices" or product["category"] in ("Condiments", "Ready-to-Eat", None)
    assert ann["suitable_for_localization"] == any(not p["is_blurry"] for p in ann["products"])
    empty = grocery_annotation(np.zeros(3), [], False, camera, GROCERY_CAM, QUIET, gcfg, rng)
    assert empty == {"products": [], "suitable_for_localization": False}


def test_grocery_blur_and_misreads() -> None:
    rng = np.random.default_rng(8)
    camera = CameraModel(hfov_deg=60.0, width=640, height=480)
    gcfg = GroceryVlmConfig(false_crops_per_frame=0.0)
    sightings = grocery_sightings(products_on_a_shelf(6, rng), camera)
    sharp = [
        p
        for _ in range(300)
        for p in grocery_annotation(np.zeros(3), sightings, False, camera, GROCERY_CAM, QUIET, gcfg, rng)["products"]
    ]
    blurred = [
        p
        for _ in range(300)
        for p in grocery_annotation(np.zeros(3), sightings, True, camera, GROCERY_CAM, QUIET, gcfg, rng)["products"]
    ]
    assert np.mean([p["is_blurry"] for p in blurred]) == pytest.approx(gcfg.blurry_frame, abs=0.05)
    assert np.mean([p["is_blurry"] for p in sharp]) < 0.2
    truth = {"MDH Pav Bhaji Masala", "MDH Chana Masala"}
    exact = np.mean([p["product_name"] in truth for p in sharp if not p["is_blurry"]])
    assert 0.3 < exact < 0.8  # often verbatim, often not
    wrong = np.mean(
        [not any(k in p["product_name"].lower() for k in ("pav", "chana", "channa")) for p in blurred if p["is_blurry"]]
    )
    assert wrong > 0.4  # blurry crops: mostly a wrong or garbled guess


def test_describe_product_variants_keep_the_identity_mostly() -> None:
    rng = np.random.default_rng(9)
    attrs = {
        "brand": "Swad",
        "base": "Yellow Vatana (Peas)",
        "category": "Lentils",
        "size": "4lb",
        "colour": "yellow",
        "product_name": "Swad Yellow Vatana (Peas)",
    }
    out = [describe_product(attrs, rng, GroceryVlmConfig()) for _ in range(500)]
    names = {o[0] for o in out}
    assert len(names) > 8
    assert np.mean(["vatana" in o[0].lower() for o in out]) > 0.8
    assert np.mean([o[1] is None for o in out]) == pytest.approx(GroceryVlmConfig().brand_missing, abs=0.04)
    assert np.mean([o[2] == "Lentils" for o in out]) > 0.85


def test_catalogue_covers_the_paper() -> None:
    assert set(PAPER_CATEGORIES) <= set(CATEGORIES) and len(CATEGORIES) == 20


@pytest.mark.parametrize("kind", ["z", "range"])
def test_depth_is_the_box_median_depth_or_the_range(kind: str) -> None:
    rng = np.random.default_rng(10)
    camera = CameraModel(hfov_deg=80.5, width=640, height=480)
    cfg = VlmNoiseConfig(
        hallucinations_per_frame=0.0,
        miss_base=0.0,
        miss_at_max_range=0.0,
        miss_at_fov_edge=0.0,
        depth_sigma_m=0.0,
        depth_sigma_per_m2=0.0,
        depth_background=0.0,
        depth_missing=0.0,
        depth_kind=kind,
    )
    obj = chair()
    obj.x, obj.y = 3.0, 2.0
    s = sighting(obj, camera, LAB_CAM)
    depth = lab_annotation([s], False, LAB_CAM, cfg, rng)["objects"][0]["depth_m"]
    expected = 3.0 if kind == "z" else math.hypot(3.0, 2.0)
    assert depth == pytest.approx(expected, abs=0.01)
