"""The ``doorway`` command as the runner's process tests call it, on a stack's own port."""

from __future__ import annotations

import subprocess
import sys


def doorway(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    """Run ``python -m shared.cli ARGS``; its output captured as text."""
    return subprocess.run([sys.executable, "-m", "shared.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def ports(port: int) -> list[str]:
    """``--set`` items putting the router and every service on ``tcp/127.0.0.1:port``."""
    ep = f"tcp/127.0.0.1:{port}"
    return ["--set", f"bus.router_listen=[{ep}]", "--set", f"bus.connect=[{ep}]"]
