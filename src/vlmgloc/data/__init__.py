"""The dataset contract (reading, streaming, writing, validation), TUM trajectories and importers."""

from vlmgloc.data.contract import CameraModel, DatasetInfo, Frame, Scan, SequenceEvent
from vlmgloc.data.dataset import Dataset, Sequence
from vlmgloc.data.tum import Trajectory, read_tum, write_tum
from vlmgloc.data.validation import validate_dataset
from vlmgloc.data.writer import DatasetWriter, write_frames

__all__ = [
    "CameraModel",
    "DatasetInfo",
    "Frame",
    "Scan",
    "SequenceEvent",
    "Dataset",
    "DatasetWriter",
    "Sequence",
    "validate_dataset",
    "write_frames",
    "Trajectory",
    "read_tum",
    "write_tum",
]
