"""`vlmgloc import-bag BAG... --map MAP.yaml --out DATASET --odom-topic T ...`: a ROS bag -> a dataset sequence."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

__all__ = ["register"]


def import_bag_command(
    bags: list[Path] = typer.Argument(..., help="ROS1 .bag file(s), or one ROS2 bag (folder, .mcap or .db3)"),
    map_yaml: Path = typer.Option(..., "--map", help="occupancy map (ROS map_server YAML)"),
    out: Path = typer.Option(..., "--out", help="dataset folder to write"),
    odom_topic: str = typer.Option(..., "--odom-topic", help="nav_msgs/Odometry topic, or /tf"),
    image_topic: str | None = typer.Option(None, "--image-topic", help="sensor_msgs/Image or CompressedImage"),
    depth_topic: str | None = typer.Option(None, "--depth-topic", help="depth image (16UC1 mm, 32FC1 m)"),
    camera_info_topic: str | None = typer.Option(None, "--camera-info-topic", help="sensor_msgs/CameraInfo"),
    scan_topic: str | None = typer.Option(None, "--scan-topic", help="sensor_msgs/LaserScan"),
    pointcloud_topic: str | None = typer.Option(None, "--pointcloud-topic", help="PointCloud2, sliced into a 2D scan"),
    gt: Path | None = typer.Option(None, "--gt", help="ground-truth poses in the map frame (TUM file)"),
    every: int = typer.Option(1, help="keep every Nth synchronized frame"),
    sync_tolerance: float = typer.Option(0.05, "--sync-tolerance", help="max time offset of matched messages (s)"),
    max_gap: float = typer.Option(1.0, "--max-gap", help="warn about, and never interpolate across, gaps longer than this (s)"),
    odom_frame: str = typer.Option("odom", help="tf: parent frame of the odometry"),
    base_frame: str = typer.Option("base_link", help="tf: robot frame"),
    cloud_z_band: float = typer.Option(0.1, "--cloud-z-band", help="point cloud slice: keep |z| below this (m)"),
    cloud_beams: int = typer.Option(360, "--cloud-beams", help="point cloud slice: bearing bins"),
    sequence: str | None = typer.Option(None, help="sequence name (default: the bag's name)"),
    kind: str = typer.Option("test", help="sequence kind: mapping or test"),
) -> None:
    """Synchronize a bag's streams to its images (or scans) and write them as one dataset sequence."""
    from vlmgloc.data.rosbag import BagImportOptions, BagTopics, CloudSlice, import_bag
    from vlmgloc.errors import ImportDataError

    if kind not in ("mapping", "test"):
        raise ImportDataError(f"--kind must be mapping or test, got '{kind}'")
    if cloud_z_band <= 0 or cloud_beams < 1:
        raise ImportDataError("--cloud-z-band must be positive and --cloud-beams at least 1")
    topics = BagTopics(image=image_topic, depth=depth_topic, camera_info=camera_info_topic, odom=odom_topic,
                       scan=scan_topic, pointcloud=pointcloud_topic, odom_frame=odom_frame, base_frame=base_frame)
    options = BagImportOptions(every=every, sync_tolerance_s=sync_tolerance, max_gap_s=max_gap,
                               cloud=CloudSlice(z_band_m=cloud_z_band, beams=cloud_beams), sequence=sequence, kind=kind)
    summary = import_bag(bags, map_yaml, out, topics, options, gt_tum=gt)
    console = Console()
    for line in summary.lines():
        console.print(line, highlight=False, markup=False)
    console.print(f"[green]wrote {summary.dataset.root}[/]")


def register(app: typer.Typer) -> None:
    app.command("import-bag")(import_bag_command)
