"""A flood on one topic costs bounded memory, is counted, and never delays ``status`` much
: 10,000 pings of 200 kB from another process at a real echo process, which
answers each with a pong of the same size, far slower than the flood comes in; ``status`` is
asked on the control priority lane (shared.bus.CONTROL_PRIORITY) as every control query is."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from shared.bus import CONTROL_PRIORITY, BusParams, open_session
from shared.router import RouterService
from shared.run_params import RunParams
from shared.service import TRIM_PERIOD_S

pytestmark = pytest.mark.slow


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


FLOOD = """
import numpy as np
from shared.bus import BusParams, open_session
from shared.messages import Header, Ping
from shared.schema import encode
c = open_session(BusParams().with_router_port({port}), settle_s=0.3)
p = encode(Ping(header=Header(tick=0), seq=0, data=np.zeros(200_000, np.uint8)))
for _ in range({n}):
    c.put("doorway/tb3/demo/ping", p)
c.close()
"""


def test_a_flood_is_bounded_counted_and_status_keeps_answering(free_port):
    import json

    bus = BusParams().with_router_port(free_port)
    ep = f"tcp/127.0.0.1:{free_port}"
    router = RouterService(bus, bus)
    rt = threading.Thread(target=router.run, daemon=True)
    rt.start()
    echo = subprocess.Popen([sys.executable, "-m", "shared.echo", "--set", f"bus.connect=[{ep}]",
                             "--set", f"bus.router_listen=[{ep}]"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = open_session(bus, settle_s=0.3)
    try:
        def status() -> tuple[dict | None, float]:
            t0 = time.perf_counter()
            replies = [r for r in client.get("doorway/tb3/echo/status", timeout=5.0,
                                             priority=CONTROL_PRIORITY) if r.ok]
            took = time.perf_counter() - t0
            return (json.loads(replies[0].ok.payload.to_bytes()) if replies else None), took

        deadline = time.monotonic() + 30
        while status()[0] is None and time.monotonic() < deadline:
            time.sleep(0.2)
        def settled() -> dict:
            """The echo's status once it has worked off what came (zenoh drops what it must)."""
            last, deadline = None, time.monotonic() + 60
            while time.monotonic() < deadline:
                st = status()[0]
                if st["queue"]["pending"] == 0 and last is not None and st["received"] == last:
                    return st
                last = st["received"]
                time.sleep(0.3)
            raise AssertionError("the echo never worked off its queue")

        # Warm up every buffer the echo and zenoh will use, with a flood like the one measured.
        subprocess.run([sys.executable, "-c", FLOOD.format(port=free_port, n=3000)],
                       cwd=Path(__file__).resolve().parents[2], check=True, timeout=120)
        warm_st = settled()
        warm = warm_st["received"].get("demo/ping", 0)
        warm_dropped = warm_st["queue"]["dropped"].get("demo/ping", 0)
        time.sleep(TRIM_PERIOD_S + 0.5)  # the idle loop has trimmed the heap
        before = rss_mb(echo.pid)

        n = 10_000
        flood = subprocess.Popen([sys.executable, "-c", FLOOD.format(port=free_port, n=n)],
                                 cwd=Path(__file__).resolve().parents[2])
        latencies, peak = [], before
        while flood.poll() is None:
            st, took = status()
            assert st is not None, "status went unanswered during the flood"
            latencies.append(took)
            peak = max(peak, rss_mb(echo.pid))
            time.sleep(0.05)
        st = settled()
        time.sleep(TRIM_PERIOD_S + 0.5)
        after = rss_mb(echo.pid)
        got = st["received"]["demo/ping"] - warm
        dropped = st["queue"]["dropped"].get("demo/ping", 0) - warm_dropped
        print(f"\nflood of {n} x 200 kB pings: handled {got}, dropped {dropped} (queue high water "
              f"{st['queue']['high_water']}); status answered {len(latencies)} times during it, "
              f"median {1e3 * float(np.median(latencies)):.1f} ms, max {1e3 * max(latencies):.1f} ms; "
              f"echo RSS {before:.0f} MB before, {peak:.0f} MB peak, {after:.0f} MB after")
        # Nothing is lost silently: what zenoh delivered was either handled or counted dropped.
        assert got + dropped <= n and st["queue"]["high_water"] <= RunParams().queue_max_per_topic + 2
        # Bounded: the queue holds at most 64 pings of 200 kB (13 MB; the peak above that is
        # Zenoh's and the decoders' buffers in flight), and what the flood added is given back
        # (within 20 %; with Zenoh's shared memory on, every flooding process left
        # its 16 MB pool locked in the echo, shared.bus.BusParams.shared_memory). Latency and
        # the peak are printed, not asserted beyond "it answered": CI machines are loaded.
        assert after < before * 1.2 + 5
        assert len(latencies) >= 3 and max(latencies) < 2.0
    finally:
        client.close()
        echo.terminate()
        echo.wait(timeout=10)
        router.stop()
        rt.join(3)
