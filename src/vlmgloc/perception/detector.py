"""Product detectors for the grocery front end: a protocol, ONNX Runtime YOLO, and boxes from a file.

The paper pre-proposes shelf items with a YOLOv9 fine-tuned on SKU-110K. :class:`OnnxYoloDetector`
runs any YOLO-family model exported to ONNX (the user's file) with ONNX Runtime: letterbox to the
model's input size, decode the raw head, keep scores above a threshold, non-maximum suppression
(numpy), and map boxes back to the original image as 0-1000 ``[y1, x1, y2, x2]``. Two raw layouts
are read, told apart by shape:

- YOLOv5/v7 style ``(1, N, 5 + C)``: ``cx, cy, w, h, objectness, class scores``; score = obj * class.
- YOLOv8/v9/v11 style ``(1, 4 + C, N)``: ``cx, cy, w, h, class scores``; no objectness.

``N`` (candidate anchors, thousands) is far larger than ``5 + C``, so the longer axis is the
candidate axis; ``layout`` forces one where a model is ambiguous.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from vlmgloc.errors import MissingDependencyError, VlmGlocError
from vlmgloc.files import read_mapping

if TYPE_CHECKING:
    from PIL import Image

__all__ = [
    "Detection",
    "Detector",
    "OnnxYoloDetector",
    "BoxesFromFile",
    "letterbox",
    "decode_yolo",
    "nms",
    "boxes_to_normalized",
]

log = logging.getLogger(__name__)

Box = tuple[float, float, float, float]
Layout = Literal["auto", "v5", "v8"]


@dataclass(frozen=True)
class Detection:
    """One detected product: 0-1000 ``[y1, x1, y2, x2]`` box, score, class index."""

    box: Box
    score: float = 1.0
    class_id: int = 0


@runtime_checkable
class Detector(Protocol):
    """Image -> product boxes. ``key`` names the image (its path in the sequence) for file-based detectors."""

    def detect(self, image: Image.Image, key: str | None = None) -> list[Detection]: ...


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the network input: ``input = original * scale + (pad_x, pad_y)``."""

    scale: float
    pad_x: float
    pad_y: float
    width: int
    height: int


def letterbox(image: Image.Image, size: tuple[int, int], fill: int = 114) -> tuple[NDArray[np.float32], Letterbox]:
    """Resize keeping the aspect ratio, pad to ``size = (height, width)`` centred; NCHW float32 RGB in [0, 1]."""
    from PIL import Image as PILImage

    target_h, target_w = size
    rgb = image.convert("RGB")
    width, height = rgb.size
    scale = min(target_w / width, target_h / height)
    new_w, new_h = max(1, round(width * scale)), max(1, round(height * scale))
    resized = rgb.resize((new_w, new_h), PILImage.Resampling.BILINEAR)
    canvas = PILImage.new("RGB", (target_w, target_h), (fill, fill, fill))
    pad_x, pad_y = (target_w - new_w) // 2, (target_h - new_h) // 2
    canvas.paste(resized, (pad_x, pad_y))
    array = np.asarray(canvas, dtype=np.float32).transpose(2, 0, 1)[None] / 255.0
    return np.ascontiguousarray(array), Letterbox(scale, float(pad_x), float(pad_y), width, height)


def decode_yolo(
    output: NDArray[Any], layout: Layout = "auto"
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Raw YOLO head -> (``(N, 4)`` xyxy in input pixels, ``(N,)`` scores, ``(N,)`` class ids)."""
    raw = np.asarray(output, dtype=np.float64)
    if raw.ndim == 3:
        if raw.shape[0] != 1:
            raise VlmGlocError(f"detector output has batch size {raw.shape[0]}, expected 1")
        raw = raw[0]
    if raw.ndim != 2:
        raise VlmGlocError(f"detector output has shape {np.shape(output)}, expected (1, N, 5+C) or (1, 4+C, N)")
    if layout == "auto":
        layout = "v8" if raw.shape[0] < raw.shape[1] else "v5"
    rows = raw.T if layout == "v8" else raw
    if layout == "v5":
        if rows.shape[1] < 5:
            raise VlmGlocError(f"YOLOv5-style output needs at least 5 columns, got {rows.shape[1]}")
        objectness = rows[:, 4]
        classes = rows[:, 5:]
        if classes.shape[1] == 0:
            scores, class_ids = objectness, np.zeros(len(rows), dtype=np.int64)
        else:
            class_ids = np.argmax(classes, axis=1)
            scores = objectness * classes[np.arange(len(rows)), class_ids]
    else:
        if rows.shape[1] < 5:
            raise VlmGlocError(f"YOLOv8-style output needs at least 5 rows, got {rows.shape[1]}")
        classes = rows[:, 4:]
        class_ids = np.argmax(classes, axis=1)
        scores = classes[np.arange(len(rows)), class_ids]
    cx, cy, w, h = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]
    xyxy = np.stack([cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0], axis=1)
    return xyxy, scores, class_ids.astype(np.int64)


def nms(xyxy: NDArray[np.float64], scores: NDArray[np.float64], iou_threshold: float) -> NDArray[np.int64]:
    """Greedy non-maximum suppression: indices of kept boxes, best score first."""
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = xyxy[:, 0], xyxy[:, 1], xyxy[:, 2], xyxy[:, 3]
    areas = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    keep: list[int] = []
    while order.size:
        best = int(order[0])
        keep.append(best)
        rest = order[1:]
        inter_w = np.clip(np.minimum(x2[best], x2[rest]) - np.maximum(x1[best], x1[rest]), 0, None)
        inter_h = np.clip(np.minimum(y2[best], y2[rest]) - np.maximum(y1[best], y1[rest]), 0, None)
        inter = inter_w * inter_h
        union = areas[best] + areas[rest] - inter
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def boxes_to_normalized(xyxy: NDArray[np.float64], fit: Letterbox) -> NDArray[np.float64]:
    """Input-pixel xyxy -> original-image 0-1000 ``[y1, x1, y2, x2]`` (clipped to the image)."""
    x1 = np.clip((xyxy[:, 0] - fit.pad_x) / fit.scale, 0, fit.width)
    y1 = np.clip((xyxy[:, 1] - fit.pad_y) / fit.scale, 0, fit.height)
    x2 = np.clip((xyxy[:, 2] - fit.pad_x) / fit.scale, 0, fit.width)
    y2 = np.clip((xyxy[:, 3] - fit.pad_y) / fit.scale, 0, fit.height)
    return np.stack([y1 / fit.height, x1 / fit.width, y2 / fit.height, x2 / fit.width], axis=1) * 1000.0


class OnnxYoloDetector:
    """A YOLO-family detector exported to ONNX, run with ONNX Runtime on the CPU.

    Args:
        weights: the ``.onnx`` file.
        conf_threshold: minimum score kept.
        iou_threshold: NMS overlap threshold.
        class_agnostic: one NMS over all classes (SKU-110K has one class, "object").
        max_detections: keep at most this many, best first.
        layout: raw head layout (``auto`` decides by shape).
        input_size: ``(height, width)`` for models with dynamic input dimensions (default 640 x 640).
        min_box_px: drop boxes narrower or shorter than this in the original image.
    """

    def __init__(
        self,
        weights: str | Path,
        conf_threshold: float = 0.25,
        iou_threshold: float = 0.45,
        class_agnostic: bool = True,
        max_detections: int = 300,
        layout: Layout = "auto",
        input_size: tuple[int, int] | None = None,
        min_box_px: float = 2.0,
    ):
        try:
            import onnxruntime as ort
        except ImportError:
            raise MissingDependencyError.for_extra("onnxruntime", "vlm") from None
        self.weights = Path(weights)
        if not self.weights.is_file():
            raise VlmGlocError("detector weights not found", path=self.weights)
        options = ort.SessionOptions()
        options.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(
                str(self.weights), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own exception types for bad files
            raise VlmGlocError(
                f"cannot load the ONNX detector: {str(error).splitlines()[0]}", path=self.weights
            ) from None
        model_input = self.session.get_inputs()[0]
        self.input_name = model_input.name
        shape = list(model_input.shape)
        if len(shape) != 4:
            raise VlmGlocError(f"detector input has shape {shape}, expected (1, 3, H, W)", path=self.weights)
        fixed = [d if isinstance(d, int) and d > 0 else None for d in shape[2:]]
        default = input_size or (640, 640)
        self.input_size = (fixed[0] or default[0], fixed[1] or default[1])
        self.conf_threshold = conf_threshold
        self.iou_threshold = iou_threshold
        self.class_agnostic = class_agnostic
        self.max_detections = max_detections
        self.layout = layout
        self.min_box_px = min_box_px

    def __repr__(self) -> str:
        return f"OnnxYoloDetector({self.weights.name}, input={self.input_size})"

    def detect(self, image: Image.Image, key: str | None = None) -> list[Detection]:
        """Products in ``image``, best score first."""
        tensor, fit = letterbox(image, self.input_size)
        output = self.session.run(None, {self.input_name: tensor})[0]
        xyxy, scores, class_ids = decode_yolo(output, self.layout)
        if xyxy.size and float(np.nanmax(np.abs(xyxy))) <= 1.5:
            xyxy = xyxy * np.array([self.input_size[1], self.input_size[0]] * 2, dtype=np.float64)
        finite = np.all(np.isfinite(xyxy), axis=1) & np.isfinite(scores)
        mask = finite & (scores >= self.conf_threshold)
        xyxy, scores, class_ids = xyxy[mask], scores[mask], class_ids[mask]
        if not len(scores):
            return []
        if self.class_agnostic:
            keep = nms(xyxy, scores, self.iou_threshold)
        else:
            offset = (class_ids.astype(np.float64) * (max(self.input_size) + 1.0))[:, None]
            keep = nms(xyxy + offset, scores, self.iou_threshold)
        keep = keep[: self.max_detections]
        boxes = boxes_to_normalized(xyxy[keep], fit)
        size_px = (boxes[:, 2:] - boxes[:, :2]) / 1000.0 * np.array([fit.height, fit.width])
        big_enough = np.all(size_px >= self.min_box_px, axis=1)
        return [
            Detection((float(box[0]), float(box[1]), float(box[2]), float(box[3])), float(score), int(cls))
            for box, score, cls, ok in zip(boxes, scores[keep], class_ids[keep], big_enough)
            if ok
        ]


def _read_box(value: Any, where: str, path: Path) -> Detection:
    score = 1.0
    if isinstance(value, dict):
        score_value = value.get("score", 1.0)
        if isinstance(score_value, bool) or not isinstance(score_value, (int, float)):
            raise VlmGlocError(f"{where}: score {score_value!r} is not a number", path=path)
        score = float(score_value)
        value = value.get("box")
    if not isinstance(value, (list, tuple)) or len(value) != 4:
        raise VlmGlocError(f"{where}: a box must be [y1, x1, y2, x2] (0-1000), got {value!r}", path=path)
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value):
        raise VlmGlocError(f"{where}: box values must be finite numbers, got {value!r}", path=path)
    y1, x1, y2, x2 = (float(v) for v in value)
    if not (0 <= y1 <= y2 <= 1000 and 0 <= x1 <= x2 <= 1000):
        raise VlmGlocError(f"{where}: box {value!r} is not [y1, x1, y2, x2] inside 0-1000", path=path)
    return Detection((y1, x1, y2, x2), score)


class BoxesFromFile:
    """Boxes given in a JSON file: ``{"IMAGE": [[y1, x1, y2, x2], {"box": [...], "score": s}, ...], ...}``.

    ``IMAGE`` is the frame's ``image`` path as written in ``frames.jsonl`` (relative to the
    sequence folder), optionally prefixed by ``SEQUENCE/`` to tell sequences apart. An image not in
    the file has no boxes.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        data = read_mapping(self.path, VlmGlocError, what="boxes file (image path -> box list)", file_format="json")
        self.boxes: dict[str, list[Detection]] = {}
        for image, boxes in data.items():
            if not isinstance(boxes, list):
                raise VlmGlocError(f"'{image}': expected a list of boxes, got {type(boxes).__name__}", path=self.path)
            self.boxes[str(image)] = [_read_box(b, f"'{image}' box {i}", self.path) for i, b in enumerate(boxes)]

    def __repr__(self) -> str:
        return f"BoxesFromFile({self.path})"

    def detect(self, image: Image.Image, key: str | None = None) -> list[Detection]:
        """The file's boxes for ``key`` (``SEQUENCE/IMAGE`` tried before ``IMAGE``)."""
        if key is None:
            return []
        found = self.boxes.get(key)
        if found is None and "/" in key:
            found = self.boxes.get(key.split("/", 1)[1])
        return list(found or [])
