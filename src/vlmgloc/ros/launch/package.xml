<?xml version="1.0"?>
<!-- The ROS 1 package roslaunch needs to find vlmgloc's node: put this folder on ROS_PACKAGE_PATH
     (the folder that `vlmgloc ros1` prints with its package-path option). Nothing to build. -->
<package format="2">
  <name>vlmgloc</name>
  <version>0.1.0</version>
  <description>Semantic global localization (VLM descriptions, sentence embeddings, Monte Carlo localization) where amcl runs.</description>
  <maintainer email="vlmgloc@users.noreply.github.com">vlmgloc</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rospy</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
</package>
