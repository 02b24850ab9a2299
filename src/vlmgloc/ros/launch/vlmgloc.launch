<!-- vlmgloc where amcl runs:
       put the folder `vlmgloc ros1` prints with its package-path option on ROS_PACKAGE_PATH, then
       roslaunch vlmgloc vlmgloc.launch dataset:=/abs/path/to/dataset scan_topic:=/base_scan
     The node publishes amcl_pose, particlecloud and map -> odom like amcl, and answers
     initialpose, global_localization and request_nomotion_update. -->
<launch>
  <arg name="dataset" doc="absolute path of the dataset folder (roslaunch runs nodes in ROS_HOME)"/>
  <arg name="vlm" default="replay" doc="replay (the dataset's stored answers only), openai, gemini or none"/>
  <arg name="args" default="" doc="more `vlmgloc ros1` options, such as a base URL and a params file"/>
  <arg name="node_name" default="vlmgloc"/>
  <arg name="scan_topic" default="scan"/>
  <arg name="odom_topic" default="odom"/>
  <arg name="odom_from_tf" default="false" doc="read odom -> base from /tf (as amcl does) instead of odom_topic"/>
  <arg name="global_frame_id" default="map"/>
  <arg name="odom_frame_id" default="odom"/>
  <arg name="base_frame_id" default="base_link"/>
  <arg name="map_source" default="dataset" doc="dataset, topic (the latched map, amcl's use_map_topic) or service (static_map)"/>
  <arg name="transform_tolerance" default="1.0"/>
  <arg name="use_sim_time" default="false" doc="true with `rosbag play --clock` or a simulator"/>

  <param if="$(arg use_sim_time)" name="/use_sim_time" value="true"/>

  <node pkg="vlmgloc" type="vlmgloc_node" name="$(arg node_name)" output="screen" required="true"
        args="--dataset $(arg dataset) --vlm $(arg vlm) $(arg args)">
    <remap from="scan" to="$(arg scan_topic)"/>
    <remap from="odom" to="$(arg odom_topic)"/>
    <param name="odom_from_tf" value="$(arg odom_from_tf)"/>
    <param name="global_frame_id" value="$(arg global_frame_id)"/>
    <param name="odom_frame_id" value="$(arg odom_frame_id)"/>
    <param name="base_frame_id" value="$(arg base_frame_id)"/>
    <param name="map_source" value="$(arg map_source)"/>
    <param name="transform_tolerance" value="$(arg transform_tolerance)"/>
  </node>
</launch>
