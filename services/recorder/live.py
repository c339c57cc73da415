"""The recorder's Foxglove views, live: a Foxglove WebSocket server (the ``foxglove-sdk``
package) in the recorder process, serving the channels the MCAP file holds, as they are made.

The server and its per-viewer queues are the SDK's (Rust threads): :meth:`LiveView.publish`
only hands the bytes over, and a viewer that reads too slowly loses its oldest messages (its
queue holds ``backlog_messages``), so no viewer can hold up the recorder, which the lockstep
sim does not wait for anyway. The SDK speaks the ``foxglove.sdk.v1`` subprotocol (the framing
of ``foxglove.websocket.v1``): the Foxglove app connects to ``ws://127.0.0.1:<port>``.

The server has no authentication, so it listens on a loopback address only; a port it cannot
take is reported in ``status`` (``live_error``), and the recorder records on without it.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import threading
from dataclasses import dataclass

from shared.params import Params, param

log = logging.getLogger(__name__)

LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class LiveParams(Params):
    """The live Foxglove WebSocket server of the recorder."""

    enabled: bool = param(False, "serve the Foxglove views live over the Foxglove WebSocket "
                                 "protocol (foxglove-sdk)", source="doorway-explorer")
    host: str = param("127.0.0.1", "address the live server listens on: a loopback address "
                      "only (127.0.0.1, ::1, localhost), the server has no authentication",
                      source="doorway-explorer")
    port: int = param(8765, "TCP port of the live server; 0 takes a free one (status live_url "
                      "says which)", source="Foxglove WebSocket default", ge=0, le=65535)
    backlog_messages: int = param(
        1024, "messages queued for each viewer; a viewer slower than that loses the oldest",
        source="foxglove-sdk message_backlog_size", ge=1)

    def __post_init__(self) -> None:
        if not is_loopback(self.host):
            raise ValueError(f"live host must be a loopback address (127.0.0.1, ::1, localhost), "
                             f"got {self.host!r}: the live server has no authentication")


class LiveView:
    """One Foxglove WebSocket server and its channels, ``channels`` ``{topic: (schema name,
    JSON schema)}``, all advertised from the start: a channel made while a viewer subscribes
    was refused to it as unknown (foxglove-sdk 0.30), and a viewer sees every topic at once.

    ``resend_due()`` says once, after a viewer subscribed, that the episode's static messages
    (``/tf_static``, the ground truth) should be sent again: the protocol does not latch, and a
    viewer that joins later would never see them.
    """

    def __init__(self, params: LiveParams, channels: dict[str, tuple[str, dict]],
                 name: str = "doorway-explorer recorder"):
        import foxglove  # the Rust extension: loaded only where the live view is wanted
        import foxglove.websocket

        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._channels: dict[str, object] = {}
        self._resend = threading.Event()
        self.subscriptions = 0
        self.published = 0
        view = self

        class _Listener(foxglove.websocket.ServerListener):
            def on_subscribe(self, client, channel) -> None:  # a Rust thread, holding the GIL
                view.subscriptions += 1
                view._resend.set()

        self._server = foxglove.start_server(
            name=name, host=params.host, port=params.port, context=self._context,
            server_listener=_Listener(), message_backlog_size=params.backlog_messages)
        host = f"[{params.host}]" if ":" in params.host else params.host
        self.url = f"ws://{host}:{self._server.port}"
        for topic, (schema_name, schema) in channels.items():
            self._channels[topic] = foxglove.Channel(
                topic, message_encoding="json", context=self._context,
                schema=foxglove.Schema(name=schema_name, encoding="jsonschema",
                                       data=json.dumps(schema).encode()))

    def publish(self, topic: str, t_ns: int, data: bytes) -> None:
        """Send one view message (JSON bytes) of a channel given at the start."""
        self._channels[topic].log(data, log_time=int(t_ns))
        self.published += 1

    def resend_due(self) -> bool:
        if not self._resend.is_set():
            return False
        self._resend.clear()
        return True

    def stats(self) -> dict:
        return {"url": self.url, "channels": len(self._channels), "published": self.published,
                "subscriptions": self.subscriptions}

    def close(self) -> None:
        self._server.stop()
