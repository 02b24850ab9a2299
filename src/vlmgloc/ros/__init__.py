"""Thin robot adapters over ``vlmgloc.live``: the ROS 1 node (``ros1``), bag replay into a rosbag2
MCAP (``bag``), and the message conversions they share (``messages``). rospy and rosbags are
imported only inside the functions that use them.
"""

__all__: list[str] = []
