"""`vlmgloc import-bag BAG... --out DATASET [--map MAP.yaml]`: a ROS bag -> one more sequence of a dataset."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

__all__ = ["register"]

TOPIC_HELP = "(default: detected by message type; 'none' to leave it out)"


def import_bag_command(
    bags: list[Path] = typer.Argument(..., help="ROS1 .bag file(s), or one ROS2 bag (folder, .mcap or .db3)"),
    out: Path = typer.Option(..., "--out", help="dataset folder: created, or appended to when it exists"),
    map_yaml: Path | None = typer.Option(
        None,
        "--map",
        help="occupancy map (ROS map_server YAML); needed for a new dataset, checked against an existing one's",
    ),
    odom_topic: str | None = typer.Option(None, "--odom-topic", help=f"nav_msgs/Odometry topic, or /tf {TOPIC_HELP}"),
    image_topic: str | None = typer.Option(None, "--image-topic", help=f"Image or CompressedImage {TOPIC_HELP}"),
    depth_topic: str | None = typer.Option(None, "--depth-topic", help=f"depth image (16UC1 mm, 32FC1 m) {TOPIC_HELP}"),
    camera_info_topic: str | None = typer.Option(None, "--camera-info-topic", help=f"CameraInfo {TOPIC_HELP}"),
    scan_topic: str | None = typer.Option(None, "--scan-topic", help=f"sensor_msgs/LaserScan {TOPIC_HELP}"),
    pointcloud_topic: str | None = typer.Option(None, "--pointcloud-topic", help=f"PointCloud2, sliced {TOPIC_HELP}"),
    gt: Path | None = typer.Option(None, "--gt", help="ground truth: poses in the map frame (TUM file)"),
    gt_topic: str | None = typer.Option(
        None, "--gt-topic", help="ground truth: PoseStamped, PoseWithCovarianceStamped or Odometry topic"
    ),
    gt_frames: str | None = typer.Option(
        None, "--gt-frames", help="ground truth: tf chain MAP:BASE, e.g. map:base_link"
    ),
    every: int = typer.Option(1, help="keep every Nth synchronized frame"),
    sync_tolerance: float | None = typer.Option(
        None,
        "--sync-tolerance",
        help="max stamp difference of paired messages (s; default: half the slower period of each pair)",
    ),
    time_offset: list[str] = typer.Option(
        [], "--time-offset", help="TOPIC=SECONDS added to a topic's header stamps (repeatable)"
    ),
    max_gap: float = typer.Option(
        1.0, "--max-gap", help="warn about, and never interpolate across, gaps longer than this (s)"
    ),
    odom_frame: str = typer.Option("odom", help="tf: parent frame of the odometry"),
    base_frame: str | None = typer.Option(
        None, help="robot frame (default: the odometry's child_frame_id, else base_link)"
    ),
    cloud_z_band: float = typer.Option(0.1, "--cloud-z-band", help="point cloud slice: keep |z| below this (m)"),
    cloud_beams: int = typer.Option(360, "--cloud-beams", help="point cloud slice: bearing bins"),
    scan_from_depth: bool = typer.Option(
        False, "--scan-from-depth", help="make the scan from the depth images (automatic without a scan topic)"
    ),
    depth_band: str = typer.Option(
        "0.1:1.5", "--depth-band", help="depth -> scan: LOW:HIGH height band above the base frame (m)"
    ),
    max_range: float | None = typer.Option(
        None, "--max-range", help="camera.max_range_m: how far the VLM reads objects (default: the dataset's, else 10)"
    ),
    domain: str | None = typer.Option(None, "--domain", help="lab or grocery (new datasets; default lab)"),
    sequence: str | None = typer.Option(None, help="sequence name (default: the bag's name)"),
    kind: str | None = typer.Option(None, help="mapping or test (default: mapping when the dataset has none yet)"),
    replace: bool = typer.Option(False, "--replace", help="overwrite a sequence of the same name"),
    allow_partial_bag: bool = typer.Option(
        False, "--allow-partial-bag", help="import what can be read of a damaged bag (over 1 % lost is an error)"
    ),
) -> None:
    """Synchronize a bag's streams to its images (or scans) and add them to a dataset as one sequence."""
    from vlmgloc.data.depth_scan import DepthSlice
    from vlmgloc.data.rosbag import BagImportOptions, BagTopics, CloudSlice, import_bag
    from vlmgloc.data.rosbag.importer import parse_time_offsets
    from vlmgloc.errors import ImportDataError

    if cloud_z_band <= 0 or cloud_beams < 1:
        raise ImportDataError("--cloud-z-band must be positive and --cloud-beams at least 1")
    low, sep, high = depth_band.partition(":")
    try:
        band = DepthSlice(min_height_m=float(low), max_height_m=float(high))
    except ValueError:
        sep = ""
    if not sep:
        raise ImportDataError(f"--depth-band wants LOW:HIGH in metres (e.g. 0.1:1.5), got '{depth_band}'")
    frames = None
    if gt_frames is not None:
        parent, sep, child = gt_frames.partition(":")
        if not (sep and parent and child):
            raise ImportDataError(f"--gt-frames wants MAP:BASE (e.g. map:base_link), got '{gt_frames}'")
        frames = (parent, child)
    topics = BagTopics(
        image=image_topic,
        depth=depth_topic,
        camera_info=camera_info_topic,
        odom=odom_topic,
        scan=scan_topic,
        pointcloud=pointcloud_topic,
        gt=gt_topic or "none",
        odom_frame=odom_frame,
        base_frame=base_frame,
    )
    options = BagImportOptions(
        every=every,
        sync_tolerance_s=sync_tolerance,
        max_gap_s=max_gap,
        cloud=CloudSlice(z_band_m=cloud_z_band, beams=cloud_beams),
        depth_slice=band,
        scan_from_depth=scan_from_depth,
        camera_max_range_m=max_range,
        sequence=sequence,
        kind=kind,
        domain=domain,
        replace=replace,
        time_offsets=parse_time_offsets(time_offset),
        gt_frames=frames,
        allow_partial=allow_partial_bag,
    )
    summary = import_bag(bags, map_yaml, out, topics, options, gt_tum=gt)
    console = Console()
    for line in summary.lines():
        console.print(line, highlight=False, markup=False, soft_wrap=True)
    console.print(f"[green]wrote {summary.dataset.root}[/]")
    if summary.kind == "mapping" and (summary.gt_source is None or summary.written == summary.without_gt):
        from vlmgloc.data.validation import mapping_without_gt_warning

        Console(stderr=True, soft_wrap=True).print(
            f"warning: {mapping_without_gt_warning(summary.sequence)}",
            style="bold yellow",
            highlight=False,
            markup=False,
        )


def register(app: typer.Typer) -> None:
    app.command("import-bag")(import_bag_command)
