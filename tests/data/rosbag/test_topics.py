"""Topic detection by message type (pure: a topic -> type mapping in, roles out)."""

import pytest

from vlmgloc.data.rosbag.topics import BagTopics, TopicDetectionError, camera_info_for, detect_topics

REALSENSE = {
    "/camera/color/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
    "/camera/aligned_depth_to_color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/velodyne_points": "sensor_msgs/msg/PointCloud2",
}


def test_detects_each_role_and_the_camera_info_of_the_image():
    topics = detect_topics(REALSENSE, BagTopics())
    assert topics.used() == {
        "image": "/camera/color/image_raw/compressed",
        "depth": "/camera/aligned_depth_to_color/image_raw",
        "camera_info": "/camera/color/camera_info",
        "odom": "/odom",
        "pointcloud": "/velodyne_points",
    }
    infos = [t for t, kind in REALSENSE.items() if kind.endswith("CameraInfo")]
    assert (
        camera_info_for("/camera/aligned_depth_to_color/image_raw", infos)
        == "/camera/aligned_depth_to_color/camera_info"
    )


def test_none_switches_a_role_off_and_tf_is_the_odometry_fallback():
    types = {k: v for k, v in REALSENSE.items() if k != "/odom"}
    topics = detect_topics(types, BagTopics(depth="none", pointcloud="none"))
    assert topics.used() == {
        "image": "/camera/color/image_raw/compressed",
        "camera_info": "/camera/color/camera_info",
        "odom": "/tf",
    }


def test_ambiguity_lists_the_candidates():
    types = dict(REALSENSE, **{"/camera/color/image_raw": "sensor_msgs/msg/Image"})
    with pytest.raises(
        TopicDetectionError,
        match="several topics could be the image: /camera/color/image_raw, "
        "/camera/color/image_raw/compressed; choose one with --image-topic",
    ):
        detect_topics(types, BagTopics())
    assert detect_topics(types, BagTopics(image="/camera/color/image_raw")).camera_info == "/camera/color/camera_info"
