"""`vlmgloc localize-bag BAG --dataset DS --out OUT [--vlm replay|openai|gemini|none]`."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = ["register"]


def localize_bag(
    bag: list[Path] = typer.Argument(..., help="a ROS 2 bag folder (sqlite3 or MCAP) or ROS 1 .bag file(s)"),
    dataset: Path = typer.Option(..., "--dataset", help="dataset folder: its map, camera and semantic map"),
    out: Path = typer.Option(
        ...,
        "--out",
        help="output rosbag2 folder (holds OUT.mcap + metadata.yaml); a trailing .mcap is dropped from the folder name",
    ),
    semantic_map_dir: Path | None = typer.Option(
        None, "--semantic-map", help="semantic map folder (default: DATASET/semantic_map)"
    ),
    params_file: Path | None = typer.Option(None, "--params", help="node parameters YAML (as for `vlmgloc ros1`)"),
    method: str = typer.Option("vlmgloc", "--method", help="vlmgloc, amcl or fcs"),
    vlm: str = typer.Option(
        "replay", "--vlm", help="replay (the dataset's stored answers, matched by image bytes), openai, gemini, or none"
    ),
    model: str | None = typer.Option(None, "--model", help="VLM model name"),
    base_url: str | None = typer.Option(None, "--base-url", help="VLM endpoint"),
    api_key_env: str | None = typer.Option(
        None,
        "--api-key-env",
        help="environment variable holding the key "
        "for a --base-url server (a provider's own key goes only to that provider)",
    ),
    vlm_latency: float = typer.Option(
        0.0,
        "--vlm-latency",
        min=0.0,
        help="apply each answer this many bag seconds after its image (what a real VLM would cost)",
    ),
    scan_topic: str = typer.Option("/scan", "--scan-topic", help="sensor_msgs/LaserScan topic"),
    odom_topic: str = typer.Option("/odom", "--odom-topic", help="nav_msgs/Odometry topic"),
    image_topic: str = typer.Option(
        "/camera/color/image_raw/compressed", "--image-topic", help="sensor_msgs/CompressedImage topic ('none': off)"
    ),
    preset: str | None = typer.Option(None, "--preset", help="filter preset (default: the dataset's domain)"),
    config_file: Path | None = typer.Option(None, "--config", help="YAML overriding the preset"),
    foxglove: bool = typer.Option(False, "--foxglove", help="serve the live view to Foxglove on ws://127.0.0.1:PORT"),
    foxglove_port: int = typer.Option(8765, "--foxglove-port", help="port of the Foxglove live view"),
    foxglove_speed: float | None = typer.Option(
        None,
        "--foxglove-speed",
        help="play at this multiple of bag time (default 1 with --foxglove, 0 = as fast as possible)",
    ),
    record: Path | None = typer.Option(None, "--record", help="also write the live view's channels to this MCAP"),
    allow_partial_bag: bool = typer.Option(
        False, "--allow-partial-bag", help="localize what can be read of a damaged bag (over 1 % lost is an error)"
    ),
) -> None:
    """Localize a recorded bag at bag time and write the node's topics, /tf, /map and landmarks as MCAP."""
    from rich.console import Console

    from vlmgloc.data import Dataset
    from vlmgloc.data.rosbag.topics import BagTopics
    from vlmgloc.errors import VlmBackendError
    from vlmgloc.ros.bag import localize_bag as run_bag
    from vlmgloc.ros.params import load_node_params
    from vlmgloc.ros.replay_watch import INSTEAD, ReplayWatch
    from vlmgloc.ros.setup import build_live
    from vlmgloc.viz.observers import check_outputs

    console = Console(stderr=True)
    params = load_node_params(params_file)
    if out.suffix == ".mcap":
        out = out.with_suffix("")
    data = Dataset.open(dataset)
    data.check_output(out, folder=True)
    check_outputs(record, inputs=[*bag, out], dataset=data)
    setup = build_live(
        dataset,
        params,
        semantic_map_dir,
        method=method,
        vlm=vlm,
        model=model,
        base_url=base_url,
        preset_name=preset,
        config_file=config_file,
        threaded=False,
        vlm_latency_s=vlm_latency,
        api_key_env=api_key_env,
    )
    try:
        watch = ReplayWatch.attach(setup.live, every_misses=50)
    except Exception:
        setup.live.close()
        raise
    if watch is not None:
        console.print(watch.start_line(), style="yellow", highlight=False, markup=False)
    landmarks = getattr(setup.semantic_map, "landmarks", None)
    from vlmgloc.viz.observers import LivePoseFeed, run_observers

    with run_observers(
        setup.dataset.map,
        landmarks or (),
        foxglove=foxglove,
        foxglove_port=foxglove_port,
        foxglove_speed=foxglove_speed,
        record=record,
        say=console.print,
    ) as view:

        def on_pose(pose: object) -> None:
            warning = watch.warning() if watch is not None else None
            if warning is not None:
                console.print(f"warning: {warning}", style="bold yellow", highlight=False, markup=False)

        run = run_bag(
            list(bag),
            setup.live,
            out,
            BagTopics(scan=scan_topic, odom=odom_topic, image=image_topic),
            setup.dataset.map,
            landmarks,
            params=params,
            on_pose=on_pose,
            allow_partial=allow_partial_bag,
            observers=[LivePoseFeed(setup.live, view)] if view else [],
        )
    converged = sum(p.converged for p in run.poses)
    first = next((p.stamp for p in run.poses if p.converged), None)
    when = f"first converged at t = {first:.2f} s" if first is not None else "never converged"
    vlm_counts = setup.live.perception.counts
    frames = (
        f"frames {run.frames.global_frame} -> {run.frames.odom_frame} -> {run.frames.base_frame} "
        f"(odom and base from {run.frames.source})"
        if run.frames is not None
        else "no frames"
    )
    skipped = run.bad_scans + setup.live.skipped_scans
    console.print(
        f"[green]localize-bag[/]: {run.scans} scans ({skipped} skipped), {run.odometry} odometry, "
        f"{run.images} images ({vlm_counts.submitted} to the VLM, {vlm_counts.failed} unanswered, "
        f"{vlm_counts.applied} applied); {converged} converged answers ({when}); "
        f"{frames}; "
        f"wrote {out / (out.name + '.mcap')}"
    )
    if watch is not None and watch.nothing_answered():
        raise VlmBackendError(
            f"--vlm replay answered none of the bag's {vlm_counts.failed} images: they are not stored in "
            f"{dataset}, so {out} holds a scan-only localization; {INSTEAD}"
        )


def register(app: typer.Typer) -> None:
    app.command("localize-bag")(localize_bag)
