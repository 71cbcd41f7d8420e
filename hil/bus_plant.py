"""Plant side of the HIL loop: a plant simulator talking to the controller node over SocketCAN.

Generic over a plant object with ``reset()``, ``sensors() -> (q, qd)`` (8 + 8 floats) and
``step(u, dt)`` (2 joint torques, zero-order hold over dt).  Two modes:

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
import statistics
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol, Sequence

import can

from .busload import check_bus_load
from .e2e import E2EReceiver, E2EStatus, next_counter
from .faults import FaultInjector, OutFrame
from .protocol import (CONTROL_COMMANDS, NX, STATES, BusProtocol, pack_group, sensor_values, unpack_part)


class Plant(Protocol):
    def reset(self) -> None: ...
    def sensors(self) -> tuple[Sequence[float], Sequence[float]]: ...
    def step(self, u: Sequence[float], dt: float) -> None: ...


class DoubleIntegratorPlant:
    """Test plant: two decoupled double integrators (inertia J) on phi1, phi2; modal coords stay 0."""

    def __init__(self, inertia: float = 1.0) -> None:
        self.J = inertia
        self.reset()

    def reset(self) -> None:
        self.q = [0.0] * NX
        self.qd = [0.0] * NX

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
        return can.Bus(interface="socketcan", channel=channel, fd=fd, receive_own_messages=False)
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

    def __post_init__(self) -> None:
        for g in self.proto.groups:
            self.tx_counter[g.name] = 0
            if g.direction == "from_node":
                for p in g.parts:
                    self.rx[p.can_id] = E2EReceiver(p.data_id, p.length, self.max_delta)
        self.rx_class = {s.name: 0 for s in E2EStatus}

    def send_raw(self, can_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False, is_fd=self.proto.fd,
                          bitrate_switch=self.proto.fd, is_rx=False)
        self.bus.send(msg)
        self.sent += 1
        if self.log:
            msg.timestamp = time.time()
            self.log(msg)

    def pack(self, group: str, values: Mapping[str, float]) -> list[tuple[int, bytes]]:
        frames = pack_group(self.proto.group(group), values, self.tx_counter[group])
        self.tx_counter[group] = next_counter(self.tx_counter[group])
        return frames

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
        """Ask for status until the node answers: its socket is bound and it is listening.

        A fixed sleep after starting the node is a race (a lost first tick skews every count).
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.request_status()
            got = self.recv(min(0.05, max(0.0, deadline - time.monotonic())))
            if got and got[0] == "status":
                return got[1]
        raise TimeoutError(f"the controller node did not answer a status request within {timeout:g} s")

    def recv(self, timeout: float) -> tuple[str, dict] | None:
        """One complete, E2E-valid group from the node: ("command"|"status", values), or None."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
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
            if not st.accepted:
                continue
            acc = self._parts.setdefault(part.group, {})
            acc[part.index] = (msg.data[1] & 0x0F, unpack_part(part, bytes(msg.data)))
            if part.is_last:
                group = self.proto.group(part.group)
                ctrs = {acc.get(i, (None, None))[0] for i in range(len(group.parts))}
                values: dict = {}
                for i in range(len(group.parts)):
                    values.update(acc.get(i, (None, {}))[1] or {})
                self._parts[part.group] = {}
                if len(ctrs) == 1 and None not in ctrs:
                    values["rx_time"] = time.monotonic()
                    return part.group, values
            if time.monotonic() >= deadline:
                return None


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


def _result_base(link: NodeLink, faults: FaultInjector | None, cfg: LoopConfig, load) -> dict:
    return {"frames_sent": link.sent, "frames_received": link.received,
            "rx_class": dict(link.rx_class), "bus_load": load.load, "bus_load_text": load.describe(),
            "faults_injected": dict(faults.counts) if faults else {}, "n_ticks": cfg.n_ticks, "dt": cfg.dt}


def run_lockstep(bus: can.BusABC, proto: BusProtocol, plant: Plant, cfg: LoopConfig,
                 faults: FaultInjector | None = None, log: Callable[[can.Message], None] | None = None) -> dict:
    """Deterministic lock-step run; returns the results dict (see module docstring)."""
    load = check_bus_load(proto, 1.0 / cfg.dt, cfg.nominal_bitrate, cfg.data_bitrate, cfg.status_every)
    link = NodeLink(bus, proto, cfg.max_delta, log)
    link.wait_ready()
    plant.reset()
    u = [0.0, 0.0]
    trace: list[dict] = []
    statuses: list[dict] = []
    state_changes: list[tuple[int, str]] = []
    last_state = None
    missing_replies = stale_replies = 0
    t_start = time.monotonic()
    t_last_sensor: float | None = None   # wall time of the last sensor group sent
    fault_wall: dict = {}

    def absorb(k: int, grp: str, vals: dict) -> dict | None:
        nonlocal last_state, u, stale_replies
        st = STATES.get(int(vals.get("state", -1)), "?")
        if st != last_state:
            state_changes.append((k, st))
            if st == "FAULT" and "after_last_sensor_s" not in fault_wall and t_last_sensor is not None:
                fault_wall.update(tick=k, after_last_sensor_s=vals["rx_time"] - t_last_sensor)
            last_state = st
        if grp == "status":
            statuses.append({"tick": k, **{kk: vv for kk, vv in vals.items() if kk != "rx_time"}})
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
            end = time.monotonic() + cfg.node_period_s
            while (left := end - time.monotonic()) > 0:
                got = link.recv(left)
                if got:
                    v = absorb(k, *got)
                    if v is not None:
                        row["reply_tick"] = int(v["tick"])
            row["silent"] = True
        else:
            q, qd = plant.sensors()
            frames = link.pack("sensor", sensor_values(q, qd, k))
            out: list[OutFrame] = (faults.process(k, frames) if faults
                                   else [OutFrame(i, d, k, True) for i, d in frames])
            for f in out:
                link.send_raw(f.can_id, f.data)
            t_last_sensor = time.monotonic()
            n_parts = len(proto.group("sensor").parts)
            want = {tick for tick in {f.tick for f in out}
                    if sum(1 for f in out if f.tick == tick and f.intact) == n_parts}
            expect_reply = bool(want)
            # a faulted tick expects no reply: a short drain still catches the node's reaction
            deadline = time.monotonic() + (cfg.reply_timeout if expect_reply else 0.002)
            while (left := deadline - time.monotonic()) > 0 and (want or not expect_reply):
                got = link.recv(left)
                if got is None:
                    break
                v = absorb(k, *got)
                if v is not None:
                    row["reply_tick"] = int(v["tick"])
                    want.discard(int(v["tick"]))
            if want:
                missing_replies += 1
        row.update(u0=u[0], u1=u[1], state=last_state)
        trace.append(row)
        plant.step(u, cfg.dt)
    # final counters: ask for a status, drain (shorter than the node's watchdog span)
    link.request_status()
    end = time.monotonic() + 0.02
    while (left := end - time.monotonic()) > 0:
        got = link.recv(left)
        if got:
            absorb(cfg.n_ticks, *got)
    wall = time.monotonic() - t_start
    res = _result_base(link, faults, cfg, load)
    res.update(mode="lockstep", wall_s=wall, ticks_per_s=cfg.n_ticks / wall, missing_replies=missing_replies,
               stale_replies=stale_replies, state_changes=state_changes, first_fault=fault_wall or None, last_status=statuses[-1] if statuses else None,
               final_q=plant.sensors()[0][:2], trace=trace,
               fault_events=faults.events if faults else [])
    return res


def run_realtime(bus: can.BusABC, proto: BusProtocol, plant: Plant, cfg: LoopConfig,
                 log: Callable[[can.Message], None] | None = None) -> dict:
    """Wall-clock paced run at 1/cfg.dt; latency and deadline statistics are measured."""
    load = check_bus_load(proto, 1.0 / cfg.dt, cfg.nominal_bitrate, cfg.data_bitrate, cfg.status_every)
    link = NodeLink(bus, proto, cfg.max_delta, log)
    link.wait_ready()
    plant.reset()
    u = [0.0, 0.0]
    lat: list[float] = []
    send_err: list[float] = []
    missed = 0
    states: dict[str, int] = {}
    sent_at: dict[int, float] = {}
    t0 = time.monotonic() + 0.01
    for k in range(cfg.n_ticks):
        sched = t0 + k * cfg.dt
        while (now := time.monotonic()) < sched:
            if sched - now > 0.0005:
                time.sleep(sched - now - 0.0004)
        for c in cfg.controls.get(k, ()):
            link.send_control(c)
        q, qd = plant.sensors()
        t_send = time.monotonic()
        send_err.append(t_send - sched)
        for cid, data in link.pack("sensor", sensor_values(q, qd, k)):
            link.send_raw(cid, data)
        sent_at[k] = t_send
        next_sched = sched + cfg.dt
        got_reply = False
        while (left := next_sched - time.monotonic()) > 0 and not got_reply:
            got = link.recv(left)
            if got is None:
                break
            grp, vals = got
            st = STATES.get(int(vals.get("state", -1)), "?")
            states[st] = states.get(st, 0) + 1
            if grp != "command":
                continue
            j = int(vals["tick"])
            # a late reply still has a latency: match it to its own tick's send time
            if j in sent_at:
                lat.append(vals["rx_time"] - sent_at.pop(j))
            u = [vals["u0"], vals["u1"]]
            got_reply = j == k
        if not got_reply:
            missed += 1
        plant.step(u, cfg.dt)
    res = _result_base(link, None, cfg, load)
    us = [x * 1e6 for x in lat]
    jit = [x * 1e6 for x in send_err]
    res.update(mode="realtime", rate_hz=1.0 / cfg.dt, missed_deadlines=missed, replies=len(lat),
               latency_us={"p50": _percentile(us, 50), "p99": _percentile(us, 99),
                           "max": max(us) if us else math.nan, "mean": statistics.fmean(us) if us else math.nan},
               send_jitter_us={"p50": _percentile(jit, 50), "p99": _percentile(jit, 99),
                               "max": max(jit) if jit else math.nan},
               states_seen=states, final_q=plant.sensors()[0][:2])
    return res
