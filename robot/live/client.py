"""A plain Foxglove WebSocket client (``websockets``, no Foxglove code) for the live-view tests
and ``stereotrav bench live``:
subscribes to every advertised channel and counts (and, for protobuf, decodes) what arrives."""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from collections import defaultdict

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class Collected:
    def __init__(self) -> None:
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}
        self.counts: dict[str, int] = defaultdict(int)
        self.messages: dict[str, list] = defaultdict(list)
        self.status: list[dict] = []
        self.other: list[dict] = []


def decode(channel: dict, payload: bytes):
    if channel["encoding"] == "json":
        return json.loads(payload)
    if channel["encoding"] == "protobuf":
        from perception.camera.mcap_io import _message_class

        return _message_class(channel["schemaName"], "protobuf",
                              base64.b64decode(channel["schema"])).FromString(payload)
    return payload


async def watch(url: str, *, until, keep=("/live/decision",), connect_timeout: float = 60.0,
                extra=None) -> Collected:
    """Connect (retrying until ``connect_timeout``), subscribe to everything, collect until
    ``until()`` is true or the server goes away. ``extra(ws, got)`` runs once subscribed."""
    import websockets

    got = Collected()
    end = time.monotonic() + connect_timeout
    while True:
        try:
            ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None,
                                          open_timeout=5)
            break
        except (OSError, asyncio.TimeoutError, websockets.InvalidHandshake):
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.2)
    subs: dict[int, dict] = {}
    next_id = 1
    extra_done = extra is None
    try:
        while not until():
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                continue
            if isinstance(msg, bytes):
                if msg[0] == 1:
                    sub_id, _t = struct.unpack_from("<IQ", msg, 1)
                    ch = subs[sub_id]
                    got.counts[ch["topic"]] += 1
                    if ch["topic"] in keep:
                        got.messages[ch["topic"]].append(decode(ch, msg[13:]))
                continue
            d = json.loads(msg)
            op = d.get("op")
            if op == "serverInfo":
                got.server_info = d
            elif op == "advertise":
                new = []
                for ch in d["channels"]:
                    got.channels[ch["id"]] = ch
                    subs[next_id] = ch
                    new.append({"id": next_id, "channelId": ch["id"]})
                    next_id += 1
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                if not extra_done:
                    extra_done = True
                    await extra(ws, got)
            elif op == "status":
                got.status.append(d)
            else:
                got.other.append(d)
    except Exception as exc:  # noqa: BLE001 - the server stopping ends the watch
        import websockets

        if not isinstance(exc, websockets.ConnectionClosed):
            raise
    finally:
        await ws.close()
    return got
