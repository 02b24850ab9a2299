"""The Foxglove live view: a WebSocket client on 127.0.0.1 sees every channel and message; MCAP reads back."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")
mcap_reader = pytest.importorskip("mcap.reader")

from tests.viz.steps import JPEG, record, small_map  # noqa: E402
from vlmgloc.errors import VisualizationError  # noqa: E402
from vlmgloc.semantic.landmarks import Landmark  # noqa: E402
from vlmgloc.steps import StepRecord  # noqa: E402
from vlmgloc.viz.foxglove_live import TOPICS, FoxglovePublisher  # noqa: E402

LANDMARKS = [
    Landmark(0, 1.0, 1.5, "red fire extinguisher", "S", "extinguisher", 5),
    Landmark(1, 2.0, 2.0, "office chair", "QS", "chair", 3),
]


def protobuf_class(channel: dict):
    """The message class of an advertised protobuf channel, built from its FileDescriptorSet."""
    descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
    from google.protobuf import descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for proto in descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"])).file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def subscribed(publisher: FoxglovePublisher, timeout_s: float) -> None:
    """Return once the server has taken the client's subscription: every channel has a sink (a message
    logged before that reaches nobody); AssertionError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not all(channel.has_sinks() for channel in publisher.channels.values()):
        if time.monotonic() > deadline:
            raise AssertionError(f"the Foxglove server did not take the subscription within {timeout_s} s")
        await asyncio.sleep(0.005)  # yield to the server thread; the wait ends on the condition, not a time


async def watch(publisher: FoxglovePublisher, steps: list[StepRecord]) -> tuple[dict, dict]:
    """Connect, subscribe to every advertised channel, publish ``steps``; (channels by id, payloads by topic)."""
    async with websockets.connect(publisher.url, subprotocols=["foxglove.sdk.v1"], open_timeout=5) as ws:
        channels: dict[int, dict] = {}
        while len(channels) < len(TOPICS):
            message = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if message["op"] == "advertise":
                channels.update({c["id"]: c for c in message["channels"]})
        await ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": cid, "channelId": cid} for cid in channels]})
        )
        await subscribed(publisher, timeout_s=5.0)
        for step in steps:
            publisher.on_step(step)
        received: dict[str, list[tuple[int, bytes]]] = {}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(len(received.get(t, [])) < 1 for t in TOPICS):
            data = await asyncio.wait_for(ws.recv(), 5)
            if isinstance(data, bytes) and data[0] == 0x01:  # message data: opcode, subscription, log time, payload
                sub_id, log_time = struct.unpack_from("<IQ", data, 1)
                received.setdefault(channels[sub_id]["topic"], []).append((log_time, data[13:]))
        return channels, received


def test_client_gets_every_channel_and_a_message_of_each_schema() -> None:
    publisher = FoxglovePublisher(small_map(), LANDMARKS, port=0)
    try:
        channels, received = asyncio.run(watch(publisher, [record(0, 2.0), record(1, 2.1)]))
    finally:
        publisher.close()
    assert {c["topic"]: c["schemaName"] for c in channels.values()} == TOPICS
    assert set(received) == set(TOPICS)
    by_topic = {c["topic"]: c for c in channels.values()}
    assert received["/estimate"][0][0] == 2_000_000_000  # log time = data time in ns
    pose = protobuf_class(by_topic["/estimate"]).FromString(received["/estimate"][0][1])
    assert (pose.frame_id, pose.pose.position.x, pose.pose.position.y) == ("map", 1.5, 1.5)
    assert pose.pose.orientation.z == pytest.approx(np.sin(0.15))
    log = protobuf_class(by_topic["/vlm"]).FromString(received["/vlm"][0][1])
    assert "red fire extinguisher; office chair" in log.message and "latency 1.25 s" in log.message
    grid = protobuf_class(by_topic["/map"]).FromString(received["/map"][0][1])
    assert grid.column_count == 40 and len(grid.data) == 30 * 40 * 4 and grid.pose.position.x == -1.0
    cells = np.frombuffer(grid.data, dtype=np.uint8).reshape(30, 40, 4)
    assert tuple(cells[0, 5, :3]) == (38, 38, 38) and tuple(cells[5, 5, :3]) == (255, 255, 255)
    cloud = protobuf_class(by_topic["/particles"]).FromString(received["/particles"][0][1])
    points = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 5)
    assert len(points) == 200 and [f.name for f in cloud.fields] == ["x", "y", "z", "theta", "weight"]
    assert np.allclose(points[:, :2], record(0, 2.0).particles[:, :2], atol=1e-5)
    scan = protobuf_class(by_topic["/scan"]).FromString(received["/scan"][0][1])
    xy = np.frombuffer(scan.data, dtype="<f4").reshape(-1, 3)[:, :2]
    c, s = np.cos(0.3), np.sin(0.3)  # robot at (1.5, 1.5, 0.3): (1, 0) and (0, 2) moved into the map
    assert np.allclose(xy, [[1.5 + c, 1.5 + s], [1.5 - 2 * s, 1.5 + 2 * c]], atol=1e-5)
    scene = protobuf_class(by_topic["/landmarks"]).FromString(received["/landmarks"][0][1])
    assert [e.id for e in scene.entities] == ["landmark-0", "landmark-1"]
    assert "red fire extinguisher" in scene.entities[0].texts[0].text
    image = protobuf_class(by_topic["/camera/image"]).FromString(received["/camera/image"][0][1])
    assert image.format == "jpeg" and image.data == JPEG


def test_mcap_holds_every_channel_with_monotonic_log_times(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    with FoxglovePublisher(small_map(), LANDMARKS, port=None, record=out, static_every=2) as publisher:
        for i in range(5):
            publisher.on_step(record(i, 10.0 + 0.5 * i, text="a chair" if i % 2 == 0 else None))
        assert not out.exists()  # written beside, renamed when finished
    counts: dict[str, int] = {}
    times = []
    with out.open("rb") as handle:
        for schema, channel, message in mcap_reader.make_reader(handle).iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert schema.name == TOPICS[channel.topic]
            times.append(message.log_time)
    assert set(counts) == set(TOPICS)
    assert counts["/estimate"] == 5 and counts["/map"] == 3 and counts["/vlm"] == 3  # map at steps 0, 2, 4
    assert times == sorted(times) and times[0] == 10_000_000_000 and times[-1] == 12_000_000_000
    assert not (tmp_path / "run.mcap.partial").exists()


def test_the_localize_command_records_an_mcap_of_the_run(localized_run) -> None:
    with localized_run.mcap.open("rb") as handle:
        reader = mcap_reader.make_reader(handle)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
    # the simulated lab has no camera images on disk; the MCAP writer records a channel with its first message
    assert topics == set(TOPICS) - {"/camera/image"}
    assert counts["/particles"] == counts["/ground_truth"] > 50 and counts["/vlm"] >= 1 and counts["/landmarks"] >= 1
    assert times == sorted(times)


def test_pacing_follows_data_time_and_bad_setups_are_clear_errors(tmp_path: Path) -> None:
    with FoxglovePublisher(small_map(), port=None, record=tmp_path / "paced.mcap", speed=4.0) as publisher:
        started = time.monotonic()
        for i in range(3):
            publisher.on_step(record(i, 0.4 * i))  # 0.8 s of data at 4x: at least 0.2 s of wall time
        assert time.monotonic() - started >= 0.19
    with pytest.raises(VisualizationError, match="port to serve on or an MCAP file"):
        FoxglovePublisher(small_map(), port=None)
    with pytest.raises(VisualizationError, match="speed"):
        FoxglovePublisher(small_map(), port=None, record=tmp_path / "x.mcap", speed=-1)
    first = FoxglovePublisher(small_map(), port=0)
    try:
        with pytest.raises(VisualizationError, match="cannot start the Foxglove server"):
            FoxglovePublisher(small_map(), port=first.port, record=tmp_path / "busy.mcap")
        assert not (tmp_path / "busy.mcap").exists() and not (tmp_path / "busy.mcap.partial").exists()
    finally:
        first.close()


def test_the_shipped_layout_is_the_generated_one_and_shows_every_channel() -> None:
    from vlmgloc.viz.foxglove_layout import layout_json

    shipped = Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"
    assert shipped.read_text() == layout_json(), "regenerate: python -m vlmgloc.viz.foxglove_layout"
    layout = json.loads(layout_json())
    three_d, side = layout["content"]["items"][0]["content"], layout["content"]["items"][1]["content"]
    shown = set(three_d["config"]["topics"]) | {"/tf"}  # the 3D panel reads transforms itself
    shown |= {
        side["items"][0]["content"]["config"]["imageMode"]["imageTopic"],
        side["items"][1]["content"]["config"]["topicToRender"],
    }
    assert shown == set(TOPICS)
