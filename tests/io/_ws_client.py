"""A minimal WebSocket client (RFC 6455) for tests: connect, send text, receive frames."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct


class WebSocketClient:
    def __init__(self, host: str, port: int, subprotocol: str, timeout: float = 10.0) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        request = (f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                   f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                   f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {subprotocol}\r\n\r\n")
        self.sock.sendall(request.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        self.response = head.decode("latin-1")
        if " 101 " not in self.response.splitlines()[0]:
            raise ConnectionError(f"handshake refused: {self.response!r}")

    def _exact(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.sock.recv(n - len(out))
            if not chunk:
                raise ConnectionError("connection closed")
            out += chunk
        return out

    def receive(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next data frame (1 text, 2 binary); pings are answered."""
        while True:
            b0, b1 = self._exact(2)
            opcode, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._exact(8))[0]
            mask = self._exact(4) if b1 & 0x80 else None
            data = self._exact(n)
            if mask:
                data = bytes(c ^ mask[i % 4] for i, c in enumerate(data))
            if opcode == 9:  # ping
                self._send(10, data)
                continue
            if opcode == 8:
                raise ConnectionError("closed by the server")
            return opcode, data

    def _send(self, opcode: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def send_text(self, text: str) -> None:
        self._send(1, text.encode())

    def close(self) -> None:
        self.sock.close()


# ---------------------------------------------------------- the Foxglove WebSocket protocol
def foxglove_subscribe(client, topics):
    """Read serverInfo and advertise; subscribe to `topics`; return {subscription id: topic}."""
    from revertive.io.mcap_log import CHANNELS as channels

    op, info = client.receive()
    assert op == 1 and json.loads(info)["op"] == "serverInfo"
    advertised = {}
    while set(advertised) != set(channels):
        op, data = client.receive()
        msg = json.loads(data)
        if msg["op"] == "advertise":
            advertised.update({c["topic"]: c for c in msg["channels"]})
    for topic, (schema_name, schema) in channels.items():
        c = advertised[topic]
        assert c["schemaName"] == schema_name and c["encoding"] == "json"
        assert json.loads(c["schema"]) == schema and c["schemaEncoding"] == "jsonschema"
    subs = {k: advertised[t]["id"] for k, t in enumerate(topics, start=1)}
    client.send_text(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": k, "channelId": cid} for k, cid in subs.items()]}))
    return {k: t for k, t in enumerate(topics, start=1)}


def foxglove_message(client):
    """(subscription id, log time ns, decoded JSON) of the next message data frame."""
    while True:
        op, data = client.receive()
        if op == 2 and data[0] == 1:
            sub, ns = struct.unpack("<IQ", data[1:13])
            return sub, ns, json.loads(data[13:])
