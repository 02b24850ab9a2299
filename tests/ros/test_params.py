"""Node parameters: nav2_amcl names, nested initial_pose, unknown names rejected, particles into the config."""

from __future__ import annotations

import sys

import pytest

from vlmgloc.config import preset
from vlmgloc.errors import ConfigError, MissingDependencyError
from vlmgloc.ros.params import NodeParams, load_node_params


def test_nav2_style_yaml(tmp_path):
    path = tmp_path / "node.yaml"
    path.write_text(
        "vlmgloc:\n  ros__parameters:\n    base_frame_id: base_footprint\n    update_min_d: 0.25\n"
        "    max_particles: 900\n    min_particles: 100\n    initial_pose: {x: 1.5, y: -2.0, yaw: 0.3}\n"
        "    set_initial_pose: true\n"
    )
    params = load_node_params(path)
    assert params.base_frame_id == "base_footprint" and params.initial_pose_x == 1.5 and params.initial_pose_a == 0.3
    live = params.live_params()
    assert live.update_min_d == 0.25 and live.update_min_a is None  # None: the config's gate for the method
    config = params.apply_to_config(preset("lab"))
    assert (config.particles.min_particles, config.particles.max_particles) == (100, 900)
    assert preset("lab").particles.max_particles == 1500  # the preset itself is untouched


def test_bad_parameters_are_clear_errors(tmp_path):
    path = tmp_path / "node.yaml"
    path.write_text("update_min_dd: 0.3\n")
    with pytest.raises(ConfigError, match="update_min_dd") as error:
        load_node_params(path)
    assert str(path) in str(error.value)
    with pytest.raises(ConfigError, match="exceeds max_particles"):
        NodeParams(min_particles=2000).apply_to_config(preset("lab"))
    path.write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_node_params(path)
    path.write_text("update_min_d: 0.3\ninitial_pose: {x: 1\n")
    with pytest.raises(ConfigError, match="not valid YAML") as error:
        load_node_params(path)
    assert str(error.value).startswith(f"{path}:")  # path:line, like every other YAML the project reads
    with pytest.raises(ConfigError, match="not found"):
        load_node_params(tmp_path / "missing.yaml")


def test_ros1_command_without_rospy_says_how_to_install(monkeypatch):
    from vlmgloc.ros.ros1 import import_rospy

    monkeypatch.setitem(sys.modules, "rospy", None)  # import rospy now raises ImportError
    with pytest.raises(MissingDependencyError, match="make system-deps"):
        import_rospy()


def test_map_source_and_amcl_use_map_topic():
    assert NodeParams().map_source == "dataset"
    assert NodeParams(use_map_topic=True).map_source == "topic"
    assert NodeParams(use_map_topic=False).map_source == "service"  # amcl: no map topic = the static_map service
    assert NodeParams(map_source="topic", use_map_topic=True).map_source == "topic"
    with pytest.raises(ConfigError, match="use_map_topic: true means map_source topic"):
        NodeParams.from_mapping({"map_source": "service", "use_map_topic": True})
    with pytest.raises(ConfigError, match="map_source must be one of dataset, topic, service"):
        NodeParams.from_mapping({"map_source": "file"})


def test_output_topic_names_default_to_amcl_and_nav2():
    from vlmgloc.ros.params import NAV2_TOPICS, ROS1_TOPICS

    params = NodeParams()
    assert params.topic("pose", ROS1_TOPICS) == "amcl_pose" and params.topic("particle_cloud", ROS1_TOPICS) == (
        "particlecloud"
    )
    assert params.topic("particle_cloud", NAV2_TOPICS) == "particle_cloud"
    renamed = NodeParams(pose_topic="pose", particle_cloud_topic="cloud")
    assert renamed.topic("pose", NAV2_TOPICS) == "pose" and renamed.topic("particle_cloud", ROS1_TOPICS) == "cloud"
