"""The Foxglove layout shipped as ``docs/foxglove-layout.json``, built with foxglove-sdk's layout API.

A top-down 3D panel in the ``map`` frame (occupancy grid, particles coloured by weight, scan,
estimate with its covariance ellipse, ground truth, landmarks) beside the camera image and the log
of VLM descriptions. Regenerate the file after changing the channels::

    python -m vlmgloc.viz.foxglove_layout docs/foxglove-layout.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from vlmgloc.viz.foxglove_live import MAP_FRAME, _foxglove

if TYPE_CHECKING:
    from foxglove.layouts import Layout

__all__ = ["foxglove_layout", "layout_json", "write_foxglove_layout"]


def foxglove_layout() -> Layout:
    """The layout as a ``foxglove.layouts.Layout``."""
    _foxglove()
    import foxglove.layouts as fl

    topics: dict[str, fl.BaseRendererTopicSettings] = {
        "/map": fl.BaseRendererGridTopicSettings(
            visible=True, color_mode="rgba-fields", draw_behind=True, interpolation_method="nearestNeighbor"
        ),
        "/particles": fl.BaseRendererPointCloudTopicSettings(
            visible=True, point_size=3.0, color_mode="colormap", color_field="weight", color_map="turbo"
        ),
        "/scan": fl.BaseRendererPointCloudTopicSettings(
            visible=True, point_size=4.0, color_mode="flat", flat_color="#d7191c"
        ),
        "/estimate": fl.BaseRendererPoseTopicSettings(
            visible=True, type="arrow", color="#f46d43", arrow_scale=(0.8, 0.15, 0.15)
        ),
        "/ground_truth": fl.BaseRendererPoseTopicSettings(
            visible=True, type="arrow", color="#1a9850", arrow_scale=(0.8, 0.15, 0.15)
        ),
        "/estimate/covariance": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
        "/landmarks": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
    }
    three_d = fl.ThreeDeePanel(
        title="map frame",
        config=fl.ThreeDeeConfig(
            fixed_frame=MAP_FRAME,
            follow_tf=MAP_FRAME,
            follow_mode="follow-none",
            topics=topics,
            camera_state=fl.ThreeDeeCameraState(perspective=False, distance=40.0, phi=0.0, theta_offset=0.0),
            scene=fl.BaseRendererSceneSettings(background_color="#f0f0f0"),
        ),
    )
    image = fl.ImagePanel(
        title="camera", config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic="/camera/image"))
    )
    vlm_log = fl.LogPanel(title="VLM descriptions", config=fl.LogConfig(topic_to_render="/vlm", show_name=False))
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=three_d),
                fl.SplitItem(
                    proportion=2,
                    content=fl.SplitContainer(
                        direction="column",
                        items=[
                            fl.SplitItem(proportion=1, content=image),
                            fl.SplitItem(proportion=1, content=vlm_log),
                        ],
                    ),
                ),
            ],
        )
    )


def layout_json() -> str:
    """The layout as indented JSON text (what the shipped file holds)."""
    return json.dumps(json.loads(foxglove_layout().to_json()), indent=2, sort_keys=True) + "\n"


def write_foxglove_layout(path: str | Path) -> Path:
    path = Path(path)
    path.write_text(layout_json())
    return path


if __name__ == "__main__":
    print(write_foxglove_layout(sys.argv[1] if len(sys.argv) > 1 else "docs/foxglove-layout.json"))
