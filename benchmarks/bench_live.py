"""Live-core overhead per scan and, with ``--ros``, scan-to-TF latency through a real ROS 1 node.

Overhead: what ``LiveLocalizer.on_scan`` costs beyond the filter step itself (odometry
interpolation, the VLM queue, the update decision, the mode covariance, map->odom, the LivePose),
at a fixed 1500 particles on bench_filter's 40 m x 30 m world and 600-frame drive (60 of 360 beams,
odometry at twice the scan rate, a semantic observation every 5th scan, no VLM call: observations
are precomputed). CPU time of this process, one thread.

``--ros``: rosmaster + ``vlmgloc ros1`` + a replay of the tiny simulated lab of the ROS tests (images
answered by a loopback fake VLM) at 2x real time, once with nobody on ``particlecloud`` and once with
a subscriber (a fresh node each). Scan-to-TF latency is wall time from publishing a scan to receiving
the map -> odom TF that answers it, so it includes rospy serialization and the loopback network in
both directions; node overhead per scan is the node's own callback time beyond the filter step
(``node_ms - filter_ms`` of its ``vlmgloc/status`` line: message conversion, the live core's
bookkeeping, TF, pose, handing the cloud to its publisher thread). Needs ROS 1 (``make system-deps``).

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


def ros_latency() -> None:
    from tests.fixtures.worlds import ros_lab
    from tests.ros.harness import ros_master, ros_missing

    why = ros_missing()
    if why is not None:
        print(f"--ros: ROS 1 not available ({why}); run `make system-deps`")
        return
    import rospy

    from vlmgloc.data import Dataset

    with tempfile.TemporaryDirectory(prefix="bench_live_") as tmp:
        root = Path(tmp)
        started = time.perf_counter()
        dataset = ros_lab(root / "lab")
        frames = Dataset.open(dataset).sequence("test_00").load()
        print(
            f"\nthrough `vlmgloc ros1` (tiny lab built in {time.perf_counter() - started:.0f} s, "
            f"{len(frames)} scans at 2x real time, lock-step, a fresh node per row)"
        )
        with ros_master(root / "home") as env:
            os.environ.update(
                {k: env[k] for k in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME", "ROS_HOME", "ROS_LOG_DIR")}
            )
            rospy.init_node("bench_live", anonymous=True, disable_signals=True)
            for cloud in (False, True):
                _one_node(env, dataset, frames, root / f"node_{int(cloud)}.log", cloud)


def _one_node(env: dict[str, str], dataset: Path, frames: list, log: Path, cloud: bool) -> None:
    import rospy

    from tests.ros.harness import Replayer, fake_vlm, start_node

    with fake_vlm(frames, "lab") as vlm:
        node = start_node(env, dataset, vlm.url, {"transform_tolerance": 0.5}, log)
        replayer = Replayer(0.5, cloud=cloud)
        try:
            rospy.wait_for_service("global_localization", timeout=120.0)
            replayer.wait_connected()
            dt = np.diff([f.t for f in frames], prepend=frames[0].t)
            for i, frame in enumerate(frames):
                time.sleep(dt[i] / 2.0)
                replayer.publish_frame(i, frame, frame.t)
            time.sleep(2.0)
            latency_ms = 1e3 * replayer.latencies_s()
            answered = [s for s in replayer.status if s.get("node_ms") is not None]
            overhead_ms = np.array([s["node_ms"] - s["filter_ms"] for s in answered[10:]])  # past numba compiling
        finally:
            replayer.close()
            node.terminate()
            node.wait(20)
    who = f"particlecloud {'subscribed' if cloud else 'not subscribed'}"
    print(
        f"  {who:29s} scan-to-TF p50 {np.percentile(latency_ms, 50):5.1f} ms  p99 {np.percentile(latency_ms, 99):5.1f} ms"
        f"  ({len(latency_ms)}/{len(frames)} answered);  node overhead per scan p50 "
        f"{np.percentile(overhead_ms, 50):.2f} ms  p99 {np.percentile(overhead_ms, 99):.2f} ms ({len(overhead_ms)} scans);"
        f"  clouds received {len(replayer.clouds)}; load {os.getloadavg()[0]:.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=600, help="scans in the overhead run")
    parser.add_argument("--ros", action="store_true", help="also measure scan-to-TF through a ROS 1 node")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    overhead(args.frames)
    if args.ros:
        ros_latency()


if __name__ == "__main__":
    main()
