"""import-bag on a generated TurtleBot-like bag, imported with no topic flags, then localized with AMCL.

The bag (ROS2 MCAP with zstd chunks by default, or ROS1 / sqlite3): a small simulated lab world (its
occupancy map and a test trajectory from ``vlmgloc.sim``), a 10 Hz compressed camera, a 5 Hz 270 deg
lidar mounted 0.10 m ahead of ``base_link`` (phase-shifted from the camera, 5 ms jitter, raycast in the
true map from the laser's pose), 20 Hz ``/odom`` with the simulator's drifting odometry, ``/tf``
(odom -> base_link) and ``/tf_static`` (base_link -> laser, base_link -> camera_link -> optical frame).

Printed: frames kept by the import vs an independent rate-aware pairing (each image with the nearest
scan within half the slower period) and vs the old fixed 50 ms tolerance; then AMCL from a uniform
start (``preset("lab")``) on the imported frames over several seeds: the share of frames within 0.7 m
of the truth after the first convergence (0.7 m and pi/4), with the scans as imported (mounts from
``/tf_static`` plus the motion between scan and image stamps) and with those mounts stripped (what the
importer did before: beams from ``base_link``).

    .venv/bin/python benchmarks/bench_import_bag.py [--seconds 120] [--seeds 5] [--format mcap]
"""

from __future__ import annotations

import argparse
import io
import math
import tempfile
import time
from pathlib import Path

import numpy as np

LIDAR_X = 0.10
CAMERA_HZ, LIDAR_HZ, ODOM_HZ = 10.0, 5.0, 20.0


def simulated_truth(seconds: float, seed: int):
    """(occupancy map, times at 20 Hz, true poses, drifting odometry) of one simulated lab traversal."""
    from vlmgloc.sim.config import default_sim_config
    from vlmgloc.sim.simulate import make_world, plan_test, stream

    cfg = default_sim_config(
        "lab",
        frame_rate_hz=ODOM_HZ,
        test_duration_s=(seconds, seconds),
        test_motion={"heading_wobble_deg": 0.0},
        lab={
            "width_m": 16.0,
            "height_m": 12.0,
            "n_rooms": 2,
            "n_cubicle_blocks": 1,
            "corridor_y_m": 6.0,
            "cubicles_per_column": 2,
        },
    )
    world = make_world(cfg, stream(seed, 0))
    plan = plan_test(world, cfg, stream(seed, 1))
    return world.occupancy(), plan.times - plan.times[0], plan.gt, plan.odom


def interpolate(times, poses, query):
    theta = np.unwrap(poses[:, 2])
    return np.column_stack(
        [np.interp(query, times, poses[:, 0]), np.interp(query, times, poses[:, 1]), np.interp(query, times, theta)]
    )


def write_turtlebot_bag(path: Path, storage: str, occupancy, times, gt, odom, rng: np.random.Generator) -> Path:
    from PIL import Image
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from vlmgloc.geometry import se2_compose, wrap_angle, yaw_to_quaternion

    ros1 = storage == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = store.types
    t0 = 1_700_000_000.0

    def header(t, frame):
        sec = int(math.floor(t0 + t))
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t0 + t - sec) * 1e9)) % 1_000_000_000)
        return T["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id=frame)

    def quat(yaw, q=None):
        q = yaw_to_quaternion(yaw) if q is None else q
        return T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def transform(t, parent, child, x, y, z, q):
        tr = T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z), rotation=q)
        return T["geometry_msgs/msg/TransformStamped"](header=header(t, parent), child_frame_id=child, transform=tr)

    items = []
    items.append(
        (
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            0.0,
            T["tf2_msgs/msg/TFMessage"](
                transforms=[
                    transform(0.0, "base_link", "laser", LIDAR_X, 0.0, 0.18, quat(0.0)),
                    transform(0.0, "base_link", "camera_link", 0.03, 0.0, 0.25, quat(0.0)),
                    transform(
                        0.0, "camera_link", "camera_optical_frame", 0.0, 0.0, 0.0, quat(0.0, (-0.5, 0.5, -0.5, 0.5))
                    ),
                ]
            ),
        )
    )
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    cov = np.zeros(36)
    for t, (x, y, yaw) in zip(times, odom):
        point = T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
        pose = T["geometry_msgs/msg/Pose"](position=point, orientation=quat(yaw))
        msg = T["nav_msgs/msg/Odometry"](
            header=header(t, "odom"),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=cov
            ),
        )
        items.append(("/odom", "nav_msgs/msg/Odometry", t + 0.003, msg))
        items.append(
            (
                "/tf",
                "tf2_msgs/msg/TFMessage",
                t + 0.003,
                T["tf2_msgs/msg/TFMessage"](transforms=[transform(t, "odom", "base_link", x, y, 0.0, quat(yaw))]),
            )
        )
    width, height, fx = 64, 48, 40.0
    buffer = io.BytesIO()
    Image.fromarray(np.full((height, width, 3), 128, np.uint8)).save(buffer, format="JPEG")
    jpeg = np.frombuffer(buffer.getvalue(), np.uint8)
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    k = np.array([fx, 0, width / 2 - 0.5, 0, fx, height / 2 - 0.5, 0, 0, 1.0])
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    camera_times = np.arange(times[0], times[-1], 1.0 / CAMERA_HZ)
    for t in camera_times:
        items.append(
            (
                "/camera/image_raw/compressed",
                "sensor_msgs/msg/CompressedImage",
                t + 0.02,
                T["sensor_msgs/msg/CompressedImage"](
                    header=header(t, "camera_optical_frame"), format="jpeg", data=jpeg
                ),
            )
        )
        items.append(
            (
                "/camera/camera_info",
                "sensor_msgs/msg/CameraInfo",
                t + 0.02,
                T["sensor_msgs/msg/CameraInfo"](
                    header=header(t, "camera_optical_frame"),
                    height=height,
                    width=width,
                    distortion_model="plumb_bob",
                    binning_x=0,
                    binning_y=0,
                    roi=roi,
                    **dict(zip(names, (np.zeros(5), k, np.eye(3).ravel(), np.zeros(12)))),
                ),
            )
        )
    angles = np.radians(np.arange(-135.0, 135.0 + 1e-9, 1.0))
    lidar_times = np.arange(times[0] + 0.037, times[-1], 1.0 / LIDAR_HZ) + rng.uniform(-0.005, 0.005)
    lidar_times = lidar_times[(lidar_times > times[0]) & (lidar_times < times[-1])]
    truth = interpolate(times, gt, lidar_times)
    truth[:, 2] = wrap_angle(truth[:, 2])
    laser = se2_compose(truth, np.array([LIDAR_X, 0.0, 0.0]))
    ranges = occupancy.raycast(laser, angles, 10.0) + rng.normal(0.0, 0.01, (len(laser), len(angles)))
    ranges[ranges >= 9.99] = np.inf
    for t, r in zip(lidar_times, ranges):
        items.append(
            (
                "/scan",
                "sensor_msgs/msg/LaserScan",
                t + 0.008,
                T["sensor_msgs/msg/LaserScan"](
                    header=header(t, "laser"),
                    angle_min=float(angles[0]),
                    angle_max=float(angles[-1]),
                    angle_increment=float(angles[1] - angles[0]),
                    time_increment=0.0,
                    scan_time=0.2,
                    range_min=0.12,
                    range_max=10.0,
                    ranges=r.astype(np.float32),
                    intensities=np.zeros(0, np.float32),
                ),
            )
        )
    items.sort(key=lambda item: item[2])
    if ros1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path.with_suffix(".bag"))
        path = path.with_suffix(".bag")
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        if storage == "mcap":
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connections = {}
        for topic, msgtype, t, msg in items:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            raw = store.serialize_ros1(msg, msgtype) if ros1 else store.serialize_cdr(msg, msgtype)
            writer.write(connections[topic], int(round((t0 + t) * 1e9)), raw)
    return path, t0, camera_times, lidar_times


def rate_aware_pairs(camera_times, lidar_times, odom_times) -> int:
    """Images with a scan within half the slower period and odometry around them (computed here, independently)."""
    tol = 0.5 / min(CAMERA_HZ, LIDAR_HZ)
    nearest = np.abs(camera_times[:, None] - lidar_times[None, :]).min(axis=1)
    covered = (camera_times >= odom_times[0]) & (camera_times <= odom_times[-1])
    return int(((nearest <= tol + 1e-9) & covered).sum())


VARIANTS = {
    "as imported": "laser mount + the robot's motion between scan and image stamps",
    "laser mount only": "extrinsics.laser, no motion compensation",
    "mounts stripped": "beams from base_link, as the importer did before",
}


def localize(occupancy, frames, truth, seed: int, variant: str, laser: tuple[float, float, float]):
    """AMCL (preset lab) from a uniform start: (share within 0.7 m after the first convergence, median error)."""
    from vlmgloc.config import preset
    from vlmgloc.eval.metrics import pose_errors
    from vlmgloc.live import LiveLocalizer, LiveParams
    from vlmgloc.pipeline import replay_frames

    if variant != "as imported":
        mount = laser if variant == "laser mount only" else None
        frames = [
            f if f.scan is None else f.model_copy(update={"scan": f.scan.model_copy(update={"mount": mount})})
            for f in frames
        ]
    live = LiveLocalizer(occupancy, None, preset("lab"), params=LiveParams(method="amcl"), seed=seed)
    estimates = replay_frames(live, frames).estimates  # the live core's loop: nav2's update_min_d / _a gate
    trans, rot = pose_errors(estimates, truth)
    converged = np.flatnonzero((trans < 0.7) & (rot < math.pi / 4))
    if not len(converged):
        return None
    after = trans[converged[0] :]
    return float(np.mean(np.nan_to_num(after, nan=np.inf) < 0.7)), float(np.nanmedian(after))


def alignment_bias(occupancy, frames, truth, variant: str, laser, n_frames: int = 60) -> tuple[float, float]:
    """Mean distance (m) and mean |heading| offset (rad) of the best-scoring pose from the truth, over a grid
    of +-0.2 m / +-0.1 rad around it (likelihood field, lab preset): a scan placed right scores best at the truth."""
    from vlmgloc.config import preset
    from vlmgloc.filter.range_model import LikelihoodField, PreparedScan

    field = LikelihoodField(occupancy, preset("lab").range_model)
    steps = np.arange(-0.2, 0.2 + 1e-9, 0.01)
    turns = np.arange(-0.1, 0.1 + 1e-9, 0.01)
    dx, dy, dth = (g.ravel() for g in np.meshgrid(steps, steps, turns, indexing="ij"))
    picks = np.linspace(0, len(frames) - 1, n_frames).astype(int)
    offsets, headings = [], []
    for i in picks:
        scan = frames[i].scan
        if variant != "as imported":
            scan = scan.model_copy(update={"mount": laser if variant == "laser mount only" else None})
        prepared = PreparedScan.from_scan(scan)
        x, y, th = truth[i]
        poses = np.column_stack([x + dx, y + dy, th + dth])
        best = int(np.argmax(field.evaluate(poses, prepared).log_likelihood))
        offsets.append(math.hypot(dx[best], dy[best]))
        headings.append(abs(dth[best]))
    return float(np.mean(offsets)), float(np.mean(headings))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--world-seed", type=int, default=0)
    parser.add_argument("--format", choices=("mcap", "sqlite3", "ros1"), default="mcap")
    args = parser.parse_args()

    from vlmgloc.data import Dataset
    from vlmgloc.data.rosbag import BagImportOptions, import_bag
    from vlmgloc.maps import save_map

    occupancy, times, gt, odom = simulated_truth(args.seconds, args.world_seed)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        started = time.perf_counter()
        bag, t0, camera_times, lidar_times = write_turtlebot_bag(
            tmp / "turtlebot", args.format, occupancy, times, gt, odom, np.random.default_rng(args.world_seed)
        )
        written_s = time.perf_counter() - started
        map_yaml = save_map(occupancy, tmp / "map.yaml")
        started = time.perf_counter()
        summary = import_bag([bag], map_yaml, tmp / "ds")
        import_s = time.perf_counter() - started
        fixed = import_bag([bag], map_yaml, tmp / "fixed", options=BagImportOptions(sync_tolerance_s=0.05))
        frames = Dataset.open(tmp / "ds").sequence(summary.sequence).load()
    expected = rate_aware_pairs(camera_times, lidar_times, times)
    print(
        f"bag: {args.format}, {args.seconds:.0f} s, {len(camera_times)} images, {len(lidar_times)} scans, "
        f"{len(times)} odometry messages (written in {written_s:.1f} s)"
    )
    for line in summary.lines():
        print("  " + line)
    print(
        f"frames kept: {summary.written} (import, no topic flags, {import_s:.1f} s) vs {expected} (rate-aware "
        f"pairing computed independently) vs {fixed.written} (fixed 50 ms tolerance); frames lost to sync that "
        f"the pairing keeps: {max(0, expected - summary.written)}"
    )
    truth = interpolate(times, gt, np.array([f.t for f in frames]) - t0)
    laser = summary.dataset.info.extrinsics.laser.planar()
    print("\nScan-to-map alignment: the best-scoring pose near the truth (60 frames, +-0.2 m / +-0.1 rad grid)")
    print("| scans | mean offset from the truth (m) | mean heading offset (rad) |")
    print("|---|---|---|")
    for variant in VARIANTS:
        offset, heading = alignment_bias(occupancy, frames, truth, variant, laser)
        print(f"| {variant} | {offset:.3f} | {heading:.3f} |")
    print(
        f"\nAMCL, preset lab, uniform start, seeds 0..{args.seeds - 1}: share of frames within 0.7 m after the "
        "first convergence / median translation error after it (m)"
    )
    print("| scans | what | converged runs | mean share | mean median error (m) | per seed |")
    print("|---|---|---|---|---|---|")
    for variant, what in VARIANTS.items():
        results = [localize(occupancy, frames, truth, seed, variant, laser) for seed in range(args.seeds)]
        done = [r for r in results if r is not None]
        per_seed = ", ".join("-" if r is None else f"{100 * r[0]:.0f} %/{r[1]:.2f}" for r in results)
        share = f"{100 * np.mean([r[0] for r in done]):.1f} %" if done else "-"
        error = f"{np.mean([r[1] for r in done]):.3f}" if done else "-"
        print(f"| {variant} | {what} | {len(done)} of {args.seeds} | {share} | {error} | {per_seed} |")


if __name__ == "__main__":
    main()
