"""Detectors: YOLO decoding, NMS and letterbox mapping run for real through ONNX Runtime; boxes from a file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper
from PIL import Image

from vlmgloc.errors import VlmGlocError
from vlmgloc.perception.detector import BoxesFromFile, OnnxYoloDetector, decode_yolo, letterbox, nms

# Candidates in network-input pixels (64 x 64): cx, cy, w, h, objectness, class 0, class 1.
CANDIDATES = np.array(
    [
        [16.0, 32.0, 16.0, 16.0, 0.9, 0.9, 0.1],  # A: score 0.81, class 0
        [17.0, 32.0, 16.0, 16.0, 0.8, 0.7, 0.1],  # A': overlaps A (IoU ~0.88), weaker: suppressed
        [48.0, 32.0, 8.0, 16.0, 0.8, 0.2, 0.7],  # B: score 0.56, class 1
        [40.0, 20.0, 10.0, 10.0, 0.1, 0.5, 0.5],  # C: score 0.05, below threshold
    ],
    dtype=np.float32,
)
# Real heads have thousands of candidates, so the candidate axis is the long one: pad to N = 16.
V5 = np.concatenate([CANDIDATES, np.zeros((12, 7), dtype=np.float32)])
# A 128 x 64 image letterboxed to 64 x 64: scale 0.5, 16 px padding above and below.
EXPECTED_A = (250.0, 125.0, 750.0, 375.0)
EXPECTED_B = (250.0, 687.5, 750.0, 812.5)


def save_model(path: Path, raw: np.ndarray, objectness_from_input: tuple[int, ...] | None = None) -> Path:
    """An ONNX graph whose output is ``raw`` (+ the input's mean brightness at ``objectness_from_input``)."""
    images = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 64, 64])
    output = helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(raw.shape))
    mask = np.zeros(raw.shape, dtype=np.float32)
    if objectness_from_input is not None:
        mask[objectness_from_input] = 1.0
    nodes = [
        helper.make_node("Constant", [], ["raw"], value=numpy_helper.from_array(raw.astype(np.float32), "raw_v")),
        helper.make_node("Constant", [], ["mask"], value=numpy_helper.from_array(mask, "mask_v")),
        helper.make_node("ReduceMean", ["images"], ["brightness"], keepdims=0),
        helper.make_node("Mul", ["brightness", "mask"], ["from_input"]),
        helper.make_node("Add", ["raw", "from_input"], ["output0"]),
    ]
    graph = helper.make_graph(nodes, "tiny_yolo", [images], [output])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def wide_image(value: int = 128) -> Image.Image:
    return Image.new("RGB", (128, 64), (value, value, value))


def boxes(detections):
    return [tuple(round(v, 3) for v in d.box) for d in detections]


def test_yolov5_layout_decodes_thresholds_suppresses_and_maps_back(tmp_path):
    detector = OnnxYoloDetector(save_model(tmp_path / "v5.onnx", V5[None]), conf_threshold=0.25)
    found = detector.detect(wide_image())
    assert boxes(found) == [EXPECTED_A, EXPECTED_B]
    assert [round(d.score, 3) for d in found] == [0.81, 0.56]
    assert [d.class_id for d in found] == [0, 1]


def test_yolov8_layout_without_objectness(tmp_path):
    rows = np.concatenate([CANDIDATES[:, :4], CANDIDATES[:, 5:] * CANDIDATES[:, 4:5]], axis=1)
    padded = np.concatenate([rows, np.zeros((12, 6), dtype=np.float32)])  # N = 16 > 4 + C
    detector = OnnxYoloDetector(save_model(tmp_path / "v8.onnx", padded.T[None]), conf_threshold=0.25)
    found = detector.detect(wide_image())
    assert boxes(found) == [EXPECTED_A, EXPECTED_B]
    assert [round(d.score, 3) for d in found] == [0.81, 0.56]


def test_normalized_output_coordinates_are_scaled_to_the_input(tmp_path):
    normalized = V5.copy()
    normalized[:, :4] /= 64.0
    detector = OnnxYoloDetector(save_model(tmp_path / "n.onnx", normalized[None]))
    assert boxes(detector.detect(wide_image())) == [EXPECTED_A, EXPECTED_B]


def test_scores_follow_the_input_image(tmp_path):
    raw = V5.copy()
    raw[:, 4] = 0.0
    detector = OnnxYoloDetector(
        save_model(tmp_path / "in.onnx", raw[None], objectness_from_input=(0, slice(None), 4)), conf_threshold=0.3
    )
    assert detector.detect(wide_image(0)) == []
    bright = detector.detect(wide_image(255))
    assert boxes(bright)[0] == EXPECTED_A and len(bright) == 3, "zero-score padding rows stay out"


def test_class_aware_nms_keeps_overlaps_of_different_classes(tmp_path):
    raw = V5.copy()
    raw[1, 5:] = [0.0, 0.9]
    path = save_model(tmp_path / "c.onnx", raw[None])
    assert len(OnnxYoloDetector(path, class_agnostic=True).detect(wide_image())) == 2
    assert len(OnnxYoloDetector(path, class_agnostic=False).detect(wide_image())) == 3


def test_nms_and_decode_by_hand():
    xyxy = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 10, 10]], dtype=float)
    scores = np.array([0.5, 0.9, 0.3, 0.1])
    assert nms(xyxy, scores, 0.5).tolist() == [1, 2]
    assert nms(xyxy, scores, 0.95).tolist() == [1, 0, 2]
    xyxy, s, c = decode_yolo(CANDIDATES[None], layout="v5")
    assert xyxy[0].tolist() == [8.0, 24.0, 24.0, 40.0] and s[0] == pytest.approx(0.81) and c.tolist() == [0, 0, 1, 0]
    with pytest.raises(VlmGlocError, match="shape"):
        decode_yolo(np.zeros((2, 2, 2, 2)))


def test_letterbox_geometry():
    tensor, fit = letterbox(wide_image(255), (64, 64))
    assert tensor.shape == (1, 3, 64, 64) and tensor.dtype == np.float32
    assert (fit.scale, fit.pad_x, fit.pad_y) == (0.5, 0.0, 16.0)
    assert tensor[0, :, 0, 0] == pytest.approx(114 / 255) and tensor[0, :, 32, 32] == pytest.approx(1.0)


def test_bad_weights_are_clear_errors(tmp_path):
    with pytest.raises(VlmGlocError, match="not found"):
        OnnxYoloDetector(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(VlmGlocError, match="cannot load"):
        OnnxYoloDetector(tmp_path / "junk.onnx")


def test_boxes_from_file(tmp_path):
    path = tmp_path / "boxes.json"
    path.write_text(
        json.dumps(
            {
                "images/0001.jpg": [[100, 200, 300, 400], {"box": [0, 0, 10, 10], "score": 0.4}],
                "aisle2/images/0001.jpg": [[1, 2, 3, 4]],
            }
        )
    )
    detector = BoxesFromFile(path)
    found = detector.detect(wide_image(), key="aisle1/images/0001.jpg")
    assert [d.box for d in found] == [(100.0, 200.0, 300.0, 400.0), (0.0, 0.0, 10.0, 10.0)]
    assert found[1].score == 0.4
    assert [d.box for d in detector.detect(wide_image(), key="aisle2/images/0001.jpg")] == [(1.0, 2.0, 3.0, 4.0)]
    assert detector.detect(wide_image(), key="aisle1/images/9999.jpg") == []


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"a.jpg": [[1, 2, 3]]}', "y1, x1, y2, x2"),
        ('{"a.jpg": [[300, 0, 100, 10]]}', "inside 0-1000"),
        ('{"a.jpg": 5}', "list of boxes"),
    ],
)
def test_bad_boxes_files(tmp_path, content, message):
    path = tmp_path / "b.json"
    path.write_text(content)
    with pytest.raises(VlmGlocError, match=message) as caught:
        BoxesFromFile(path)
    assert str(path) in str(caught.value)
