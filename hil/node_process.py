"""Start and stop the controller node executable (a child process of the HIL session)."""
from __future__ import annotations

import signal
import subprocess
import time
from typing import Sequence


def start_node(argv: Sequence[str], settle_s: float = 0.05) -> subprocess.Popen:
    """Start the node; the loops then handshake with it (status request) before the first tick."""
    p = subprocess.Popen(list(argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(settle_s)
    if p.poll() is not None:
        raise RuntimeError(f"controller node exited at start ({p.returncode}): {p.stderr.read()}")
    return p


def stop_node(p: subprocess.Popen) -> dict:
    """SIGTERM and wait; the node must exit cleanly (rc 0) within 5 s, else it is killed."""
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    try:
        _, err = p.communicate(timeout=5)
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
        return {"rc": None, "stop_s": None, "stderr": err[-2000:], "killed": True}
    return {"rc": p.returncode, "stop_s": time.monotonic() - t0, "stderr": err[-2000:], "killed": False}
