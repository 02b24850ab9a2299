"""The robot node's parameters, named as nav2_amcl names them where they mean the same thing.

``NodeParams.from_mapping`` reads a flat YAML mapping (``--params node.yaml``) or a ROS 1 private
parameter namespace; ``live_params`` and ``apply_to_config`` hand the filter-side values to the live
core and the filter configuration. The full mapping is in ``docs/robot.md``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from vlmgloc.config import Config
from vlmgloc.errors import ConfigError
from vlmgloc.files import read_mapping
from vlmgloc.live.pose import LiveParams

__all__ = ["NodeParams", "load_node_params", "MAP_SOURCES", "ROS1_TOPICS", "NAV2_TOPICS"]

MAP_SOURCES = ("dataset", "topic", "service")
ROS1_TOPICS = {"pose": "amcl_pose", "particle_cloud": "particlecloud"}
"""What ROS 1 amcl publishes (the ROS 1 node's defaults)."""
NAV2_TOPICS = {"pose": "amcl_pose", "particle_cloud": "particle_cloud"}
"""What nav2_amcl publishes (the defaults of ``localize-bag``'s ROS 2 MCAP)."""


class NodeParams(BaseModel):
    """Frames, topics, transform broadcast, particle counts and update thresholds of the node."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    global_frame_id: str = "map"
    odom_frame_id: str = "odom"
    base_frame_id: str = "base_link"
    scan_topic: str = "scan"
    odom_topic: str = "odom"
    odom_from_tf: bool = Field(False, description="read odom -> base from TF at each scan instead of odom_topic")
    image_topic: str = "camera/color/image_raw/compressed"
    camera_info_topic: str = "camera/color/camera_info"
    initial_pose_topic: str = "initialpose"
    pose_topic: str = Field("amcl_pose", description="PoseWithCovarianceStamped out (amcl and nav2: amcl_pose)")
    particle_cloud_topic: str | None = Field(
        None, description="PoseArray out; default amcl's particlecloud (ROS 1 node), nav2's particle_cloud (MCAP)"
    )
    map_source: str = Field(
        "dataset",
        description="dataset (its own map), topic (latched map_topic, amcl's use_map_topic) or service "
        "(map_service, amcl's static_map); a ROS map is checked against the dataset's",
    )
    use_map_topic: bool | None = Field(None, description="amcl's name: true = map_source topic, false = service")
    map_topic: str = "map"
    map_service: str = "static_map"
    map_wait_s: float = Field(60.0, gt=0.0, description="s to wait for the ROS map before refusing to start")
    tf_broadcast: bool = True
    transform_tolerance: float = Field(1.0, ge=0.0, description="s the map -> odom transform is post-dated by")
    update_min_d: float | None = Field(None, ge=0.0, description="None: the config's gate for the method")
    update_min_a: float | None = Field(None, ge=0.0, description="None: the config's gate for the method")
    min_particles: int | None = Field(None, ge=1)
    max_particles: int | None = Field(None, ge=1)
    random_seed: int = 0
    set_initial_pose: bool = False
    initial_pose_x: float = 0.0
    initial_pose_y: float = 0.0
    initial_pose_a: float = 0.0
    initial_cov_xx: float = Field(0.25, ge=0.0)
    initial_cov_yy: float = Field(0.25, ge=0.0)
    initial_cov_aa: float = Field(0.0685, ge=0.0)
    vlm_period_s: float = Field(1.0, ge=0.0, description="at most one image to the VLM per this many seconds")
    vlm_max_in_flight: int = Field(1, ge=1)
    lost_after_updates: int = Field(1, ge=1)
    state_hold_updates: int = Field(
        1,
        ge=1,
        description="filter updates converged -> recovering must last before the state topic says so (1: at once, "
        "the state states.jsonl records)",
    )
    record_shift: str | None = Field(
        None, description="folder to record the shift into as an update run for vlmgloc update-map (ShiftRecorder)"
    )

    @model_validator(mode="after")
    def _one_map_source(self) -> NodeParams:
        if self.map_source not in MAP_SOURCES:
            raise ValueError(f"map_source must be one of {', '.join(MAP_SOURCES)}, got '{self.map_source}'")
        if self.use_map_topic is not None:
            implied = "topic" if self.use_map_topic else "service"
            if self.map_source not in ("dataset", implied):
                raise ValueError(
                    f"use_map_topic: {str(self.use_map_topic).lower()} means map_source {implied}, "
                    f"but map_source is {self.map_source}: set one of them"
                )
            self.map_source = implied
        return self

    def topic(self, name: str, defaults: dict[str, str]) -> str:
        """The output topic ``name`` (pose, particle_cloud): the parameter when set, else ``defaults``'."""
        chosen = self.pose_topic if name == "pose" else self.particle_cloud_topic
        return chosen if chosen is not None else defaults[name]

    @classmethod
    def from_mapping(cls, data: dict[str, Any], where: str | Path | None = None) -> NodeParams:
        flat = dict(data)
        nested = flat.pop("initial_pose", None)  # nav2 style: initial_pose: {x, y, yaw}
        if isinstance(nested, dict):
            for key, name in (("x", "initial_pose_x"), ("y", "initial_pose_y"), ("yaw", "initial_pose_a")):
                if key in nested:
                    flat[name] = nested[key]
        try:
            return cls(**flat)
        except ValidationError as error:
            problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors())
            raise ConfigError(f"invalid node parameters: {problems}", path=where) from None

    def live_params(self, method: str = "vlmgloc") -> LiveParams:
        return LiveParams(
            method=method,
            update_min_d=self.update_min_d,
            update_min_a=self.update_min_a,
            vlm_period_s=self.vlm_period_s,
            vlm_max_in_flight=self.vlm_max_in_flight,
            lost_after_updates=self.lost_after_updates,
            seed=self.random_seed,
        )

    def apply_to_config(self, config: Config) -> Config:
        """``config`` with ``min_particles`` / ``max_particles`` taken from the node parameters when set."""
        particles = config.particles.model_copy(
            update={
                k: v
                for k, v in (("min_particles", self.min_particles), ("max_particles", self.max_particles))
                if v is not None
            }
        )
        if particles.min_particles > particles.max_particles:
            raise ConfigError(
                f"min_particles ({particles.min_particles}) exceeds max_particles ({particles.max_particles})"
            )
        return config.model_copy(update={"particles": particles})


def load_node_params(path: str | Path | None) -> NodeParams:
    """Node parameters from a YAML file (flat, or under a ``vlmgloc:`` / ``ros__parameters`` key)."""
    if path is None:
        return NodeParams()
    path = Path(path)
    data = read_mapping(path, ConfigError, what="node parameters", empty_ok=True)
    for key in ("vlmgloc", "ros__parameters"):
        if isinstance(data.get(key), dict):
            data = data[key]
    if isinstance(data.get("ros__parameters"), dict):
        data = data["ros__parameters"]
    return NodeParams.from_mapping(data, where=path)
