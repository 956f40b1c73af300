"""A live Foxglove view: the channels of `revertive.io.mcap_log` published on a Foxglove
WebSocket server (the `foxglove-sdk` package, the `live` extra) while a session or an episode runs.

Open Foxglove, "Open connection", `ws://HOST:PORT`. The server listens on 127.0.0.1 unless
another address is given (it is not meant as a network service; anyone who can reach the port
sees the robot's data). Messages are sent only while a client is subscribed; none are queued for
later clients beyond the SDK's backlog.
"""

from __future__ import annotations

import json

from revertive._extras import LIVE_MODULES, require
from revertive.exceptions import ValidationError
from revertive.io.mcap_log import CHANNELS, SessionSink

__all__ = ["LiveView", "parse_address"]

LOCALHOST = "127.0.0.1"


def parse_address(text: str) -> tuple[str, int]:
    """"PORT" or "HOST:PORT" -> (host, port); the host defaults to 127.0.0.1."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else LOCALHOST
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535 or (sep and not host):
        raise ValidationError(f"live view address {text!r}: expected PORT or HOST:PORT with a "
                              "port in 0..65535 (0 picks a free one)")
    return host, number


class LiveView(SessionSink):
    """A `SessionSink` that publishes on a Foxglove WebSocket server.

    Parameters
    ----------
    host, port : where the server listens (port 0 picks a free port; see `port`)
    name : the server's name shown in Foxglove
    """

    def __init__(self, host: str = LOCALHOST, port: int = 8765, *,
                 name: str = "revertive") -> None:
        require("live", LIVE_MODULES, "the live view (--foxglove)")
        import foxglove

        super().__init__()
        self._context = foxglove.Context()  # its own channels: several views never mix
        self._channels = {
            topic: foxglove.Channel(topic, schema=foxglove.Schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()),
                message_encoding="json", context=self._context)
            for topic, (schema_name, schema) in CHANNELS.items()}
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port,
                                                 context=self._context)
        except Exception as exc:  # the SDK raises its own error types for bind failures
            raise ValidationError(f"cannot start the live view on {host}:{port}: {exc}") from None
        self.host = host

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def _emit(self, topic: str, ns: int, data: bytes) -> None:
        self._channels[topic].log(data, log_time=ns)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._server.stop()
