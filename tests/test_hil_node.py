"""The node logic (firmware_c/node/ivc_node.c) driven frame by frame through cffi, no CAN needed.

Built with the stub controller (tests/fixtures/stub_ctrl) and the generated bus code of each
layout.  Cases are generated from seeded RNGs; each test names the audit finding it covers.
"""
from __future__ import annotations

import importlib.util
import random
import subprocess
from pathlib import Path

import can
import cffi
import pytest

from codegen.common.resources import firmware_dir
from hil import build_node, e2e, protocol
from hil.codegen_bus import write_bus_sources

STUB = Path(__file__).parent / "fixtures" / "stub_ctrl"
PERIOD_US = 1000

CDEF = """
int tn_init(uint32_t period_us, uint32_t watchdog_ticks, uint8_t max_delta);
int tn_frame(uint32_t id, const uint8_t *data, uint8_t len, uint64_t now_us);
void tn_time(uint64_t now_us);
int tn_state(void);
int tn_fault_reason(void);
uint32_t tn_groups(void);
uint32_t tn_last_tick(void);
int32_t tn_last_q(int i);
uint16_t tn_status(int i);
uint32_t tn_watchdog_ticks(void);
int tn_nsent(void);
int tn_pop(uint32_t *id, uint8_t *data, uint8_t *len);
"""

HELPER = r"""
#include <string.h>
#include "ivc_node.h"
static ivc_node_t g_node;
static int g_sent;
static uint32_t g_groups;
/* the frames the node sent, for tests that read them back (a ring; the oldest is overwritten) */
#define TN_RING 256
static uint32_t g_ids[TN_RING];
static uint8_t g_data[TN_RING][64];
static uint8_t g_len[TN_RING];
static unsigned g_head, g_tail;
static int cap(void *ctx, uint32_t id, const uint8_t *d, uint8_t len)
{
    (void)ctx;
    if (id == IVC_BUS_COMMAND_ID || id == IVC_BUS_PARTS_FIRST_COMMAND_ID) { g_groups++; }
    g_sent++;
    g_ids[g_head % TN_RING] = id;
    g_len[g_head % TN_RING] = len;
    memcpy(g_data[g_head % TN_RING], d, len);
    g_head++;
    if (g_head - g_tail > TN_RING) { g_tail = g_head - TN_RING; }
    return 0;
}
int tn_pop(uint32_t *id, uint8_t *data, uint8_t *len)
{
    if (g_tail == g_head) { return 0; }
    *id = g_ids[g_tail % TN_RING];
    *len = g_len[g_tail % TN_RING];
    memcpy(data, g_data[g_tail % TN_RING], *len);
    g_tail++;
    return 1;
}
int tn_init(uint32_t period_us, uint32_t watchdog_ticks, uint8_t max_delta)
{
    ivc_node_config_t c;
    c.period_us = period_us; c.watchdog_ticks = watchdog_ticks; c.status_every = 1000000u; c.max_delta = max_delta;
    g_sent = 0; g_groups = 0; g_head = g_tail = 0;
    return ivc_node_init(&g_node, &c, cap, 0);
}
int tn_frame(uint32_t id, const uint8_t *data, uint8_t len, uint64_t now_us)
{ return (int)ivc_node_on_frame(&g_node, id, data, len, now_us); }
void tn_time(uint64_t now_us) { ivc_node_on_time(&g_node, now_us); }
int tn_state(void) { return g_node.ctrl.state; }
int tn_fault_reason(void) { return g_node.ctrl.fault_reason; }
uint32_t tn_groups(void) { return g_groups; }
uint32_t tn_last_tick(void) { return g_node.last_sensors.tick; }
int32_t tn_last_q(int i) { return g_node.last_sensors.q[i]; }
uint32_t tn_watchdog_ticks(void) { return g_node.cfg.watchdog_ticks; }
int tn_nsent(void) { return g_sent; }
uint16_t tn_status(int i)
{
    const ivc_bus_status_t *s = &g_node.status;
    const uint16_t v[] = { s->rx_ok, s->rx_some_lost, s->rx_lost_frames, s->rej_crc, s->rej_sequence,
                           s->rej_repeated, s->rej_dlc, s->rej_unknown_id, s->wd_trips, s->incomplete, s->rx_sync };
    return v[i];
}
"""

LAYOUTS = {"fd32": dict(fd=True, sensor_bits=32), "fd24": dict(fd=True, sensor_bits=24),
           "classic": dict(fd=False, sensor_bits=24)}


class Node:
    """Plant-side view of one node instance: packs groups and feeds them in."""

    def __init__(self, lib, proto, max_delta=2, watchdog_ticks=20):
        self.lib, self.proto = lib, proto
        self.rc = lib.tn_init(PERIOD_US, watchdog_ticks, max_delta)
        self.seq = {g.name: 0 for g in proto.groups}
        self.now = 0

    def frames(self, group, values):
        g = self.proto.group(group)
        fr = protocol.pack_group(g, values, self.seq[group])
        self.seq[group] = e2e.next_seq(g.profile, self.seq[group])
        return fr

    def sensor_frames(self, tick):
        # every q value encodes its tick, so a group mixing parts of two ticks is visible
        q = [((tick % 1000) + 0.25 * i) / 1024.0 for i in range(8)]
        return self.frames("sensor", protocol.sensor_values(q, [0.0] * 8, tick, self.proto.coord_names))

    def feed(self, frames, dt_us=0):
        self.now += dt_us
        st = [self.lib.tn_frame(cid, data, len(data), self.now) for cid, data in frames]
        self.lib.tn_time(self.now)
        return st

    def control(self, cmd):
        return self.frames("control", {"cmd": protocol.CONTROL_COMMANDS.get(cmd, 0), "arg": 0})

    def status(self, name):
        return self.lib.tn_status(protocol.STATUS_COUNTERS.index(name))


def _compile(tmp: Path, name: str, proto) -> object:
    write_bus_sources(proto, tmp)
    ffi = cffi.FFI()
    ffi.cdef(CDEF)
    fw = firmware_dir("node")
    first_cmd = proto.group("command").parts[0].name.upper()
    helper = HELPER.replace("IVC_BUS_PARTS_FIRST_COMMAND_ID", f"IVC_BUS_{first_cmd}_ID")
    if len(proto.group("command").parts) > 1:
        helper = helper.replace("id == IVC_BUS_COMMAND_ID || ", "")
    ffi.set_source(name, helper, sources=[str(tmp / "ivc_bus.c"), str(fw / "ivc_e2e.c"), str(fw / "ivc_node.c"),
                                          str(STUB / "ivc_ctrl.c")],
                   include_dirs=[str(tmp), str(fw), str(STUB)], extra_compile_args=["-std=c99", "-Wall", "-Werror"])
    path = ffi.compile(tmpdir=str(tmp))
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.lib


@pytest.fixture(scope="module", params=sorted(LAYOUTS))
def layout(request, tmp_path_factory):
    proto = protocol.build_protocol(**LAYOUTS[request.param])
    lib = _compile(tmp_path_factory.mktemp(f"node_{request.param}"), f"_ivc_node_{request.param}", proto)
    return request.param, lib, proto


def _synced(lib, proto, **kw) -> Node:
    n = Node(lib, proto, **kw)
    n.feed(n.control("none"))
    n.feed(n.sensor_frames(0xFFFFFFFF))   # the harness's sync group (hil.bus_plant.NodeLink.sync_sensor_receivers)
    return n


def test_first_frame_only_synchronises(layout):
    _, lib, proto = layout
    n = Node(lib, proto)
    st = n.feed(n.sensor_frames(0), PERIOD_US)
    assert set(st) == {int(e2e.E2EStatus.INITIAL)} and lib.tn_groups() == 0
    n.feed(n.sensor_frames(1), PERIOD_US)
    assert lib.tn_groups() == 1 and lib.tn_last_tick() == 1


def test_replayed_start_after_enable_is_rejected(layout):
    """Audit: a replayed START was accepted after ENABLE (the receivers were reset on ENABLE)."""
    _, lib, proto = layout
    n = _synced(lib, proto)
    start = n.control("start")
    n.feed(start)
    assert lib.tn_state() == 1                          # MOVE
    n.feed(n.control("stop"))
    assert lib.tn_state() == 3                          # FAULT (COMMAND)
    n.feed(n.control("enable"))
    assert lib.tn_state() == 0                          # IDLE
    st = n.feed(start)                                  # the captured START frame, replayed
    assert lib.tn_state() == 0, "replayed START accepted"
    assert not any(e2e.E2EStatus(s).accepted for s in st)
    # the replay made the receiver adopt its old counter (WRONG_SEQUENCE, AUTOSAR resync): fresh
    # commands are used again after 1 + SYNC_INIT of them, never the replayed one
    for k in range(1 + e2e.SYNC_INIT):
        n.feed(n.control("start"))
        assert lib.tn_state() == 0, k
    n.feed(n.control("start"))
    assert lib.tn_state() == 1
    n.feed(start)                                       # replaying again changes nothing
    assert lib.tn_state() == 1


@pytest.mark.parametrize("seed", range(6))
def test_stale_parts_never_reach_the_controller(layout, seed):
    """Audit: stale parts of multi-part groups were reused (after 7 ms of loss the controller
    stepped on 7.5 ms old data).  Random loss patterns, including the audit's (last part lost,
    then a long burst with only the last part arriving): every group the controller gets has all
    its values from one tick."""
    name, lib, proto = layout
    rng = random.Random(seed)
    n = _synced(lib, proto, max_delta=2, watchdog_ticks=200)
    parts = len(proto.group("sensor").parts)
    tick, delivered = 0, 0
    plan = []
    # the audit's sequence: tick 0 all but the last part, 14 ticks nothing, tick 15 only the last part
    plan += [[i < parts - 1 for i in range(parts)]] + [[False] * parts] * 14 + [[i == parts - 1 for i in range(parts)]]
    for _ in range(600):
        r = rng.random()
        if r < 0.7:
            plan.append([True] * parts)
        elif r < 0.85:
            plan.append([rng.random() < 0.5 for _ in range(parts)])
        else:
            plan += [[False] * parts] * rng.randrange(1, 20) + [[rng.random() < 0.5 for _ in range(parts)]]
    for keep in plan:
        frames = n.sensor_frames(tick)
        before = lib.tn_groups()
        n.feed([f for f, k in zip(frames, keep) if k], 100)   # no watchdog trip in this test
        if lib.tn_groups() != before:
            delivered += 1
            t = lib.tn_last_tick()
            assert t == tick, f"controller stepped on tick {t} while at {tick}"
            for i in range(8):
                # values are multiples of 2**-12: exact on the bus and in the controller's Q24
                assert lib.tn_last_q(i) == int(((t % 1000) + 0.25 * i) / 1024.0 * 2 ** 24), (t, i)
        tick += 1
    assert delivered > 200


def test_receiver_resyncs_after_a_burst_of_loss(layout):
    """Audit: after WRONG_SEQUENCE the receiver never resynced (3 lost groups -> 12 more rejected).
    Now a burst of B >= max_delta lost groups costs exactly 1 + SYNC_INIT more groups."""
    _, lib, proto = layout
    for max_delta in (1, 2, 4):
        for burst in range(max_delta, max_delta + 20):
            n = _synced(lib, proto, max_delta=max_delta)
            tick = 0
            for _ in range(3):
                n.feed(n.sensor_frames(tick), 100)
                tick += 1
            tick += burst
            for _ in range(burst):
                n.sensor_frames(0)       # lost: the sender's sequence still advances
            got = []
            for _ in range(6):
                before = lib.tn_groups()
                n.feed(n.sensor_frames(tick), 100)
                got.append(lib.tn_groups() != before)
                tick += 1
            mod = e2e.COUNTER_MOD[proto.group("sensor").profile]
            delta = (burst + 1) % mod
            if 1 <= delta <= max_delta:     # the counter wrapped into the window: in sequence by E2E rules
                want = [True] * 6
            elif delta == 0:                # wrapped onto the last counter: REPEATED, then in sequence
                want = [False] + [True] * 5
            else:                           # WRONG_SEQUENCE (counter adopted), SYNC_INIT x SYNC, then OK
                want = [False] * (1 + e2e.SYNC_INIT) + [True] * (5 - e2e.SYNC_INIT)
            assert got == want, (max_delta, burst, got)


def test_isolated_losses_tolerated_up_to_max_delta(layout):
    """Documented tolerance: up to max_delta - 1 consecutive lost groups, the next group is used."""
    _, lib, proto = layout
    for max_delta in (2, 3, 5):
        n = _synced(lib, proto, max_delta=max_delta)
        tick = 0
        for lost in range(max_delta):
            n.feed(n.sensor_frames(tick), 100)
            tick += 1
            for _ in range(lost):
                n.sensor_frames(0)
                tick += 1
            before = lib.tn_groups()
            n.feed(n.sensor_frames(tick), 100)
            assert lib.tn_groups() == before + 1 and lib.tn_last_tick() == tick, (max_delta, lost)
            tick += 1


def test_status_counters_saturate(layout):
    """Audit: rx_lost_frames wrapped while the other counters saturate."""
    _, lib, proto = layout
    n = _synced(lib, proto, max_delta=14)
    g = proto.group("sensor")
    for k in range(6000):                      # 13 frames lost before each: 78,000 > 65,535
        n.feed(n.sensor_frames(k * 14), 100)
        for _ in range(13):
            n.seq["sensor"] = e2e.next_seq(g.profile, n.seq["sensor"])
    assert n.status("rx_lost_frames") == 0xFFFF
    assert n.status("rx_some_lost") == min(0xFFFF, 5999 * len(g.parts))   # counted per frame


def test_fault_reset_clears_counters_and_only_enable_leaves_fault(layout):
    """Audit: FAULT_RESET cleared the counters but did not leave FAULT.  That is the documented
    split (a drive's fault acknowledge is ENABLE here: it holds where the arm is): FAULT_RESET
    clears the diagnostic counters in any state and never changes the state; ENABLE leaves FAULT."""
    _, lib, proto = layout
    n = _synced(lib, proto)
    n.feed(n.control("start"))
    n.feed(n.sensor_frames(0), PERIOD_US)
    n.seq["sensor"] = e2e.next_seq(proto.group("sensor").profile, n.seq["sensor"])   # one frame lost
    n.feed(n.sensor_frames(2), PERIOD_US)
    n.feed([], 25 * PERIOD_US)                                   # silence: WATCHDOG
    assert lib.tn_state() == 3 and n.status("wd_trips") == 1 and n.status("rx_lost_frames") > 0
    n.feed(n.control("fault_reset"))
    assert lib.tn_state() == 3, "FAULT_RESET left FAULT"
    assert n.status("wd_trips") == 0 and n.status("rej_sequence") == 0
    n.feed(n.control("enable"))
    assert lib.tn_state() == 0
    n.feed(n.control("fault_reset"))                             # outside FAULT: counters only, state kept
    assert lib.tn_state() == 0


def test_watchdog_cannot_be_disabled(layout):
    """Audit: --watchdog-ticks 0 silently disabled the watchdog."""
    _, lib, proto = layout
    for bad in (0, 201, 10 ** 6):
        n = _synced(lib, proto, watchdog_ticks=bad)
        assert n.rc != 0
        wd = lib.tn_watchdog_ticks()
        assert 1 <= wd <= 200
        n.feed(n.sensor_frames(0), PERIOD_US)
        assert lib.tn_groups() == 1
        n.feed([], wd * PERIOD_US)
        assert lib.tn_state() == 3 and lib.tn_fault_reason() == 1   # FAULT, WATCHDOG
    assert Node(lib, proto, watchdog_ticks=1).rc == 0 and Node(lib, proto, watchdog_ticks=200).rc == 0


@pytest.fixture(scope="module")
def node_exe(tmp_path_factory):
    d = tmp_path_factory.mktemp("node_exe")
    return build_node.build_node(protocol.build_protocol(fd=True), [STUB / "ivc_ctrl.c"], [STUB], d).executable


@pytest.mark.parametrize("args,needle", [
    (["--watchdog-ticks", "0"], "--watchdog-ticks"), (["--watchdog-ticks", "201"], "--watchdog-ticks"),
    (["--watchdog-ticks", "-1"], "--watchdog-ticks"), (["--watchdog-ticks", "x"], "--watchdog-ticks"),
    (["--watchdog-ticks", ""], "--watchdog-ticks"), (["--watchdog-ticks"], "--watchdog-ticks"),
    (["--max-delta", "0"], "--max-delta"), (["--max-delta", "15"], "--max-delta"),
    (["--period-us", "0"], "--period-us"), (["--status-every", "0"], "--status-every"),
    (["--clock", "fast"], "--clock"), (["--bogus", "1"], "--bogus"),
])
def test_bad_options_refused_naming_the_option(node_exe, args, needle):
    r = subprocess.run([str(node_exe), "--iface", "nosuchcan0", *args], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2, (args, r.returncode, r.stderr)
    assert needle in r.stderr
    if needle == "--watchdog-ticks" and len(args) == 2:
        assert "cannot be disabled" in r.stderr and "1..200" in r.stderr


class _LateNodeBus:
    """A python-can style bus to the in-process node whose socket binds only after ``bind_after``
    frames were sent (those are lost, as on vcan before the node process listens)."""

    def __init__(self, lib, proto, bind_after: int):
        self.lib, self.proto, self.bind_after = lib, proto, bind_after
        self.lost = 0
        self.now = 0
        self.ffi = cffi.FFI()
        self.buf = self.ffi.new("uint8_t[64]")

    def send(self, msg) -> None:
        if self.lost < self.bind_after:
            self.lost += 1
            return
        self.now += 10
        self.lib.tn_frame(msg.arbitration_id, bytes(msg.data), len(msg.data), self.now)

    def recv(self, timeout: float = 0.0):
        ffi = self.ffi
        cid, ln = ffi.new("uint32_t *"), ffi.new("uint8_t *")
        if not self.lib.tn_pop(cid, self.buf, ln):
            return None
        return can.Message(arbitration_id=cid[0], data=bytes(ffi.buffer(self.buf, ln[0])), is_extended_id=False,
                           is_fd=self.proto.fd)


@pytest.mark.parametrize("bind_after", [0, 1, 2, 3, 5, 8])
def test_tick_zero_gets_its_command_however_late_the_node_binds(layout, bind_after):
    """CI defect: the sync group went out before the node listened, so tick 0's group only
    synchronised the node's receivers, tick 0 got no command and the exact law, fed one tick of
    zero torque, faulted SATURATION at tick 4.  wait_ready must leave the node synchronised."""
    from hil.bus_plant import NodeLink
    _, lib, proto = layout
    lib.tn_init(PERIOD_US, 20, 2)
    bus = _LateNodeBus(lib, proto, bind_after)
    link = NodeLink(bus, proto, 2)  # type: ignore[arg-type]
    status = link.wait_ready(timeout=1.0)
    assert bus.lost == bind_after
    assert status["rx_sync"] >= len(proto.group("sensor").parts)
    for tick in range(3):
        q = [0.01 * tick] * len(proto.coord_names)
        for cid, data in link.pack("sensor", protocol.sensor_values(q, [0.0] * len(q), tick, proto.coord_names)):
            link.send_raw(cid, data)
        got = link.recv(0.0)
        while got is not None and got[0] != "command":
            got = link.recv(0.0)
        assert got is not None, f"no command for tick {tick} (node bound after {bind_after} frames)"
        assert int(got[1]["tick"]) == tick
