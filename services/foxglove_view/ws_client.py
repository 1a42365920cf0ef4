"""A small client of the Foxglove WebSocket protocol, written from the protocol's specification
(github.com/foxglove/ws-protocol, docs/spec.md), independent of the SDK that serves it: JSON text frames
`serverInfo` and `advertise` from the server, `subscribe` from the client, and binary `Message Data` frames
(opcode 0x01, uint32 subscription id, uint64 log time [ns], payload; little endian).

It offers both names of the protocol: `foxglove.sdk.v1`, the only one foxglove-sdk 0.30 accepts (it answers
a client that offers only `foxglove.websocket.v1` with HTTP 400), and `foxglove.websocket.v1`, the
specification's (and older servers') name; the frames are the same. Used by tests/test_foxglove_live.py and
`locoman bench graph --foxglove-clients N`."""

from __future__ import annotations

import json
import struct
import time

from websockets.sync.client import connect

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01
_HEAD = struct.Struct("<BIQ")


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 30.0) -> None:
        self.ws = connect(url, subprotocols=list(SUBPROTOCOLS), open_timeout=timeout, max_size=None)
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}  # topic -> its advertisement
        self.subs: dict[int, str] = {}  # subscription id -> topic

    @property
    def subprotocol(self) -> str | None:
        return self.ws.subprotocol

    def wait_channels(self, topics, timeout: float) -> None:
        """Read control frames until every topic of `topics` is advertised."""
        deadline = time.monotonic() + timeout
        while not set(topics) <= set(self.channels):
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"not advertised within {timeout} s: {sorted(set(topics) - set(self.channels))}")
            self._handle(self.ws.recv(timeout=left))

    def subscribe(self, topics) -> None:
        subs = []
        for i, t in enumerate(topics, start=len(self.subs) + 1):
            self.subs[i] = t
            subs.append({"id": i, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, timeout: float):
        """Yield (topic, log time [ns], payload, advertisement) of Message Data frames until `timeout`."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            got = self._handle(frame)
            if got is not None:
                yield got

    def _handle(self, frame):
        if isinstance(frame, str):
            m = json.loads(frame)
            if m.get("op") == "serverInfo":
                self.server_info = m
            elif m.get("op") == "advertise":
                for ch in m["channels"]:
                    self.channels[ch["topic"]] = ch
            return None
        op, sub, log_ns = _HEAD.unpack_from(frame)
        if op != MESSAGE_DATA or sub not in self.subs:
            return None
        topic = self.subs[sub]
        return topic, log_ns, bytes(frame[_HEAD.size:]), self.channels[topic]

    def close(self) -> None:
        self.ws.close()
