"""The ROS 1 node against a real master: a simulated run replayed into topics, images answered by a
loopback fake VLM; convergence checked on the map -> odom TF the node broadcasts, then initialpose,
global_localization and a clean shutdown."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from tests.ros.harness import Replayer, fake_vlm, start_node
from vlmgloc.data import Dataset
from vlmgloc.geometry import se2_compose
from vlmgloc.ros.messages import bad_scan_line

TOLERANCE_S = 0.5
PLAYBACK_RATE = 2.0


@pytest.fixture(scope="module")
def session(ros_env, tiny_lab_dataset, tmp_path_factory):
    """The node running, the test's own rospy node replaying, the frames of the test run."""
    os.environ.update({k: ros_env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME", "ROS_HOME", "ROS_LOG_DIR")})
    import rospy

    frames = Dataset.open(tiny_lab_dataset).sequence("test_00").load()
    log_path = tmp_path_factory.mktemp("node") / "node.log"
    with fake_vlm(frames, "lab") as vlm:
        node = start_node(ros_env, tiny_lab_dataset, vlm.url, {"transform_tolerance": TOLERANCE_S}, log_path)
        try:
            rospy.init_node("vlmgloc_test_replay", anonymous=True, disable_signals=True)
            replayer = Replayer(TOLERANCE_S)
            rospy.wait_for_service("global_localization", timeout=120.0)
            replayer.wait_connected()
            yield node, replayer, frames, vlm, log_path
        finally:
            if node.poll() is None:
                node.kill()
                node.wait(10)


def test_node_converges_on_a_replayed_run(session):
    node, replayer, frames, vlm, log_path = session
    dt = np.diff([f.t for f in frames], prepend=frames[0].t)
    for i, frame in enumerate(frames):
        time.sleep(dt[i] / PLAYBACK_RATE)
        replayer.publish_frame(i, frame, frame.t)
    replayer.wait_until(lambda: round(frames[-1].t, 6) in replayer.tf, 60.0, "the last map -> odom")
    assert node.poll() is None, log_path.read_text()
    assert vlm.hits > 0 and replayer.texts, "no image reached the VLM or no scene text came back"
    assert "converged" in replayer.states
    stamps = {round(f.t, 6): f for f in frames}
    errors = []
    for stamp, (map_to_odom, _) in sorted(replayer.tf.items()):
        frame = stamps[stamp]
        base = se2_compose(map_to_odom, np.asarray(frame.odom))
        errors.append((stamp, math.hypot(base[0] - frame.gt[0], base[1] - frame.gt[1])))
    # settled: the last 40% of the run (the first transform comes at the first convergence, 6-10 s in)
    settled = frames[0].t + 0.6 * (frames[-1].t - frames[0].t)
    tail = [e for s, e in errors if s >= settled]
    trace = ", ".join(f"{s:.1f}:{e:.2f}" for s, e in errors)
    assert len(tail) > 20 and max(tail) < 0.5, f"map -> odom error (stamp:metres) {trace}"
    pose = replayer.poses[-1]
    assert pose.header.frame_id == "map" and pose.pose.covariance[0] > 0.0 and pose.pose.covariance[35] > 0.0
    assert replayer.clouds and replayer.clouds[-1].header.frame_id == "map" and len(replayer.clouds[-1].poses) > 0


def test_a_malformed_scan_is_one_logged_skip_as_in_a_bag(session):
    """The node reads scans with the importer's converter: a LaserScan with angle_increment 0 is skipped with
    the line localize-bag logs (test_bag checks the bag), reported on vlmgloc/status, and the node runs on."""
    from sensor_msgs.msg import LaserScan

    node, replayer, frames, _, log_path = session
    stamp = frames[-1].t + 0.5
    scan = LaserScan()
    scan.header.stamp, scan.header.frame_id = replayer.rospy.Time.from_sec(stamp), "base_link"
    scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max = -0.2, 0.0, 0.1, 10.0
    scan.ranges = [2.0] * 5
    replayer.scan_pub.publish(scan)
    assert replayer.wait_done(stamp), log_path.read_text()
    (status,) = [s for s in replayer.status if round(s["stamp"], 6) == round(stamp, 6)]
    assert status == {"stamp": stamp, "skipped": "laser scan has angle_increment 0.0"}
    assert bad_scan_line(stamp, ValueError(status["skipped"])) in log_path.read_text()
    assert node.poll() is None


def test_initialpose_and_global_localization(session):
    import rospy
    from std_srvs.srv import Empty

    node, replayer, frames, _, log_path = session
    last = frames[-1]
    target = np.array([last.gt[0] + 1.5, last.gt[1], last.gt[2]])  # somewhere the robot is not
    t0 = last.t + 1.0
    replayer.publish_initial_pose(target, 0.05, 0.02, t0)
    replayer.wait_until(lambda: replayer.states[-1] == "searching", 30.0, "the state after an initial pose")
    replayer.publish_frame(len(frames) - 1, last, t0, image=False)
    replayer.wait_until(lambda: round(t0, 6) in replayer.tf, 30.0, "map -> odom after the initial pose")
    base = se2_compose(replayer.tf[round(t0, 6)][0], np.asarray(last.odom))
    assert math.hypot(*(base[:2] - target[:2])) < 0.3  # the cloud was placed where it was told

    rospy.ServiceProxy("global_localization", Empty)()
    rospy.ServiceProxy("request_nomotion_update", Empty)()
    t1 = t0 + 0.2
    replayer.publish_frame(len(frames) - 1, last, t1, image=False)

    def cloud_at_t1():
        return next((c for c in replayer.clouds if abs(c.header.stamp.to_sec() - t1) < 1e-6), None)

    replayer.wait_until(lambda: cloud_at_t1() is not None, 30.0, "the particle cloud after global localization")
    cloud = np.array([[p.position.x, p.position.y] for p in cloud_at_t1().poses])
    assert cloud.std(axis=0).min() > 2.0  # spread over the whole map again
    replayer.wait_until(lambda: replayer.states[-1] == "searching", 30.0, "the state after global localization")
    assert node.poll() is None, log_path.read_text()


def test_odometry_from_tf_and_initial_pose_parameters(session, ros_env, tiny_lab_dataset, tmp_path):
    """A second node in its own namespace and frames: odom -> base from TF, started at a given pose."""
    _, _, frames, vlm, _ = session
    frames = frames[:60]  # the first second or so goes to the node's first (compiling) filter step
    start = frames[0].gt
    params = {
        "transform_tolerance": TOLERANCE_S,
        "odom_from_tf": True,
        "global_frame_id": "map_tf",
        "odom_frame_id": "odom_tf",
        "base_frame_id": "base_tf",
        "set_initial_pose": True,
        "initial_pose": {"x": float(start[0]), "y": float(start[1]), "yaw": float(start[2])},
        "initial_cov_xx": 0.01,
        "initial_cov_yy": 0.01,
        "initial_cov_aa": 0.005,
    }
    import rospy

    node = start_node(
        ros_env, tiny_lab_dataset, vlm.url, params, tmp_path / "tf.log", name="vlmgloc_tf", namespace="tfodom"
    )
    replayer = Replayer(
        TOLERANCE_S, cloud=False, ns="/tfodom", frames=("map_tf", "odom_tf", "base_tf"), odom_via_tf=True
    )
    try:
        rospy.wait_for_service("/tfodom/global_localization", timeout=120.0)
        replayer.wait_connected()
        for i, frame in enumerate(frames):
            replayer.publish_frame(i, frame, frame.t, image=False)  # lockstep: returns once the node answered
        replayer.wait_until(lambda: round(frames[-1].t, 6) in replayer.tf, 60.0, "the last map_tf -> odom_tf")
        assert len(replayer.tf) >= 20
        stamps = {round(f.t, 6): f for f in frames}
        for stamp, (map_to_odom, _) in replayer.tf.items():
            f = stamps[stamp]
            base = se2_compose(map_to_odom, np.asarray(f.odom))
            assert math.hypot(base[0] - f.gt[0], base[1] - f.gt[1]) < 0.5
    finally:
        replayer.close()
        os.killpg(node.pid, signal.SIGINT)
        node.wait(20)
    assert node.returncode == 0, (tmp_path / "tf.log").read_text()


def test_clean_shutdown(session):
    node, replayer, _, _, log_path = session
    replayer.close()
    os.killpg(node.pid, signal.SIGINT)
    try:
        code = node.wait(20)
    except subprocess.TimeoutExpired:
        pytest.fail("the node did not stop within 20 s of SIGINT:\n" + log_path.read_text())
    text = log_path.read_text()
    assert code == 0 and "Traceback" not in text, text
