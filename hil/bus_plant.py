"""Plant side of the HIL loop: a plant simulator talking to the controller node over SocketCAN.

Generic over a plant object with ``reset()``, ``sensors() -> (q, qd)`` (nx + nx floats, nx = 2 + the mode counts) and
``step(u, dt)`` (2 joint torques, zero-order hold over dt); for a protocol of the robust
structure (``BusProtocol.structure == "robust"``) the plant also has ``encoder_counts()`` (one
int per joint), which is what its sensor group carries.  Two modes:

* :func:`run_lockstep`: send the sensor group of tick k, wait for the node's command for tick
  k (timeout), advance the plant one tick.  Simulated time is the plant's, so the run is
  deterministic.  While a fault silences the sensor, the loop lets one node period of wall
  time pass per silent tick (the node's watchdog runs on its own clock) and records when the
  node's reaction appears.
* :func:`run_realtime`: paced by the wall clock at the control rate; measures
  sensor-to-command latency (p50/p99/max), send jitter and missed deadlines.
"""
from __future__ import annotations

import math
import socket
import statistics
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol, Sequence

import can

from .busload import check_bus_load
from .e2e import E2EReceiver, E2EStatus, next_seq, seq_of
from .faults import FaultInjector, OutFrame
from .socketcan_lean import LeanSocketcanBus
from .protocol import (CONTROL_COMMANDS, FAULT_REASONS, STATES, BusProtocol, encoder_values, pack_group,
                       sensor_values, unpack_part)

#: frames NodeLink.recv still reads after its deadline while they complete no group (so a group
#: whose last part is already queued is not split), before it gives up
RECV_OVERDUE_FRAMES = 64
#: groups one realtime drain() takes at most; the rest wait for the next tick's pump
DRAIN_MAX_GROUPS = 256


class Plant(Protocol):
    def reset(self) -> None: ...
    def sensors(self) -> tuple[Sequence[float], Sequence[float]]: ...
    def step(self, u: Sequence[float], dt: float) -> None: ...


def sensor_group_values(proto: BusProtocol, plant: Plant, tick: int) -> dict:
    """The plant's measurement for the protocol's sensor group (exact: states; robust: encoder counts)."""
    if proto.structure == "robust":
        return encoder_values(plant.encoder_counts(), tick)  # type: ignore[attr-defined]
    q, qd = plant.sensors()
    return sensor_values(q, qd, tick, proto.coord_names)


class DoubleIntegratorPlant:
    """Test plant: two decoupled double integrators (inertia J) on phi1, phi2; modal coords stay 0."""

    def __init__(self, inertia: float = 1.0, nx: int = 8) -> None:
        self.J, self.nx = inertia, nx
        self.reset()

    def reset(self) -> None:
        self.q = [0.0] * self.nx
        self.qd = [0.0] * self.nx

    def sensors(self) -> tuple[list[float], list[float]]:
        return list(self.q), list(self.qd)

    def step(self, u: Sequence[float], dt: float) -> None:
        for i in range(2):
            a = u[i] / self.J
            self.q[i] += self.qd[i] * dt + 0.5 * a * dt * dt
            self.qd[i] += a * dt


class BusOpenError(RuntimeError):
    pass


def open_bus(channel: str, fd: bool) -> can.BusABC:
    """python-can SocketCAN bus with a clear error when the interface is missing."""
    try:
        return LeanSocketcanBus(channel=channel, fd=fd, receive_own_messages=False)
    except OSError as e:
        raise BusOpenError(f"cannot open CAN interface '{channel}': {e}. Create a virtual one with: "
                           f"ip link add dev {channel} type vcan && ip link set {channel} mtu 72 && "
                           f"ip link set up {channel} (or run through hil.vcan.run_in_vcan)") from e


@dataclass
class NodeLink:
    """Frame I/O with E2E checking of everything the node sends."""

    bus: can.BusABC
    proto: BusProtocol
    max_delta: int = 2
    log: Callable[[can.Message], None] | None = None
    rx: dict[int, E2EReceiver] = field(default_factory=dict)
    rx_class: dict[str, int] = field(default_factory=dict)
    tx_counter: dict[str, int] = field(default_factory=dict)
    sent: int = 0
    received: int = 0
    _parts: dict[str, dict[int, tuple[int, dict]]] = field(default_factory=dict)
    #: CLOCK_MONOTONIC seconds (the session's hil.tick_clock: a system call per read in UML otherwise)
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        self._unstamped: list[can.Message] = []
        self._wall_minus_mono = time.time() - self.clock()
        for g in self.proto.groups:
            self.tx_counter[g.name] = 0
            if g.direction == "from_node":
                for p in g.parts:
                    self.rx[p.can_id] = E2EReceiver(p.data_id, p.length, self.max_delta, p.profile)
        self.rx_class = {s.name: 0 for s in E2EStatus}

    def send_raw(self, can_id: int, data: bytes, stamp_later: bool = False) -> None:
        """Send one frame; its log timestamp is ``time.time()`` after the send, or, with ``stamp_later``
        (the caller reads the clock right after sending anyway), the reading it passes to
        :meth:`stamp_sent`."""
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=self.proto.fd,
                          bitrate_switch=self.proto.fd, is_rx=False)
        self.bus.send(msg)
        self.sent += 1
        if self.log:
            if stamp_later:
                self._unstamped.append(msg)
            else:
                msg.timestamp = time.time()
            self.log(msg)

    def stamp_sent(self, mono: float) -> None:
        """Give the frames sent with ``stamp_later`` the wall time of the monotonic reading ``mono`` (one
        clock read for the tick's frames: in User-Mode Linux each read is a system call)."""
        for msg in self._unstamped:
            msg.timestamp = mono + self._wall_minus_mono
        self._unstamped.clear()

    def pack(self, group: str, values: Mapping[str, float]) -> list[tuple[int, bytes]]:
        g = self.proto.group(group)
        frames = pack_group(g, values, self.tx_counter[group])
        self.tx_counter[group] = next_seq(g.profile, self.tx_counter[group])
        return frames

    def sync_sensor_receivers(self) -> None:
        """One sensor group (all zero, tick -1) for the node's E2E receivers to synchronise on.

        A receiver never uses the data of its first frame (status INITIAL, see hil.e2e), so
        without this the node would skip tick 0.  The node never hands this group to its
        controller, and the next group (tick 0) is in sequence with it.
        """
        for cid, data in self.pack("sensor", {"tick": 0xFFFFFFFF}):
            self.send_raw(cid, data)

    def send_control(self, command: str, arg: int = 0) -> None:
        if command not in CONTROL_COMMANDS:
            raise ValueError(f"unknown control command {command!r}; known: {sorted(CONTROL_COMMANDS)}")
        for cid, data in self.pack("control", {"cmd": CONTROL_COMMANDS[command], "arg": arg}):
            self.send_raw(cid, data)

    def request_status(self) -> None:
        """Control frame with cmd NONE: the node answers every control frame with a status group."""
        for cid, data in self.pack("control", {"cmd": 0, "arg": 0}):
            self.send_raw(cid, data)

    def wait_ready(self, timeout: float = 5.0) -> dict:
        """Ask for status until the node answers, then synchronise its sensor receivers.

        A fixed sleep after starting the node is a race (a lost first tick skews every count),
        and so is a sync group sent before the node listens: it is lost, the node's receivers
        then spend tick 0's group on synchronising, tick 0 gets no command and the plant steps
        on the initial zero torque (CI: the exact law faulted SATURATION at tick 4 on a loaded
        host).  So the sync group goes out only after a status reply proves the socket bound,
        and the node's ``rx_sync`` counter must show every sensor part synchronised before the
        run may start.  Frames of one socket are handled in order, so the status answering a
        request sent after the sync group reflects it.
        """
        deadline = self.clock() + timeout
        first = self._status_until(deadline, lambda st: True)
        if first is None:
            raise TimeoutError(f"the controller node did not answer a status request within {timeout:g} s")
        want = int(first["rx_sync"]) + len(self.proto.group("sensor").parts)
        self.sync_sensor_receivers()
        synced = self._status_until(deadline, lambda st: int(st["rx_sync"]) >= want)
        if synced is None:
            raise TimeoutError(f"the controller node answered but did not synchronise its sensor receivers on "
                               f"the sync group within {timeout:g} s (status rx_sync < {want})")
        return synced

    def _status_until(self, deadline: float, ok: Callable[[dict], bool]) -> dict | None:
        """Request status (every 50 ms) until a status group satisfies ``ok``; None at the deadline."""
        while self.clock() < deadline:
            self.request_status()
            end = self.clock() + min(0.05, max(0.0, deadline - self.clock()))
            while (left := end - self.clock()) > 0:
                got = self.recv(left)
                if got is None:
                    break
                if got[0] == "status" and ok(got[1]):
                    return got[1]
        return None

    def recv(self, timeout: float, deadline: float | None = None) -> tuple[str, dict] | None:
        """One complete, E2E-valid group from the node: ("command"|"status", values), or None.

        ``deadline``: the monotonic time ``timeout`` ends at, when the caller has just read the clock
        (in User-Mode Linux a clock read is a system call: the tick path reads it once)."""
        if deadline is None:
            deadline = self.clock() + timeout
        overdue = 0
        left = timeout
        first = True
        while True:
            if not first:
                left = deadline - self.clock()
            first = False
            # frames that complete no group (rejected, unknown, a group's first part) must not keep
            # the caller here past its deadline when the node sends as fast as this side reads
            if left <= 0.0:
                overdue += 1
                if overdue > RECV_OVERDUE_FRAMES:
                    return None
            msg = self.bus.recv(max(0.0, left))
            if msg is None:
                return None
            self.received += 1
            if self.log:
                self.log(msg)
            part = self.proto.part_by_id(msg.arbitration_id)
            rx = self.rx.get(msg.arbitration_id)
            if part is None or rx is None:
                self.rx_class[E2EStatus.UNKNOWN_ID.name] += 1
                continue
            st, _ = rx.check(bytes(msg.data))
            self.rx_class[st.name] += 1
            # the plant side is a test harness, not a safety receiver: it uses the first frame
            # of a receiver too (INITIAL), so the node's first reply is not lost
            if not (st.accepted or st == E2EStatus.INITIAL):
                continue
            acc = self._parts.setdefault(part.group, {})
            acc[part.index] = (seq_of(part.profile, bytes(msg.data)), unpack_part(part, bytes(msg.data)))
            if part.is_last:
                group = self.proto.group(part.group)
                ctrs = {acc.get(i, (None, None))[0] for i in range(len(group.parts))}
                values: dict = {}
                for i in range(len(group.parts)):
                    values.update(acc.get(i, (None, {}))[1] or {})
                self._parts[part.group] = {}
                if len(ctrs) == 1 and None not in ctrs:
                    return part.group, values


def _percentile(xs: Sequence[float], p: float) -> float:
    if not xs:
        return math.nan
    s = sorted(xs)
    k = min(len(s) - 1, max(0, int(math.ceil(p / 100.0 * len(s))) - 1))
    return s[k]


@dataclass
class LoopConfig:
    dt: float = 0.005                 # simulated control period
    n_ticks: int = 400
    node_period_s: float = 0.005      # the node's --period-us (watchdog tick)
    reply_timeout: float = 0.5        # lock-step: generous, UML can stall the guest for tens of ms
    controls: Mapping[int, Sequence[str]] = field(default_factory=lambda: {5: ["start"]})
    nominal_bitrate: float = 1e6
    data_bitrate: float = 5e6
    status_every: int = 10
    max_delta: int = 2
    #: CLOCK_MONOTONIC seconds; hil.session passes hil.tick_clock's (no system call per read in UML)
    clock: Callable[[], float] = time.monotonic


def _result_base(link: NodeLink, faults: FaultInjector | None, cfg: LoopConfig, load) -> dict:
    return {"frames_sent": link.sent, "frames_received": link.received,
            "rx_class": dict(link.rx_class), "bus_load": load.load, "bus_load_text": load.describe(),
            "faults_injected": dict(faults.counts) if faults else {}, "n_ticks": cfg.n_ticks, "dt": cfg.dt}


def run_lockstep(bus: can.BusABC, proto: BusProtocol, plant: Plant, cfg: LoopConfig,
                 faults: FaultInjector | None = None, log: Callable[[can.Message], None] | None = None) -> dict:
    """Deterministic lock-step run; returns the results dict (see module docstring)."""
    load = check_bus_load(proto, 1.0 / cfg.dt, cfg.nominal_bitrate, cfg.data_bitrate, cfg.status_every)
    clock = cfg.clock
    link = NodeLink(bus, proto, cfg.max_delta, log, clock=clock)
    link.wait_ready()
    plant.reset()
    u = [0.0, 0.0]
    trace: list[dict] = []
    statuses: list[dict] = []
    state_changes: list[tuple[int, str]] = []
    last_state = None
    missing_replies = stale_replies = 0
    first_missing: int | None = None     # the first tick whose command did not come back in time
    t_start = clock()
    t_last_sensor: float | None = None   # wall time of the last sensor group sent
    fault_wall: dict = {}
    n_parts = len(proto.group("sensor").parts)

    def absorb(k: int, grp: str, vals: dict) -> dict | None:
        nonlocal last_state, u, stale_replies
        st = STATES.get(int(vals.get("state", -1)), "?")
        if st != last_state:
            state_changes.append((k, st))
            if st == "FAULT" and "tick" not in fault_wall:
                fault_wall.update(tick=k, reason=FAULT_REASONS.get(int(vals.get("fault_reason", -1)), "?"))
                if t_last_sensor is not None:
                    fault_wall["after_last_sensor_s"] = clock() - t_last_sensor
            last_state = st
        if grp == "status":
            statuses.append({"tick": k, **vals})
            return None
        u = [vals["u0"], vals["u1"]]  # zero-order hold of the latest command
        if int(vals["tick"]) != k and k < cfg.n_ticks:  # the final drain is not a tick
            stale_replies += 1
        return vals

    for k in range(cfg.n_ticks):
        for c in cfg.controls.get(k, ()):
            link.send_control(c)
        t = k * cfg.dt
        row: dict = {"tick": k}
        if faults and faults.silenced(t):
            faults.note_silent_tick(k)
            end = clock() + cfg.node_period_s
            while (left := end - clock()) > 0:
                got = link.recv(left)
                if got:
                    v = absorb(k, *got)
                    if v is not None:
                        row["reply_tick"] = int(v["tick"])
            row["silent"] = True
        else:
            frames = link.pack("sensor", sensor_group_values(proto, plant, k))
            if faults:
                out: list[OutFrame] = faults.process(k, frames)
                for f in out:
                    link.send_raw(f.can_id, f.data)
                want = {tick for tick in {f.tick for f in out}
                        if sum(1 for f in out if f.tick == tick and f.intact) == n_parts}
            else:
                # no fault injection: the group goes out whole (each statement counts inside UML)
                for cid, data in frames:
                    link.send_raw(cid, data, stamp_later=True)
                want = {k}
            t_last_sensor = now = clock()   # the tick's one clock read while all goes well
            link.stamp_sent(now)
            expect_reply = bool(want)
            # a faulted tick expects no reply: a short drain still catches the node's reaction
            wait = cfg.reply_timeout if expect_reply else 0.002
            deadline = now + wait
            left = wait
            while left > 0 and (want or not expect_reply):
                got = link.recv(left, deadline)
                if got is None:
                    break
                v = absorb(k, *got)
                if v is not None:
                    row["reply_tick"] = int(v["tick"])
                    want.discard(int(v["tick"]))
                if want or not expect_reply:
                    left = deadline - clock()
            if want:
                missing_replies += 1
                first_missing = k if first_missing is None else first_missing
        row.update(u0=u[0], u1=u[1], state=last_state)
        trace.append(row)
        plant.step(u, cfg.dt)
    # final counters: ask for a status, drain (shorter than the node's watchdog span)
    link.request_status()
    end = clock() + 0.02
    while (left := end - clock()) > 0:
        got = link.recv(left)
        if got:
            absorb(cfg.n_ticks, *got)
    wall = clock() - t_start
    res = _result_base(link, faults, cfg, load)
    res.update(mode="lockstep", wall_s=wall, ticks_per_s=cfg.n_ticks / wall, missing_replies=missing_replies,
               first_missing_reply_tick=first_missing, stale_replies=stale_replies, state_changes=state_changes, first_fault=fault_wall or None, last_status=statuses[-1] if statuses else None,
               final_q=plant.sensors()[0][:2], trace=trace,
               fault_events=faults.events if faults else [])
    return res


class _StampedBus:
    """Bus wrapper for :func:`run_realtime`: remembers the frame ``recv`` returned last.

    ``NodeLink`` runs unchanged on top of it; the real-time loop takes the kernel receive
    timestamp of the last part of a command group from ``last.timestamp`` (SocketCAN
    SO_TIMESTAMPNS, CLOCK_REALTIME), so a latency does not depend on when the loop gets round
    to reading the frame.  The loop drains the socket every tick, so the receive buffer only
    has to hold what arrives during one plant step or a guest stall; it is enlarged for
    headroom (the kernel caps it at rmem_max), and a drop would still show in the E2E classes.
    (A reader thread was measured in User-Mode Linux too: on its single vCPU the extra
    thread hop cost replies: at 1 kHz 2-4x the missed deadlines of this direct reading.)
    """

    RCVBUF = 1 << 20

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.last: can.Message | None = None
        sock = getattr(bus, "socket", None)
        if sock is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.RCVBUF)
            except OSError:
                pass

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.bus.recv(timeout if timeout and timeout > 0 else 0.0)
        if msg is not None:
            self.last = msg
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bus.send(msg, timeout)


def _stats_us(xs: Sequence[float]) -> dict:
    us = [x * 1e6 for x in xs]
    return {"min": min(us) if us else math.nan, "p50": _percentile(us, 50), "p99": _percentile(us, 99),
            "max": max(us) if us else math.nan}


def run_realtime(bus: can.BusABC, proto: BusProtocol, plant: Plant, cfg: LoopConfig,
                 log: Callable[[can.Message], None] | None = None) -> dict:
    """Wall-clock paced run at 1/cfg.dt; latency and deadline statistics are measured.

    * Tick 0 is a handshake: its sensor group goes out and the loop waits (up to
      ``cfg.reply_timeout``) for the first command before the clock starts, like a drive that
      enables only with a valid torque.  Without it the plant integrates its first ticks with
      no torque at all, which on the flexible arm throws the modal velocities out of the
      controller's fixed-point envelope within one tick (the node faults with SATURATION).
    * Tick k is sent at ``t0 + k*dt`` (absolute schedule), immediately when the loop is late;
      the loop never sleeps through a send time, it waits on the socket instead.
    * After sending tick k the loop waits for its command until ``max(t0 + (k+1)*dt,
      send_k + dt)`` (a late tick still gives its reply one period), then steps the plant with
      the latest command (zero-order hold); the socket is drained every tick (:class:`_StampedBus`).
    * Latency of tick k: send time of its sensor group -> kernel receive time of the last part
      of the command for tick k, also when it comes late.  A deadline is missed when that
      command is not back before tick k+1's sensor group goes out (for the last tick: before
      ``send + dt``).  ``stale_steps`` counts plant steps that had to use an older command.
    * ``send_jitter_us``: how far each interval between two sends is from ``dt`` (period jitter);
      ``send_lateness_us``: each send's lateness against the absolute schedule, which grows over the
      run when the loop cannot sustain the rate (plant step + reply wait > dt; the issue's "jitter p50
      39 s" was this figure), as ``achieved_rate_hz`` / ``send_interval_us`` also say.
    """
    load = check_bus_load(proto, 1.0 / cfg.dt, cfg.nominal_bitrate, cfg.data_bitrate, cfg.status_every)
    rb = _StampedBus(bus)
    clock = cfg.clock
    link = NodeLink(rb, proto, cfg.max_delta, log, clock=clock)  # type: ignore[arg-type]
    link.wait_ready()
    plant.reset()
    dt = cfg.dt
    u = [0.0, 0.0]
    u_tick = -1                              # tick of the command in u
    sent_wall: list[float] = []              # time.time() before tick k's first sensor frame
    sent_mono: list[float] = []
    lateness: list[float] = []
    reply_at: dict[int, float] = {}          # tick -> kernel rx time of its command
    states: dict[str, int] = {}
    state_changes: list[tuple[int, str]] = []
    statuses: list[dict] = []
    last_state: str | None = None
    stale_steps = other_replies = stale_run = max_stale_run = 0
    first_fault: dict | None = None

    def absorb(grp: str, vals: dict) -> None:
        nonlocal u, u_tick, last_state, other_replies, first_fault
        st = STATES.get(int(vals.get("state", -1)), "?")
        states[st] = states.get(st, 0) + 1
        j = int(vals.get("tick", -1))
        if grp != "command":
            statuses.append(dict(vals))
            return
        if st != last_state:   # from commands: the state after the node processed tick j
            state_changes.append((j, st))
            last_state = st
            if st == "FAULT" and first_fault is None:
                first_fault = {"tick": j, "reason": FAULT_REASONS.get(int(vals.get("fault_reason", -1)), "?"),
                               "stale_run_before": max_stale_run}
        ts = rb.last.timestamp if rb.last is not None else time.time()
        if 0 <= j < len(sent_wall) and j not in reply_at:
            reply_at[j] = ts
        else:
            other_replies += 1   # a repeat for a tick (e.g. the watchdog's safe-torque command)
        if j >= u_tick:
            u, u_tick = [vals["u0"], vals["u1"]], j

    def pump(until: float, want: int | None = None) -> None:
        """Process frames until monotonic time `until` (or the command for tick `want`)."""
        while True:
            left = until - clock()
            got = link.recv(max(0.0, left))
            if got is not None:
                absorb(*got)
                if want is not None and want in reply_at:
                    return
            elif left > 0 and clock() >= until:
                # the wait ran out: no second, empty receive to find that out (a system call in UML,
                # one per tick in the wait for the send time)
                return
            if left <= 0:
                # past `until` even while groups keep arriving: a node in FAULT sends one per
                # period, and a slowed plant loop must not stay here reading them (CI: a realtime
                # run inside UML never returned)
                return

    def drain() -> None:
        for _ in range(DRAIN_MAX_GROUPS):
            got = link.recv(0.0)
            if got is None:
                return
            absorb(*got)

    t0 = 0.0
    wall_minus_mono = time.time() - clock()
    for k in range(cfg.n_ticks):
        if k > 0:
            sched = t0 + k * dt
            pump(sched)          # wait for the send time on the socket, not in a sleep
        for c in cfg.controls.get(k, ()):
            link.send_control(c)
        frames = link.pack("sensor", sensor_group_values(proto, plant, k))
        # one clock read per send: the wall time (for the kernel's CLOCK_REALTIME receive stamps)
        # follows from the monotonic one by the offset read once (each read is a system call in UML)
        t_mono = clock()
        t_wall = t_mono + wall_minus_mono
        if k == 0:
            t0 = sched = t_mono
        lateness.append(t_mono - sched)
        sent_mono.append(t_mono)
        sent_wall.append(t_wall)
        for cid, data in frames:
            link.send_raw(cid, data, stamp_later=True)
        link.stamp_sent(t_mono)
        if k == 0:
            pump(t_mono + cfg.reply_timeout, want=0)   # handshake: the first command starts the clock
            t0 = clock()
        else:
            pump(max(sched + dt, t_mono + dt), want=k)
        if u_tick != k:
            # no command for this tick yet: take whatever came (a late one, the watchdog's); with
            # it in hand, frames behind it (a status) wait for the next tick's pump, which reads
            # them before that send, saving an empty receive (a system call in UML) per tick
            drain()
        if u_tick != k:
            stale_steps += 1
            stale_run += 1
            max_stale_run = max(max_stale_run, stale_run)
        else:
            stale_run = 0
        plant.step(u, dt)
    # late replies still count for latency: drain well short of the node's watchdog span
    end = clock() + min(0.05, 50 * dt)
    while clock() < end and (cfg.n_ticks - 1) not in reply_at:
        pump(min(end, clock() + 0.005))
    drain()

    n = len(sent_wall)
    lat = [reply_at[k] - sent_wall[k] for k in range(n) if k in reply_at]
    missed = 0
    for k in range(n):
        limit = sent_wall[k + 1] if k + 1 < n else sent_wall[k] + dt
        if k not in reply_at or reply_at[k] >= limit:
            missed += 1
    intervals = [b - a for a, b in zip(sent_mono, sent_mono[1:])]
    span = sent_mono[-1] - sent_mono[0] if n > 1 else math.nan
    # the plant loop's own largest pause up to the first fault: a watchdog fault after a pause at
    # least the watchdog span is the host's (it sent nothing), not the controller's
    upto = intervals[:first_fault["tick"] + 1] if first_fault and first_fault["tick"] >= 0 else intervals
    res = _result_base(link, None, cfg, load)
    lat_stats = _stats_us(lat)
    lat_stats["mean"] = statistics.fmean(lat) * 1e6 if lat else math.nan
    res.update(mode="realtime", rate_hz=1.0 / dt, missed_deadlines=missed, replies=len(lat),
               missing_replies=n - len(lat), extra_replies=other_replies, stale_steps=stale_steps,
               max_stale_run=max_stale_run, first_fault=first_fault,
               latency_us=lat_stats, send_jitter_us=_stats_us([abs(iv - dt) for iv in intervals]),
               send_lateness_us=_stats_us(lateness), send_interval_us=_stats_us(intervals),
               achieved_rate_hz=(n - 1) / span if n > 1 and span > 0 else math.nan,
               max_send_gap_ms=max(intervals) * 1e3 if intervals else math.nan,
               max_send_gap_to_fault_ms=max(upto) * 1e3 if upto else math.nan,
               states_seen=states, state_changes=state_changes, last_status=statuses[-1] if statuses else None,
               final_q=plant.sensors()[0][:2])
    return res
