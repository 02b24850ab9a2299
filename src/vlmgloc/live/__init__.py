"""The live localizer: timestamped odometry, scans and images in; stamped pose, covariance, state,
map->odom and the particle cloud out. Every robot interface (``vlmgloc.ros``) and bag replay drives it.

``LiveLocalizer`` is the loop, ``Perceiver`` the one-call image -> semantic observation step,
``LivePose`` / ``LiveState`` / ``LiveParams`` its types. Nothing heavy is imported here.
"""

from vlmgloc.live.core import LiveLocalizer, Observer
from vlmgloc.live.front_end import Perceiver
from vlmgloc.live.pose import LiveObserver, LiveParams, LivePose, LiveState, covariance_3x3, covariance_6x6

__all__ = [
    "LiveLocalizer",
    "Observer",
    "Perceiver",
    "LiveObserver",
    "LiveParams",
    "LivePose",
    "LiveState",
    "covariance_3x3",
    "covariance_6x6",
]
