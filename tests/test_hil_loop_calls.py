"""How many receives the real-time plant loop makes per tick (hil.bus_plant.run_realtime), against the
real node logic in this process: inside User-Mode Linux each receive is a system call trapped to the
host (~55 us, benchmarks/bench_hil_tick.py), a tenth of a 2 kHz tick, so the loop must not make one it
does not need. No CAN needed."""
from __future__ import annotations

import time

import can
import cffi
import pytest

from hil import protocol
from hil.bus_plant import DoubleIntegratorPlant, LoopConfig, run_realtime

from .test_hil_node import PERIOD_US, _compile


class _NodeBus:
    """A python-can style bus to the in-process node whose receive, like a socket's, waits out its
    timeout when nothing is queued; it counts the receives that came back empty."""

    def __init__(self, lib, proto) -> None:
        self.lib, self.proto = lib, proto
        self.ffi = cffi.FFI()
        self.buf = self.ffi.new("uint8_t[64]")
        self.cid, self.ln = self.ffi.new("uint32_t *"), self.ffi.new("uint8_t *")
        self.empty = self.frames = 0

    @staticmethod
    def _now_us() -> int:
        return int(time.monotonic() * 1e6)

    def send(self, msg, timeout=None) -> None:
        self.lib.tn_frame(msg.arbitration_id, bytes(msg.data), len(msg.data), self._now_us())
        self.lib.tn_time(self._now_us())

    def recv(self, timeout=None):
        if not self.lib.tn_pop(self.cid, self.buf, self.ln):
            self.empty += 1
            if timeout:
                time.sleep(timeout)
            return None
        self.frames += 1
        return can.Message(arbitration_id=self.cid[0], data=bytes(self.ffi.buffer(self.buf, self.ln[0])),
                           is_extended_id=False, is_fd=self.proto.fd, timestamp=time.time())


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    proto = protocol.build_protocol(fd=True)
    return _compile(tmp_path_factory.mktemp("node_loop"), "_ivc_node_loop", proto), proto


@pytest.mark.parametrize("rate_hz", [100.0, 250.0])
def test_one_empty_receive_per_tick_in_the_real_time_loop(node, rate_hz):
    """Per tick: the wait for the send time ends in one receive that times out (not a second one to
    find the deadline passed), and the tick's command ends the reply wait (no drain behind it)."""
    lib, proto = node
    lib.tn_init(PERIOD_US, 200, 2)
    bus = _NodeBus(lib, proto)
    n = 60
    cfg = LoopConfig(dt=1.0 / rate_hz, n_ticks=n, node_period_s=PERIOD_US * 1e-6, controls={5: ["start"]})
    res = run_realtime(bus, proto, DoubleIntegratorPlant(), cfg)
    assert res["replies"] == n                         # every tick's command came back
    # wait_ready's exchange, the tick-0 handshake and the final drain add a handful
    assert bus.empty <= n + 8, (bus.empty, bus.frames)
