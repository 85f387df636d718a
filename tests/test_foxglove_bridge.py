"""The live Foxglove bridge: a WebSocket client speaking foxglove.websocket.v1 receives converted messages
(protobuf, decoded with the descriptors the server advertises)."""
from __future__ import annotations

import asyncio
import base64
import json
import struct
import time

import pytest

from anchorbot.common import keys
from anchorbot.common.transport import ZenohTransport
from anchorbot.tools.ops.foxglove_bridge import FoxgloveBridge
from anchorbot.tools.ops.foxglove_schema import CHANNELS, TOPIC_LEGS, TOPIC_TF, schema_of
from tests.foxglove_protobuf import decode
from tests.mcap_support import scenario_payloads, zenoh_hub

# The Foxglove WebSocket protocol; foxglove-sdk 0.30 accepts it only under its new name foxglove.sdk.v1
# (same ops and binary framing), so the client offers both, as Foxglove itself does.
SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")


async def _client(port: int, want: set[str], publish, timeout_s: float = 10.0):
    import websockets
    from websockets.typing import Subprotocol

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS],
                                  max_size=None, close_timeout=0.5) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        server_info = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
        assert server_info["op"] == "serverInfo"
        channels: dict[int, dict] = {}
        while not want <= {c["topic"] for c in channels.values()}:
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout_s))
            if msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        by_topic = {c["topic"]: c for c in channels.values()}
        subs = [{"id": i + 1, "channelId": by_topic[t]["id"]} for i, t in enumerate(sorted(want))]
        sub_topic = {s["id"]: sorted(want)[i] for i, s in enumerate(subs)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        await asyncio.sleep(0.3)  # the server applies the subscription before data is published
        await asyncio.get_running_loop().run_in_executor(None, publish)
        got: dict[str, list] = {t: [] for t in want}
        deadline = time.monotonic() + timeout_s
        while any(not v for v in got.values()) and time.monotonic() < deadline:
            data = await asyncio.wait_for(ws.recv(), timeout_s)
            if isinstance(data, bytes):
                assert data[0] == 0x01, "message data opcode"
                sub_id, log_time = struct.unpack_from("<IQ", data, 1)
                got[sub_topic[sub_id]].append((log_time, bytes(data[13:])))
        return by_topic, got


@pytest.mark.zenoh
def test_websocket_client_subscribes_and_receives_converted_messages():
    with zenoh_hub() as (hub, endpoint):
        client = ZenohTransport(mode="client", connect=(endpoint,))  # as a remote dashboard joins
        bridge = FoxgloveBridge("sim", "127.0.0.1", 0)
        try:
            client.subscribe(keys.everything("sim"), bridge.on_sample)
            time.sleep(0.3)
            stream = scenario_payloads(2.0)

            def publish():
                for _, key, payload in stream:
                    hub.publish(key, payload)
                    time.sleep(0.002)

            by_topic, got = asyncio.run(_client(bridge.port, {TOPIC_LEGS, TOPIC_TF}, publish))
        finally:
            bridge.close()
            client.close()
    assert set(CHANNELS) <= set(by_topic), "every foxglove channel is advertised"
    for topic in (TOPIC_LEGS, TOPIC_TF):
        ch = by_topic[topic]
        sdk = schema_of(CHANNELS[topic])
        assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf"
        assert ch["schemaName"] == sdk.name
        descriptors = base64.b64decode(ch["schema"])
        assert descriptors == bytes(sdk.data)
        assert got[topic], f"no data on {topic}"
        decoded = []
        for log_time, payload in got[topic]:
            assert log_time > 1_600_000_000 * 10**9, "log time is the receive time (ns since the epoch)"
            msg = decode(sdk.name, payload, descriptors)
            assert msg.SerializeToString() == payload, "no field the advertised schema does not know"
            decoded.append(msg)
        got[topic] = decoded
    legs = got[TOPIC_LEGS][0]
    assert legs.entities[0].frame_id == "base_link"
    assert len(legs.entities[0].spheres) == 2, "two people's leg pairs"
    assert {p.child_frame_id for p in got[TOPIC_TF]} <= {"base_link", "camera"}
