"""A diagnostic service: answers every ``demo/ping`` with a ``demo/pong`` of the same payload.

Used by the loopback integration tests (a real process under the supervisor) and by bus
latency benchmarks. Run as ``python -m shared.echo``.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.messages import Header, Ping, Pong
from shared.params import param
from shared.service import Service, main


@dataclass(frozen=True)
class EchoParams:
    """Settings of the echo service."""

    reply: bool = param(True, "answer pings (off: count them only)")


class EchoService(Service):
    NAME = "echo"

    def setup(self) -> None:
        self.echoed = 0
        self.subscribe("demo/ping", Ping, self.on_ping)

    def on_ping(self, msg: Ping) -> None:
        self.last_tick = msg.header.tick
        if self.params.reply:
            hdr = Header(robot=self.bus.robot, tick=msg.header.tick, sim_time_s=msg.header.sim_time_s)
            self.publish("demo/pong", Pong(header=hdr, seq=msg.seq, data=msg.data))
            self.echoed += 1

    def on_reset(self, request: dict) -> dict:
        self.echoed = 0
        return {"reset": True}

    def status_extra(self) -> dict:
        return {"echoed": self.echoed}


if __name__ == "__main__":
    raise SystemExit(main(EchoService, section="echo"))
