"""Detections: placed in the map frame from box, range and pose, filtered, widths, depth images, camera
mount, streamed from a dataset, grocery frames flagged unsuitable."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from tests.semantic.worlds import CAMERA, OBJECTS, POSTER, mapping_frames
from vlmgloc.config import PerceptionConfig
from vlmgloc.semantic.detections import Detections, detections_from_frames


def test_detections_are_placed_and_filtered():
    frames = mapping_frames(np.random.default_rng(0), depth_sigma=0.0)
    det = detections_from_frames(frames, CAMERA, "lab", PerceptionConfig())
    assert "person walking" not in det.texts and "blurry thing" not in det.texts
    assert set(det.passes.tolist()) == {0, 1}
    truth = {v: (x, y) for x, y, _, variants in OBJECTS.values() for v in variants}
    truth[POSTER[3]] = POSTER[:2]
    error = [
        np.hypot(*(det.xy[i] - truth[t])) for i, t in enumerate(det.texts) if truth.get(t) and t.startswith("yellow")
    ]
    assert error and max(error) < 0.15  # only the 3-pixel noise on the box centre


def test_detections_reject_mismatched_widths():
    from vlmgloc.errors import SemanticMapError

    with pytest.raises(SemanticMapError, match="2 texts but 3 widths"):
        Detections(
            np.zeros((2, 2)),
            ["a", "b"],
            [None, None],
            [None, None],
            np.arange(2),
            np.zeros(2, np.int64),
            widths=np.ones(3),
        )


def test_detection_widths_come_from_box_and_range():
    frames = mapping_frames(np.random.default_rng(0), depth_sigma=0.0)
    det = detections_from_frames(frames, CAMERA, "lab", PerceptionConfig())
    assert det.widths.shape == (len(det),) and np.all(det.widths > 0)
    frame = next(f for f in frames if f.annotation and f.annotation["objects"])
    one = detections_from_frames([frame], CAMERA, "lab", PerceptionConfig())
    obj = next(o for o in frame.annotation["objects"] if o["label"] == one.texts[0])
    pose = np.asarray(frame.gt)
    distance = np.hypot(*(one.xy[0] - pose[:2]))
    span = abs(
        float(np.subtract(*CAMERA.bearing_of_pixel(np.array([obj["box"][1], obj["box"][3]]) / 1000 * CAMERA.width)))
    )
    assert one.widths[0] == pytest.approx(distance * span)


def test_depth_image_used_when_depth_m_missing(tmp_path):
    frames = mapping_frames(np.random.default_rng(2), n=4)
    frame = frames[0]
    for obj in frame.annotation["objects"]:
        obj.pop("depth_m")
    frame.extra_annotations = None
    depth = np.full((CAMERA.height, CAMERA.width), 2500, dtype=np.uint16)
    Image.fromarray(depth).save(tmp_path / "d0.png")
    det = detections_from_frames(
        [frame], CAMERA, "lab", PerceptionConfig(), depth_path_of=lambda f: tmp_path / "d0.png"
    )
    assert len(det) > 0
    pose = np.array(frame.gt)
    # the image holds z-depth 2.5 m: each detection lies 2.5 m ahead along the optical axis
    offset = det.xy - pose[:2]
    forward = offset @ np.array([np.cos(pose[2]), np.sin(pose[2])])
    assert np.allclose(forward, 2.5)
    no_depth = detections_from_frames([frame], CAMERA, "lab", PerceptionConfig())
    assert len(no_depth) == 0 and no_depth.skipped["no range"] > 0


def test_camera_mount_places_detections_from_the_camera():
    """Robot poses that put a mounted camera where the unmounted one was give the same detections."""
    from vlmgloc.geometry import se2_compose, se2_inverse

    frames = mapping_frames(np.random.default_rng(0), depth_sigma=0.0)
    plain = detections_from_frames(frames, CAMERA, "lab", PerceptionConfig())
    mount = np.array([0.3, -0.1, 0.2])
    moved = [
        f.model_copy(update={"gt": tuple(se2_compose(np.asarray(f.gt), se2_inverse(mount))) if f.gt else None})
        for f in frames
    ]
    mounted = detections_from_frames(moved, CAMERA, "lab", PerceptionConfig(), camera_mount=tuple(mount))
    assert mounted.texts == plain.texts
    np.testing.assert_allclose(mounted.xy, plain.xy, atol=1e-9)
    unmounted = detections_from_frames(moved, CAMERA, "lab", PerceptionConfig())
    assert np.abs(unmounted.xy - plain.xy).max() > 0.1


def test_detections_from_dataset_streams_the_mapping_frames(tmp_path, monkeypatch):
    """The frames of a mapping sequence are read one at a time, not held as a list (a 10,000 m2
    store's frames took gigabytes); the detections are the same."""
    import gc
    import weakref

    from tests.semantic.worlds import write_dataset
    from vlmgloc.data import Dataset
    from vlmgloc.data.dataset import Sequence
    from vlmgloc.semantic.detections import detections_from_dataset

    dataset = Dataset.open(write_dataset(tmp_path / "room", np.random.default_rng(0)))
    expected = detections_from_dataset(dataset, PerceptionConfig())
    alive: list[weakref.ref] = []
    most_alive = 0
    original = Sequence.frames

    def watched(self, on_skip=None):
        nonlocal most_alive
        for frame in original(self, on_skip):
            gc.collect()
            most_alive = max(most_alive, sum(ref() is not None for ref in alive))
            alive.append(weakref.ref(frame))
            yield frame

    monkeypatch.setattr(Sequence, "frames", watched)
    streamed = detections_from_dataset(dataset, PerceptionConfig())
    assert len(alive) == 24 and most_alive <= 2
    np.testing.assert_array_equal(streamed.xy, expected.xy)
    np.testing.assert_array_equal(streamed.frames, expected.frames)


def _grocery_frame(suitable: bool):
    from vlmgloc.data import Frame

    product = {
        "id": 1,
        "product_name": "MDH Pav Bhaji Masala",
        "brand": "MDH",
        "category": "Spices",
        "is_blurry": False,
        "box": [400, 450, 600, 550],
        "depth_m": 1.5,
    }
    annotation = {"products": [product], "suitable_for_localization": suitable}
    return Frame(t=0.0, odom=(1.0, 1.0, 0.0), gt=(1.0, 1.0, 0.0), annotation=annotation)


def test_a_frame_flagged_unsuitable_adds_nothing_to_the_map():
    """As on the query side (no semantic update), a grocery frame the VLM flagged unsuitable places no
    detection, even one with a sharp product in it."""
    from collections import Counter

    from vlmgloc.semantic.observations import SemanticObservationBuilder

    skipped: Counter[str] = Counter()
    kept = detections_from_frames([_grocery_frame(True)], CAMERA, "grocery", PerceptionConfig())
    dropped = detections_from_frames([_grocery_frame(False)], CAMERA, "grocery", PerceptionConfig(), skipped=skipped)
    assert len(kept) == 1 and len(dropped) == 0
    assert skipped == Counter({"frame flagged unsuitable for localization": 1})
    from vlmgloc.config import preset

    builder = SemanticObservationBuilder(preset("grocery"), None, [], CAMERA, "grocery")
    assert builder.scene(_grocery_frame(False).annotation) == ("", None)
    assert builder.scene(_grocery_frame(True).annotation)[0] != ""


def test_sightings_placed_with_the_frames_poses_are_the_detections():
    """Parsing once and placing with any poses gives what placing each frame with its gt gives; the
    viewpoints are the camera poses of the frames with an answer and a pose."""
    from vlmgloc.geometry import se2_compose
    from vlmgloc.semantic.detections import sightings_from_frames

    frames = mapping_frames(np.random.default_rng(0), depth_sigma=0.0)
    frames[1] = frames[1].model_copy(update={"gt": None})
    mount = (0.2, 0.1, 0.3)
    det = detections_from_frames(frames, CAMERA, "lab", PerceptionConfig(), first_frame=7, camera_mount=mount)
    sightings = sightings_from_frames(frames, CAMERA, "lab", PerceptionConfig())
    assert np.array_equal(sightings.t, [f.t for f in frames]) and len(sightings) > len(det)
    posed = np.array([frames[i].gt is not None for i in sightings.frame])
    gt = np.array([frames[i].gt for i in sightings.frame[posed]])
    placed = sightings.placed(posed, gt, sightings.frame[posed] + 7, "lab", mount)
    assert placed.texts == det.texts and np.array_equal(placed.frames, det.frames)
    assert np.array_equal(placed.xy, det.xy) and np.array_equal(placed.widths, det.widths)
    answered = [
        f.gt for f in frames if f.gt is not None and (f.annotation is not None or any(f.extra_annotations or []))
    ]
    np.testing.assert_array_equal(det.viewpoints, se2_compose(np.array(answered), np.array(mount)))
