"""`vlmgloc ros1 --dataset DS [--semantic-map DIR] [--params node.yaml] [ROS args]`: the ROS 1 node.

ROS command-line arguments (``scan:=/base_scan``, ``__name:=loc``, ``__ns:=``, ``__log:=``,
``_param:=value``), as roslaunch appends them, are taken apart from the options (``rospy.myargv``)
and handed to ``rospy.init_node``; ``--package-path`` prints the ROS package that holds the launch file.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from vlmgloc.ros.params import NodeParams
    from vlmgloc.ros.setup import LiveSetup
    from vlmgloc.steps import ObserverGroup

__all__ = ["register"]


LAUNCH_PACKAGE = Path(__file__).resolve().parents[1] / "ros" / "launch"
"""The ROS package (package.xml, vlmgloc.launch, the vlmgloc_node entry) roslaunch finds on ROS_PACKAGE_PATH."""


def _print_package_path(value: bool) -> None:
    if value:
        typer.echo(str(LAUNCH_PACKAGE))
        raise typer.Exit()


def ros_arguments(extra: list[str]) -> list[str]:
    """The ROS arguments among what typer left over; anything else is a clear error."""
    from vlmgloc.errors import ConfigError
    from vlmgloc.ros.ros1 import import_rospy

    stray = import_rospy().myargv(extra)
    if stray:
        raise ConfigError(
            f"unexpected argument(s) {' '.join(stray)}: `vlmgloc ros1` takes its options and ROS arguments "
            "NAME:=VALUE (remaps such as scan:=/base_scan, __name:=, __ns:=, __log:=, private _param:=value)"
        )
    return list(extra)


def ros1(
    ctx: typer.Context,
    dataset: Path = typer.Option(..., "--dataset", help="dataset folder: its map, camera and semantic map"),
    semantic_map_dir: Path | None = typer.Option(
        None, "--semantic-map", help="semantic map folder (default: DATASET/semantic_map)"
    ),
    params_file: Path | None = typer.Option(
        None,
        "--params",
        help="node parameters YAML (amcl / nav2_amcl names, see docs/robot.md); ~private ROS parameters override it",
    ),
    method: str = typer.Option("vlmgloc", "--method", help="vlmgloc, amcl or fcs"),
    vlm: str = typer.Option("replay", "--vlm", help="replay (the dataset's stored answers), openai, gemini, none"),
    model: str | None = typer.Option(None, "--model", help="VLM model name"),
    base_url: str | None = typer.Option(None, "--base-url", help="VLM endpoint (a local OpenAI-compatible server)"),
    api_key_env: str | None = typer.Option(
        None,
        "--api-key-env",
        help="environment variable holding the key "
        "for a --base-url server (a provider's own key goes only to that provider)",
    ),
    preset: str | None = typer.Option(None, "--preset", help="filter preset (default: the dataset's domain)"),
    config_file: Path | None = typer.Option(None, "--config", help="YAML overriding the preset"),
    node_name: str = typer.Option("vlmgloc", "--name", help="ROS node name"),
    foxglove: bool = typer.Option(
        False, "--foxglove", help="also serve the live view to Foxglove on ws://127.0.0.1:PORT"
    ),
    foxglove_port: int = typer.Option(8765, "--foxglove-port", help="port of the Foxglove live view"),
    record: Path | None = typer.Option(None, "--record", help="write the live view's channels to this MCAP"),
    package_path: bool = typer.Option(
        False,
        "--package-path",
        callback=_print_package_path,
        is_eager=True,
        help="print the ROS package folder with vlmgloc.launch (for ROS_PACKAGE_PATH) and exit",
    ),
) -> None:
    """Run vlmgloc as a ROS 1 node (needs a running roscore; ROS from Debian: `make system-deps`).

    ROS arguments (scan:=/base_scan, __name:=loc, _base_frame_id:=base_footprint) may follow the options.
    """
    from vlmgloc.data import Dataset
    from vlmgloc.ros.params import load_node_params
    from vlmgloc.ros.ros1 import run_node
    from vlmgloc.ros.setup import build_live
    from vlmgloc.viz.observers import check_outputs

    ros_args = ros_arguments(ctx.args)  # a clear error (no rospy, a stray argument) before anything is loaded
    check_outputs(record, dataset=Dataset.open(dataset))
    params = load_node_params(params_file)

    views: list[ObserverGroup] = []

    def build(resolved: NodeParams) -> LiveSetup:
        setup = build_live(
            dataset,
            resolved,
            semantic_map_dir,
            method=method,
            vlm=vlm,
            model=model,
            base_url=base_url,
            preset_name=preset,
            config_file=config_file,
            threaded=True,
            api_key_env=api_key_env,
        )
        return _with_view(setup, views, foxglove, foxglove_port, record)

    try:
        run_node(params, build, node_name, ros_args)
    finally:
        for view in views:
            view.close()


def _with_view(
    setup: LiveSetup, views: list[ObserverGroup], foxglove: bool, port: int, record: Path | None
) -> LiveSetup:
    """The setup with the Foxglove view attached (never paced: the data is live), or as it is."""
    from dataclasses import replace

    from vlmgloc.viz.observers import LivePoseFeed, run_observers

    view = run_observers(
        setup.dataset.map,
        getattr(setup.semantic_map, "landmarks", None) or (),
        foxglove=foxglove,
        foxglove_port=port,
        foxglove_speed=0.0,
        record=record,
        say=print,
    )
    if not view:
        return setup
    views.append(view)
    return replace(setup, observers=(*setup.observers, LivePoseFeed(setup.live, view)))


def register(app: typer.Typer) -> None:
    app.command("ros1", context_settings={"allow_extra_args": True})(ros1)
