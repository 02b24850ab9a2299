"""`vlmgloc ros1`'s command line: ROS arguments taken apart from the options, the packaged launch files."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ElementTree

import pytest

from tests.ros.harness import ros_missing
from vlmgloc.cli import main
from vlmgloc.commands.ros1 import LAUNCH_PACKAGE, ros_arguments
from vlmgloc.errors import ConfigError


def test_package_path_names_a_ros_package_with_the_launch_file(capsys):
    assert main(["ros1", "--package-path"]) == 0
    assert capsys.readouterr().out.strip() == str(LAUNCH_PACKAGE)
    package = ElementTree.parse(LAUNCH_PACKAGE / "package.xml").getroot()
    assert package.findtext("name") == "vlmgloc"
    node = ElementTree.parse(LAUNCH_PACKAGE / "vlmgloc.launch").getroot().find("node")
    assert node is not None and (node.get("pkg"), node.get("type")) == ("vlmgloc", "vlmgloc_node")
    assert "--dataset $(arg dataset)" in node.get("args", "")
    assert {r.get("from") for r in node.findall("remap")} >= {"scan", "odom"}
    entry = LAUNCH_PACKAGE / "vlmgloc_node"
    assert os.access(entry, os.X_OK), "roslaunch runs only executable node files"


@pytest.mark.skipif(ros_missing() is not None, reason=f"ROS 1 is not available: {ros_missing()}")
def test_ros_arguments_pass_and_anything_else_is_refused(capsys):
    ros = ["scan:=/base_scan", "__name:=loc", "__ns:=/robot", "__log:=/tmp/x.log", "_base_frame_id:=base_footprint"]
    assert ros_arguments(ros) == ros
    with pytest.raises(ConfigError, match="unexpected argument.*stray") as error:
        ros_arguments(["scan:=/base_scan", "stray"])
    assert "NAME:=VALUE" in str(error.value)
    assert main(["ros1", "--dataset", "nowhere", "oops"]) == 1
    assert "unexpected argument(s) oops" in " ".join(capsys.readouterr().err.split())
