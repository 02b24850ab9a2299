"""The live view answers clients that offer only the older foxglove.websocket.v1 subprotocol (the SDK's
own server answers them HTTP 400), and still the SDK's foxglove.sdk.v1; the relay's header rename."""

from __future__ import annotations

import asyncio
import json

import pytest

from vlmgloc.viz.ws_subprotocol import LEGACY_PROTOCOL, SDK_PROTOCOL, _rename_protocol

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")


async def server_info(url: str, offered: list[str]) -> tuple[str | None, dict]:
    async with websockets.connect(url, subprotocols=offered, open_timeout=5) as ws:
        return ws.subprotocol, json.loads(await asyncio.wait_for(ws.recv(), 5))


@pytest.mark.parametrize(
    ("offered", "chosen"),
    [
        ([LEGACY_PROTOCOL], LEGACY_PROTOCOL),
        ([SDK_PROTOCOL], SDK_PROTOCOL),
        ([LEGACY_PROTOCOL, SDK_PROTOCOL], SDK_PROTOCOL),
    ],
)
def test_both_subprotocol_names_get_the_server_info(offered, chosen):
    from tests.viz.steps import small_map
    from vlmgloc.viz.foxglove_live import FoxglovePublisher

    publisher = FoxglovePublisher(small_map(), port=0)
    try:
        protocol, first = asyncio.run(server_info(publisher.url, offered))
    finally:
        publisher.close()
    assert protocol == chosen and first["op"] == "serverInfo"


def test_only_a_legacy_only_offer_is_renamed():
    head = b"GET / HTTP/1.1\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\nHost: x\r\n\r\n"
    renamed, legacy = _rename_protocol(head, {LEGACY_PROTOCOL: SDK_PROTOCOL})
    assert legacy and b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n" in renamed and renamed.endswith(b"\r\n\r\n")
    both = b"GET / HTTP/1.1\r\nsec-websocket-protocol: foxglove.websocket.v1, foxglove.sdk.v1\r\n\r\n"
    assert _rename_protocol(both, {LEGACY_PROTOCOL: SDK_PROTOCOL}) == (both, False)
