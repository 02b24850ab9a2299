"""vlmgloc where amcl runs, on a real master: `roslaunch vlmgloc vlmgloc.launch` in sim time, the scan
remapped to /base_scan, the map from the latched map topic, and `rosbag play --clock` of a ROS 1 bag of
the tiny lab; a tf2 listener (tests/ros/probe.py, its own process) checks map -> base_link against
ground truth, then global_localization, initialpose and SIGINT. Every wait is on a condition."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import xmlrpc.client
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.ros.harness import REPO, with_frame_images, write_input_bag
from vlmgloc.commands.ros1 import LAUNCH_PACKAGE
from vlmgloc.data import Dataset

pytest.importorskip("rosbags")

OFFSET_S = 1000.0  # bag time starts here: ROS time 0 means "no time yet" to rospy and tf2
SCAN_TOPIC = "/base_scan"
TOLERANCE_S = 0.2


class Process:
    """A subprocess whose stdout lines are collected by a thread; waits are on what it printed."""

    def __init__(self, command: list[str], env: dict[str, str], log: Path, stdin: bool = False):
        self.log = log
        self.lines: list[str] = []
        self._changed = threading.Condition()
        self.proc = subprocess.Popen(
            command,
            env=env,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        with self.log.open("w") as out:
            for line in self.proc.stdout:
                out.write(line)
                out.flush()
                with self._changed:
                    self.lines.append(line.rstrip("\n"))
                    self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def wait_line(self, matches: Any, timeout_s: float, what: str) -> Any:
        """The first line for which ``matches(line)`` is truthy (its value), waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._changed:
            while True:
                for line in self.lines[seen:]:
                    found = matches(line)
                    if found:
                        return found
                seen = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    tail = "\n".join(self.lines[-40:])
                    raise AssertionError(f"timed out waiting for {what}; output of {self.log.name}:\n{tail}")
                self._changed.wait(min(left, 1.0))

    def text(self) -> str:
        with self._changed:
            return "\n".join(self.lines)

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 30.0) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self._reader.join(10)
        return self.proc.returncode


class Probe(Process):
    """tests/ros/probe.py: the map server, the tf2 listener and the commands."""

    def events(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in map(_event, self.text().splitlines()) if e and e.get("event") == kind]

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_event(self, kind: str, timeout_s: float, after: int = 0, check: Any = None) -> dict[str, Any]:
        """The first ``kind`` event beyond the first ``after`` of its kind (and passing ``check``)."""
        count = [0]

        def matches(line: str) -> Any:
            event = _event(line)
            if not event or event.get("event") != kind:
                return None
            count[0] += 1
            return event if count[0] > after and (check is None or check(event)) else None

        return self.wait_line(matches, timeout_s, f"a '{kind}' event from the probe")

    def lookup(self, timeout_s: float = 60.0) -> list[list[float]]:
        """``[stamp, x, y, yaw]`` of map -> base_link at every scan stamp the tf2 buffer can answer."""
        before = len(self.events("lookup"))
        self.send("lookup map base_link")
        return self.wait_event("lookup", timeout_s, after=before)["found"]


def _event(line: str) -> dict[str, Any] | None:
    if not line.startswith("{"):
        return None
    try:
        return json.loads(line)
    except ValueError:
        return None


def wait_for_service(env: dict[str, str], service: str, process: Process, timeout_s: float) -> None:
    master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
    deadline = time.monotonic() + timeout_s
    while master.lookupService("/test", service)[0] != 1:
        if time.monotonic() > deadline or process.proc.poll() is not None:
            raise AssertionError(f"no {service} within {timeout_s:.0f} s; node output:\n{process.text()[-4000:]}")
        time.sleep(0.2)


@contextlib.contextmanager
def playing(env: dict[str, str], bag: Path, log: Path) -> Iterator[Process]:
    """`rosbag play --clock --keep-alive` of ``bag`` (it waits for the node's subscribers first), stopped
    when the block ends. rosbag play without --keep-alive exits as soon as it has written its last message,
    and the messages still queued on its connections then go with it: the block waits for the node to
    answer the last scan while the player is alive, so a missing answer is the node's, not the player's."""
    player = Process(["rosbag", "play", "--clock", "--wait-for-subscribers", "--keep-alive", str(bag)], env, log)
    try:
        yield player
        assert player.proc.poll() is None, f"rosbag play ended by itself:\n{player.text()}"
    finally:
        player.stop()


def node_without_vlm(dataset: Path, ros_args: list[str], env: dict[str, str], log: Path) -> Process:
    """``vlmgloc ros1 --dataset DATASET --vlm none`` with ROS arguments (``_param:=``, ``__name:=`` ...)."""
    return Process(
        [sys.executable, "-m", "vlmgloc.cli", "ros1", "--dataset", str(dataset), "--vlm", "none", *ros_args], env, log
    )


def answered(probe: Probe, t: float) -> None:
    """Wait until the node answered the scan of frame time ``t`` (its vlmgloc/status line)."""
    probe.wait_event("status", 60.0, check=lambda e: e["stamp"] >= t + OFFSET_S - 1e-3)


def errors_against_truth(found: list[list[float]], truth: dict[float, Any]) -> list[tuple[float, float]]:
    out = []
    for stamp, x, y, _ in found:
        gt = truth.get(round(stamp - OFFSET_S, 3))
        if gt is not None:
            out.append((stamp - OFFSET_S, math.hypot(x - gt[0], y - gt[1])))
    return out


@pytest.fixture(scope="module")
def lab(tiny_lab_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return with_frame_images(tiny_lab_dataset, tmp_path_factory.mktemp("launch") / "lab")


def _env(ros_env: dict[str, str]) -> dict[str, str]:
    missing = [tool for tool in ("roslaunch", "rosbag") if shutil.which(tool) is None]
    if missing:
        message = f"ROS 1 is not complete here ({', '.join(missing)} not found): run `make system-deps`"
        if os.environ.get("CI"):
            pytest.fail(message + " (CI must run the ROS tests)")
        pytest.skip(message)
    env = dict(ros_env)
    env.update(
        ROS_PACKAGE_PATH=":".join(p for p in (str(LAUNCH_PACKAGE), env.get("ROS_PACKAGE_PATH")) if p),
        VLMGLOC_PYTHON=sys.executable,
        PYTHONPATH=f"{REPO}:{REPO / 'src'}",
        HF_HUB_OFFLINE="1",
    )
    return env


@pytest.mark.slow
def test_roslaunch_rosbag_play_clock_tf2(ros_env, lab: Path, tmp_path: Path):
    env = _env(ros_env)
    frames = Dataset.open(lab).sequence("test_00").load()
    truth = {round(f.t, 3): f.gt for f in frames}
    n_a, n_b = int(0.6 * len(frames)), int(0.6 * len(frames)) + 10
    bags = {
        name: write_input_bag(
            tmp_path / f"{name}.bag",
            part,
            "ros1",
            scan_topic=SCAN_TOPIC,
            with_tf=True,
            time_offset_s=OFFSET_S,
            first_index=first,
        )
        for name, part, first in (("a", frames[:n_a], 0), ("b", frames[n_a:n_b], n_a), ("c", frames[n_b:], n_b))
    }
    # This test is of the ROS plumbing (sim time, the bag, tf2, the services); the confidence rules are
    # tested offline and deterministically. The tiny lab's rooms are look-alikes to one scan, so the
    # look-alike check may withdraw `converged` for seconds mid-run, depending on how the live core's
    # steps fall in wall time; map -> odom then holds still while odometry carries base_link, and the
    # simulator's odometry drifts 0.7 m in 5 s. With the check off the run is the one this test was
    # written against.
    plumbing_config = tmp_path / "plumbing.yaml"
    plumbing_config.write_text("estimate:\n  lookalike_check: false\n")
    master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
    master.setParam("/test", "/use_sim_time", True)
    probe = Probe(
        [sys.executable, str(REPO / "tests" / "ros" / "probe.py"), str(lab), SCAN_TOPIC],
        env,
        tmp_path / "probe.log",
        stdin=True,
    )
    launch = Process(
        [
            "roslaunch",
            "vlmgloc",
            "vlmgloc.launch",
            f"dataset:={lab}",
            f"scan_topic:={SCAN_TOPIC}",
            "map_source:=topic",
            "use_sim_time:=true",
            f"transform_tolerance:={TOLERANCE_S}",
            f"args:=--preset lab --config {plumbing_config}",
        ],
        env,
        tmp_path / "roslaunch.log",
    )
    try:
        probe.wait_event("ready", 60.0)
        wait_for_service(env, "/global_localization", launch, 180.0)
        launch.wait_line(lambda line: "is the dataset's grid" in line, 10.0, "the map-topic check")
        # said at start, loudly (the node logs it just after advertising its services: wait for it)
        launch.wait_line(lambda line: "--vlm replay: VLM answers come from" in line, 10.0, "the replay start line")

        with playing(env, bags["a"], tmp_path / "play_a.log"):
            answered(probe, frames[n_a - 1].t)
        settled = frames[0].t + 0.5 * (frames[n_a - 1].t - frames[0].t)
        errors = errors_against_truth(probe.lookup(), truth)
        tail = [e for s, e in errors if s >= settled]
        trace = ", ".join(f"{s:.1f}:{e:.2f}" for s, e in errors)
        assert len(tail) > 15 and max(tail) < 0.5, f"map -> base_link error (stamp:metres) {trace}"
        poses, clouds = probe.events("amcl_pose"), probe.events("particlecloud")
        assert poses and all(p["frame"] == "map" and p["cov_xx"] > 0 for p in poses)
        assert clouds and clouds[-1]["frame"] == "map" and clouds[-1]["n"] > 0
        assert "converged" in [e["data"] for e in probe.events("state")]
        statuses = [e for e in probe.events("status") if "state" in e]
        assert statuses and all(
            (e["withheld"] is None) == (e["state"] == "converged") for e in statuses if e["updated"]
        )

        states_before = len(probe.events("state"))
        probe.send("global_localization")
        probe.wait_event("state", 10.0, after=states_before, check=lambda e: e["data"] == "searching")
        with playing(env, bags["b"], tmp_path / "play_b.log"):
            spread = probe.wait_event(
                "particlecloud", 30.0, check=lambda e: e["stamp"] >= frames[n_a].t + OFFSET_S - 1e-3
            )
            answered(probe, frames[n_b - 1].t)
        # spread over the map again: the first cloud of the new bag may already hold the proposal's seeds
        # (a fast replay answer), so it is compared with the converged cloud before, not a fixed width
        converged_std = clouds[-1]["std"]
        assert spread["std"] > max(1.0, 5.0 * converged_std), (spread, converged_std)

        robot = frames[n_b - 1].gt  # where the robot stands now, as a user clicks it in rviz
        probe.send(f"initialpose {robot[0]} {robot[1]} {robot[2]}")
        launch.wait_line(lambda line: "initial pose set" in line, 10.0, "the node taking the initial pose")
        with playing(env, bags["c"], tmp_path / "play_c.log"):
            answered(probe, frames[-1].t)
        errors = errors_against_truth(probe.lookup(), truth)
        after = [e for s, e in errors if s >= frames[n_b].t + TOLERANCE_S]
        assert len(after) > 10 and max(after) < 0.5, f"after the initial pose: {after}"
    finally:
        code = launch.stop(signal.SIGINT, 40.0)
        probe.send("quit")
        probe.stop(signal.SIGINT, 20.0)
    text = launch.text()
    assert code == 0 and "Traceback" not in text and "has died" not in text, text[-4000:]


def test_a_map_of_another_grid_is_refused(ros_env, lab: Path, tmp_path: Path):
    """The node started by hand with ROS arguments (a namespace, its log file, private parameters naming a
    relative map topic): a grid whose origin is 0.5 m off is refused with a message and exit code 1."""
    env = _env(ros_env)
    probe = Probe(
        [
            sys.executable,
            str(REPO / "tests" / "ros" / "probe.py"),
            str(lab),
            SCAN_TOPIC,
            "--shifted-topic",
            "/robot/shifted_map",
        ],
        env,
        tmp_path / "probe.log",
        stdin=True,
    )
    try:
        probe.wait_event("ready", 60.0)
        node = node_without_vlm(
            lab,
            [
                "_map_source:=topic",
                "_map_topic:=shifted_map",  # relative: resolved in the namespace
                "__ns:=/robot",
                "__name:=vlmgloc_refused",
                f"__log:={tmp_path / 'rospy.log'}",
            ],
            env,
            tmp_path / "node.log",
        )
        code = node.proc.wait(180)
        node.stop()
    finally:
        probe.send("quit")
        probe.stop(signal.SIGINT, 20.0)
    text = " ".join(node.text().split())
    assert code == 1, text
    assert "the map from topic /robot/shifted_map is not the grid the semantic map was built on" in text, text
    assert "origin (" in text and (tmp_path / "rospy.log").is_file()
    assert "Traceback" not in text


def test_the_map_from_the_static_map_service(ros_env, lab: Path, tmp_path: Path):
    """amcl's other way: `use_map_topic: false` asks the static_map service; the dataset's grid passes the
    check, the node comes up and stops cleanly on SIGINT."""
    env = _env(ros_env)
    probe = Probe(
        [sys.executable, str(REPO / "tests" / "ros" / "probe.py"), str(lab), SCAN_TOPIC, "--service", "/static_map"],
        env,
        tmp_path / "probe.log",
        stdin=True,
    )
    node = None
    try:
        probe.wait_event("ready", 60.0)
        node = node_without_vlm(
            lab,
            ["_use_map_topic:=false", "__name:=vlmgloc_service"],
            env,
            tmp_path / "node.log",
        )
        node.wait_line(lambda line: "the map from service /static_map is the dataset's grid" in line, 180.0, "the map")
        node.wait_line(lambda line: "vlmgloc ready" in line, 60.0, "the node ready")
    finally:
        code = node.stop(signal.SIGINT, 30.0) if node is not None else None
        probe.send("quit")
        probe.stop(signal.SIGINT, 20.0)
    assert code == 0 and "Traceback" not in node.text(), node.text()
