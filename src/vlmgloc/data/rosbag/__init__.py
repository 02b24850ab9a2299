"""ROS1 and ROS2 bags -> the dataset contract: message decoding, time sync, and the import itself.

``decode`` (pure message -> array/contract decoders), ``sync`` (pure time alignment) and ``importer``
(reading a bag and writing a dataset sequence); the public names of all three are re-exported here.
"""

from vlmgloc.data.rosbag.decode import (
    CloudSlice,
    camera_from_info,
    decode_compressed_image,
    decode_depth,
    decode_image,
    laserscan_to_scan,
    pointcloud_to_scan,
)
from vlmgloc.data.rosbag.importer import BagImportOptions, BagImportSummary, BagTopics, import_bag
from vlmgloc.data.rosbag.sync import interpolate_poses, nearest_within

__all__ = [
    "BagTopics",
    "CloudSlice",
    "BagImportOptions",
    "BagImportSummary",
    "decode_image",
    "decode_compressed_image",
    "decode_depth",
    "camera_from_info",
    "laserscan_to_scan",
    "pointcloud_to_scan",
    "interpolate_poses",
    "nearest_within",
    "import_bag",
]
