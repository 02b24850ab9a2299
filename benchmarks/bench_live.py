"""Live-core overhead per scan and, with ``--ros``, scan-to-TF latency through a real ROS 1 node.

Overhead: what ``LiveLocalizer.on_scan`` costs beyond the filter step itself (odometry
interpolation, the VLM queue, the update decision, the mode covariance, map->odom, the LivePose),
at a fixed 1500 particles on bench_filter's 40 m x 30 m world and 600-frame drive (60 of 360 beams,
odometry at twice the scan rate, a semantic observation every 5th scan, no VLM call: observations
are precomputed). CPU time of this process, one thread.

``--ros``: rosmaster + ``vlmgloc ros1`` + a replay of the tiny simulated lab of the ROS tests (images
answered by a loopback fake VLM) at 2x real time; latency is wall time from publishing a scan to
receiving the map -> odom TF that answers it, so it includes rospy serialization and the loopback
network in both directions. Needs ROS 1 (``make system-deps``).

Run:  .venv/bin/python benchmarks/bench_live.py [--ros] [--frames N]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.ros.harness for --ros

import numpy as np  # noqa: E402

from bench_filter import build_drive, build_world  # noqa: E402
from vlmgloc.config import preset  # noqa: E402
from vlmgloc.geometry import se2_compose, se2_relative  # noqa: E402
from vlmgloc.live import LiveLocalizer, LiveParams  # noqa: E402


def overhead(frames: int) -> None:
    occupancy, smap = build_world(np.random.default_rng(0))
    odom, scans, observations, _ = build_drive(occupancy, smap, np.random.default_rng(1), frames, 60)
    cfg = preset("grocery", particles={"max_particles": 1500, "min_particles": 1500, "initial_particles": 1500})
    live = LiveLocalizer(
        occupancy,
        smap,
        cfg,
        params=LiveParams(update_min_d=0.0, update_min_a=0.0, vlm_period_s=0.0),
        clock=time.process_time,
    )
    extra, steps, cov = [], [], []
    for i in range(len(odom)):
        t = 0.2 * i
        if i:
            live.on_odometry(t - 0.1, se2_compose(odom[i - 1], 0.5 * se2_relative(odom[i - 1], odom[i])))
        live.on_odometry(t, odom[i])
        if observations[i] is not None:
            live.on_observation(t, observations[i])
        pose = live.on_scan(t, scans[i])
        if i >= 20:  # numba compiled, caches warm
            extra.append(pose.total_s - pose.filter_s)
            steps.append(pose.filter_s)
            cov.append(pose.converged)
    extra_ms, step_ms = 1e3 * np.array(extra), 1e3 * np.array(steps)
    print(f"live overhead per scan at 1500 particles, {len(extra)} scans ({int(np.sum(cov))} converged):")
    print(
        f"  overhead   p50 {np.percentile(extra_ms, 50):.3f} ms   p99 {np.percentile(extra_ms, 99):.3f} ms   "
        f"max {extra_ms.max():.3f} ms"
    )
    print(f"  filter     p50 {np.percentile(step_ms, 50):.3f} ms   p99 {np.percentile(step_ms, 99):.3f} ms")

    still = LiveLocalizer(
        occupancy, smap, cfg, params=LiveParams(update_min_d=0.25, update_min_a=0.2), clock=time.process_time
    )
    still.on_odometry(0.0, odom[0])
    still.on_scan(0.0, scans[0])
    skipped = []
    for k in range(1, 300):
        still.on_odometry(0.1 * k, odom[0])
        skipped.append(still.on_scan(0.1 * k, scans[0]).total_s)
    skipped_ms = 1e3 * np.array(skipped)
    print(
        f"  a scan without a filter step (robot still): p50 {np.percentile(skipped_ms, 50):.3f} ms   "
        f"p99 {np.percentile(skipped_ms, 99):.3f} ms"
    )


def ros_latency(cloud: bool) -> None:
    from tests.ros.harness import Replayer, fake_vlm, ros_master, ros_missing, start_node, tiny_lab

    why = ros_missing()
    if why is not None:
        print(f"--ros: ROS 1 not available ({why}); run `make system-deps`")
        return
    import rospy

    from vlmgloc.data import Dataset

    with tempfile.TemporaryDirectory(prefix="bench_live_") as tmp:
        root = Path(tmp)
        started = time.perf_counter()
        dataset = tiny_lab(root / "lab")
        frames = Dataset.open(dataset).sequence("test_00").load()
        print(
            f"\nscan-to-TF through `vlmgloc ros1` (tiny lab built in {time.perf_counter() - started:.0f} s, "
            f"{len(frames)} scans at 2x real time, particle_cloud {'subscribed' if cloud else 'not subscribed'})"
        )
        with ros_master(root / "home") as env, fake_vlm(frames, "lab") as vlm:
            os.environ.update(
                {k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME", "ROS_HOME", "ROS_LOG_DIR")}
            )
            node = start_node(env, dataset, vlm.url, {"transform_tolerance": 0.5}, root / "node.log")
            try:
                rospy.init_node("bench_live", anonymous=True, disable_signals=True)
                replayer = Replayer(0.5, cloud=cloud)
                rospy.wait_for_service("global_localization", timeout=120.0)
                replayer.wait_connected()
                dt = np.diff([f.t for f in frames], prepend=frames[0].t)
                for i, frame in enumerate(frames):
                    time.sleep(dt[i] / 2.0)
                    replayer.publish_frame(i, frame, frame.t)
                time.sleep(2.0)
                latency_ms = 1e3 * replayer.latencies_s()
            finally:
                node.terminate()
                node.wait(20)
        print(
            f"  {len(latency_ms)} of {len(frames)} scans answered; latency p50 {np.percentile(latency_ms, 50):.1f} ms"
            f"   p99 {np.percentile(latency_ms, 99):.1f} ms   max {latency_ms.max():.1f} ms; VLM requests {vlm.hits}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=600, help="scans in the overhead run")
    parser.add_argument("--ros", action="store_true", help="also measure scan-to-TF through a ROS 1 node")
    parser.add_argument("--no-cloud", action="store_true", help="--ros: nobody subscribes to particle_cloud")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    overhead(args.frames)
    if args.ros:
        ros_latency(cloud=not args.no_cloud)


if __name__ == "__main__":
    main()
